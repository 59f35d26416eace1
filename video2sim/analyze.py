"""`video2sim analyze --init-only`: preprocessing, segmentation and motion-axis
initialisation (paper Sec. 4.2-4.3, "Ours (w/o optim)"), written as DESIGN.md's analysis."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from video2sim.atomic import write_atomically
from video2sim.capture import Capture, write_label_map
from video2sim.errors import UserError
from video2sim.flow import make_flow
from video2sim.geometry import project
from video2sim.initialise import AxisConfig, PartMotion, init_part
from video2sim.screw import apply
from video2sim.segment import (
    SegConfig,
    clean_labels,
    free_space_evidence,
    group_rigid,
    hypothesis_labels,
    moving_candidates,
)
from video2sim.tracks import chain, depth_at, seed_grid


@dataclass
class InitConfig:
    track_stride: int = 2
    align_depth: bool = True  # re-align each frame's depth to the others (video2sim/depth_align.py)
    seg: SegConfig = field(default_factory=SegConfig)
    axis: AxisConfig = field(default_factory=AxisConfig)
    flow_model: str | None = None


@dataclass
class InitResult:
    parts: list[PartMotion]
    labels: list[np.ndarray]  # [N] label maps [H, W], 0 static, k = parts[k-1]
    timing: dict
    tracks: dict  # per part id: X0 [M, 3], Xt [M, N, 3] (NaN = invalid) correspondences
    preprocess: dict = field(default_factory=dict)  # e.g. the depth re-alignment summary


def _same_motion(a: PartMotion, b: PartMotion, max_deg: float = 5.0, max_dist: float = 0.03,
                 max_joint: float = 0.15) -> bool:
    """Two groups that are one part: same type, axis and joint values over the video."""
    from video2sim.metrics import axis_angle_deg, line_distance

    if a.motion_type != b.motion_type or axis_angle_deg(a.direction, b.direction) > max_deg:
        return False
    if a.motion_type in ("R", "RT") and line_distance(a.point, a.direction, b.point, b.direction) > max_dist:
        return False
    sign = np.sign(a.direction @ b.direction)
    return (np.abs(a.phi - sign * b.phi).max() < max_joint) and (np.abs(a.alpha - sign * b.alpha).max() < max_joint / 3)


def _merge_duplicates(motions: list[PartMotion], groups: list) -> tuple[list, list]:
    """Fold groups whose motion duplicates a larger group's (one part split by RANSAC) into it."""
    order = np.argsort([-len(g.tracks) for g in groups])
    keep: list[int] = []
    for i in order:
        j = next((k for k in keep if _same_motion(motions[k], motions[i])), None)
        if j is None:
            keep.append(i)
        else:
            groups[j].tracks = np.concatenate([groups[j].tracks, groups[i].tracks])
    keep.sort()
    return [motions[k] for k in keep], [groups[k] for k in keep]


def _progress(it, desc, enable=True, **kw):
    return tqdm(it, desc=desc, disable=not enable, leave=False, **kw)


