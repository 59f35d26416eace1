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

Hinges are left alone: their axis *line* matters, and turning a hinge's direction about any
one point of it moves the line elsewhere. Measured offline on the mono bench (session 19,
fast preset): sharing the directions of parallel hinges (cupboard, fridge) too took the mean
AE 1.05 -> 0.80 deg but the mean PE 1.36 -> 2.29 cm (cupboard door_3 1.01 -> 4.80), with the
line pivoted about the point nearest its label's centre or about its stored point alike."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from video2sim.metrics import axis_angle_deg


@dataclass
class ParallelConfig:
    enabled: bool = True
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
    info = {"groups": [], "turn_deg": {}}
    if not cfg.enabled:
        return list(parts), info
    slides = [k for k, pm in enumerate(parts) if pm.motion_type == "T"]
    dirs = [parts[k].direction / np.linalg.norm(parts[k].direction) for k in slides]
    w = [max(float(weights[k]), 1.0) for k in slides]
    out = list(parts)
    for g in parallel_groups(dirs, w, cfg.max_deg):
        if len(g) < 2:
            continue
        ref = dirs[g[0]]
        mean = sum(w[i] * dirs[i] * np.sign(dirs[i] @ ref) for i in g)
        mean = mean / np.linalg.norm(mean)
        for i in g:
            k = slides[i]
            d = mean * np.sign(mean @ dirs[i])
            out[k] = replace(parts[k], direction=d)
            info["turn_deg"][str(k + 1)] = axis_angle_deg(d, dirs[i])
        info["groups"].append(sorted(slides[i] + 1 for i in g))
    return out, info
