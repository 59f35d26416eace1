"""Slides that run parallel share one direction (not in the paper).

The drawers of one chest, the sliding doors of one wardrobe, run on parallel rails. Each
part's slide direction is measured on its own, from its own pixels and depth, and comes out
off by its own error: under monocular depth drawer_mono_s1's six drawers were 0.37-2.33 deg
off (the one whose tracks the drawer above dragged: 2.33), under sensor depth 0.11-0.35. Their
errors are largely independent, so where several slides agree within ``max_deg`` (far less
than the angle between any two rails that are meant to differ) they are taken as one rail
direction measured several times: each takes the mean of the group's directions, weighted by
the part's frame-0 label pixels. Groups are complete-linkage: a part joins a group only if it
is within ``max_deg`` of every member, so a chain of small differences does not grow into a
wide group. A slide's position means nothing (only its direction and values do), so nothing
else changes.

Parallel hinges (the doors of one cupboard, of one fridge) share a direction too, but only as
the optimisation's start, and only under monocular-like depth (:func:`share_hinge_directions`,
called by the full analysis before it optimises: optimise.pipeline.hinge_start). A hinge's axis
*line* matters, and turning its direction about any one point of it moves the line elsewhere,
so each line is turned about its point nearest the part (the median of its frame-0 track
points) and the optimisation then fits the line to the scene. Under monocular depth the fast
optimisation keeps a hinge's direction near where it starts (README, known limits), so a better
start carries through. Mono bench (session 20, fast), the cupboard's and fridge's 7 doors: mean
AE 1.42 -> 1.24 deg (seed 0) and 1.44 -> 1.16 (seed 1); the bench's mean AE 1.066 -> 0.994 and
1.027 -> 0.919. PE rose, 0.79 -> 1.31 cm (bench 1.36 -> 1.69; seed 1: 1.61 -> 1.92), while the
lines' distance from the true ones at the part stayed 2.6 cm: under that depth the hinge lines
are off by that much, and lines turned toward the true direction no longer cross the true ones
near the part. Sharing the optimised hinges' directions after the optimisation instead (session
19, offline) took the mono mean AE 1.05 -> 0.80 deg but the mean PE 1.36 -> 2.29 cm: not done."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from video2sim.depth_align import MONO_LIKE_SPREAD
from video2sim.metrics import axis_angle_deg


@dataclass
class ParallelConfig:
    enabled: bool = True  # parallel slides share a direction (--no-parallel-slides: False)
    hinges: bool = True  # parallel hinges start the optimisation from their shared direction (full analysis
    # only, under depth at least hinges_min_spread; --no-parallel-hinges: False)
    hinges_min_spread: float = MONO_LIKE_SPREAD  # the init's depth_spread from which that applies: under sensor
    # depth the polish re-fits each hinge's direction to the depth, so the start matters little (the cupboard's and
    # fridge's 7 sensor doors, mean AE 0.10 -> 0.16 deg with it: seed-level noise)
    max_deg: float = 5.0  # slides whose directions all agree within this share one. Bench (session 19, fast):
    # the 6 drawers of drawer_mono_s1 lie within 3.05 deg of each other, of drawer_sensor_s0 within 0.57; their
    # mean AE, mono 0.93 -> 0.32, sensor 0.25 -> 0.13 deg (3 deg would split the mono group)


def parallel_groups(directions: list[np.ndarray], weights: list[float], max_deg: float) -> list[list[int]]:
    """Directions K x [3] (sign-free), weights [K] -> groups of indices (complete linkage,
    heaviest first): each index joins the first group whose every member lies within
    max_deg of it, or starts its own."""
    groups: list[list[int]] = []
    for i in sorted(range(len(directions)), key=lambda i: -weights[i]):
        for g in groups:
            if all(axis_angle_deg(directions[i], directions[j]) <= max_deg for j in g):
                g.append(i)
                break
        else:
            groups.append([i])
    return groups


def share_slide_directions(parts: list, weights: list[float], cfg: ParallelConfig) -> tuple[list, dict]:
    """PartMotions (initialise.PartMotion), weights [K] (frame-0 label pixels) -> (the parts
    with each group of parallel T parts given the group's weighted mean direction, each
    keeping its own sign so its slide values keep theirs; info {"groups": [[part id 1.., ...]],
    "turn_deg": {part id: how far its direction turned}})."""
    if not cfg.enabled:
        return list(parts), {"groups": [], "turn_deg": {}}
    return _share(parts, weights, cfg.max_deg, "T", None)


def share_hinge_directions(parts: list, weights: list[float], centres: list, cfg: ParallelConfig) -> tuple[list, dict]:
    """The same for the R parts (hinges), each line turned about its point nearest its part's
    centre (centres [K] x [3], e.g. the median of its frame-0 track points); RT parts (a chair's
    seat) are left alone. Returns (parts, info) as share_slide_directions. (The depth gate,
    cfg.hinges_min_spread, is the caller's: optimise.pipeline.hinge_start.)"""
    if not cfg.hinges:
        return list(parts), {"groups": [], "turn_deg": {}}
    return _share(parts, weights, cfg.max_deg, "R", centres)


def _share(parts: list, weights: list[float], max_deg: float, motion_type: str, centres) -> tuple[list, dict]:
    """Each group of parallel parts of ``motion_type`` given its weighted mean direction, each
    keeping its sign; with ``centres``, each line turned about its point nearest its centre."""
    info = {"groups": [], "turn_deg": {}}
    sel = [k for k, pm in enumerate(parts) if pm.motion_type == motion_type]
    dirs = [parts[k].direction / np.linalg.norm(parts[k].direction) for k in sel]
    w = [max(float(weights[k]), 1.0) for k in sel]
    out = list(parts)
    for g in parallel_groups(dirs, w, max_deg):
        if len(g) < 2:
            continue
        ref = dirs[g[0]]
        mean = sum(w[i] * dirs[i] * np.sign(dirs[i] @ ref) for i in g)
        mean = mean / np.linalg.norm(mean)
        for i in g:
            k = sel[i]
            d = mean * np.sign(mean @ dirs[i])
            if centres is None:
                out[k] = replace(parts[k], direction=d)
            else:  # the pivot: the line's point nearest the part
                q = np.asarray(parts[k].point, np.float64)
                out[k] = replace(parts[k], direction=d, point=q + ((np.asarray(centres[k]) - q) @ dirs[i]) * dirs[i])
            info["turn_deg"][str(k + 1)] = axis_angle_deg(d, dirs[i])
        info["groups"].append(sorted(sel[i] + 1 for i in g))
    return out, info