def run_init(cap: Capture, cfg: InitConfig, progress: bool = True) -> InitResult:
    t0 = time.perf_counter()
    if cap.c2w_cv is None:
        raise UserError(f"{cap.root} has no camera poses: add transform_matrix per frame or use a loader that "
                        "estimates poses (see video2sim/poses.py)")
    n = cap.num_frames
    if n < 3:
        raise UserError(f"{cap.root} has {n} frames: a motion analysis needs at least 3")
    images = [cap.image(i) for i in _progress(range(n), "load frames", progress)]
    depths = [cap.depth(i) for i in range(n)]
    for i, d in enumerate(depths):
        if (d > 0).mean() < 0.05:
            raise UserError(f"frame {i} has almost no valid depth ({(d > 0).mean():.1%}): check the depth files")
    c2w = cap.c2w_cv
    align = {"applied": False}
    if cfg.align_depth:  # per-frame scale/shift drift (monocular-like depth) breaks every threshold
        from video2sim.depth_align import align_if_drifting

        depths, align = align_if_drifting(depths, cap.K, c2w)
    flow = make_flow(cfg.flow_model)
    fw, bw = [], []
    for i in _progress(range(n - 1), "optical flow", progress):
        fw.append(flow(images[i], images[i + 1]))
        bw.append(flow(images[i + 1], images[i]))
    t_pre = time.perf_counter()

    # tracks from frame 0, re-anchored to frame 0's appearance (no accumulated drift); where
    # they die, the parts are followed along their axes by depth (initialise.init_part)
    tr = chain(fw, bw, depths, cap.K, c2w, {0: seed_grid(depths[0], cfg.track_stride)}, images=images)
    z0 = depth_at(depths[0], tr.uv[:, 0])
    cand = moving_candidates(tr, z0, cfg.seg, free_space_evidence(tr, depths, cap.K, c2w, cfg.seg))
    groups = group_rigid(tr, cand, z0, cfg.seg)
    motions: list[PartMotion] = []
    kept = []
    from video2sim.icp import frame_cloud

    clouds = [frame_cloud(d, cap.K, c2w[i]) for i, d in enumerate(depths)]
    for g in _progress(groups, "axis init", progress):
        if len(g.T) < 3:
            continue
        pm = init_part(tr, g.tracks, g.T, z0, cfg.axis, clouds, cap.K, c2w)
        if pm.motion_type is None:
            continue
        motions.append(pm)
        kept.append(g)
    motions, kept = _merge_duplicates(motions, kept)
    t_init = time.perf_counter()

    # dense labels: frame 0 inside the dilated track footprint, then every frame
    h, w = depths[0].shape
    ker = np.ones((2 * cfg.seg.region_dilate_px + 1,) * 2, np.uint8)
    splat = np.zeros((h, w), np.uint8)
    for g in kept:
        uv = np.floor(tr.uv[g.tracks, 0]).astype(int)
        splat[uv[:, 1], uv[:, 0]] = 1
    region0 = cv2.dilate(splat, ker) > 0
    Ms = [pm.transforms() for pm in motions]
    # frame-0 labels; a part whose own tracks mostly lose to other hypotheses is not a part
    while True:
        lab0 = clean_labels(hypothesis_labels(0, depths, cap.K, c2w, Ms, region0, cfg.seg), len(motions),
                            cfg.seg.min_part_pixels)
        support = []
        for k, g in enumerate(kept, start=1):
            uv = np.floor(tr.uv[g.tracks, 0]).astype(int)
            support.append(float(np.mean(lab0[uv[:, 1], uv[:, 0]] == k)))
        bad = [k for k in range(1, len(motions) + 1)
               if (lab0 == k).sum() < cfg.seg.min_part_pixels or support[k - 1] < cfg.seg.min_track_support]
        if not bad:
            break
        # drop one part at a time (the least supported): two halves of one part each fall
        # below the bar while they compete, but the survivor passes once the other is gone
        worst = min(bad, key=lambda k: (support[k - 1], (lab0 == k).sum()))
        keep = [k for k in range(1, len(motions) + 1) if k != worst]
        motions = [motions[k - 1] for k in keep]
        kept = [kept[k - 1] for k in keep]
        Ms = [Ms[k - 1] for k in keep]
    from video2sim.geometry import backproject

    P0 = backproject(depths[0], cap.K, c2w[0])
    labels = [lab0]
    for t in _progress(range(1, n), "segmentation", progress):
        region = np.zeros((h, w), np.uint8)
        for k, M in enumerate(Ms, start=1):
            pts = P0[lab0 == k]
            uv, z = project(apply(M[t], pts), cap.K, c2w[t])
            ok = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
            px = np.floor(uv[ok]).astype(int)
            region[px[:, 1], px[:, 0]] = 1
            region[lab0 == k] = 1
        region = cv2.dilate(region, ker) > 0
        labels.append(clean_labels(hypothesis_labels(t, depths, cap.K, c2w, Ms, region, cfg.seg), len(Ms),
                                   cfg.seg.min_part_pixels))
    t_seg = time.perf_counter()
    track_out = {k: {"X0": tr.xyz[g.tracks, 0], "Xt": tr.xyz[g.tracks]} for k, g in enumerate(kept, start=1)}
    timing = {"preprocess_s": t_pre - t0, "init_s": t_init - t_pre, "segmentation_s": t_seg - t_init,
              "total_s": t_seg - t0}
    return InitResult(motions, labels, timing, track_out, {"depth_alignment": align})


def write_analysis(res: InitResult, out: Path, extra_timing: dict | None = None, capture: Path | None = None) -> None:
    """analysis.json + segmentation/ + init/tracks.npz into ``out``, atomically."""

    def fill(tmp: Path) -> None:
        (tmp / "segmentation").mkdir()
        for i, lab in enumerate(res.labels):
            write_label_map(tmp / "segmentation" / f"{i:05d}.png", lab)
        parts = [pm.as_json(k, int((res.labels[0] == k).sum())) for k, pm in enumerate(res.parts, start=1)]
        timing = {**res.timing, **(extra_timing or {})}
        doc = {"version": 1, "frame": "world", "units": {"length": "m", "angle": "rad"}, "parts": parts,
               "init": {"parts": parts}, "timing": timing}
        if res.preprocess:
            doc["preprocess"] = res.preprocess
        if capture is not None:  # read by `video2sim export` to find the frames again
            doc["capture"] = str(Path(capture).resolve())
        (tmp / "analysis.json").write_text(json.dumps(doc, indent=1))
        (tmp / "init").mkdir()
        np.savez_compressed(tmp / "init" / "tracks.npz",
                            **{f"part{k}_{name}": v for k, d in res.tracks.items() for name, v in d.items()})

    write_atomically(out, fill)
