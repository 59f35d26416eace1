"""A second start for hinges under monocular depth: each hinge's axis direction is also tried
along its face's edge, and per part the start whose short optimisation renders the part's
pixels better is kept for the full one (not in the paper).

The optimisation refines an axis within the basin of its start only: started 18.8 deg off
(laptop_mono_s2, held-out seed: the lid closed edge-on at frame 0), the lid's hinge ended
16.7 deg off, at a rendering error (L1, every third frame) of 0.00778, while started from the
true direction it ended 1.3 deg off at 0.00733: a lower loss the optimiser never reached
(4x the direction's learning rate: 14.8 deg). Doors and lids turn about an edge of their
face, and the face's principal directions, from the depth points of its largest label, are a
start that does not share the tracks' error (from the final labels: on that lid 5.0 deg off,
on laptop_mono_s1's 1.8 (init 3.2), door_mono_s1's 1.2 (2.3), fridge_mono_s2's left door 2.0
(10.5); on a door already within 1-2 deg the edge is no better, cupboard_mono_s1: 0.9-3.8 vs
0.1-2.5, which the screening must tell). The face is taken from the labels that a short
optimisation from the init renders: the init's own labels of that fridge door are no face
(its principal directions 36 and 71 deg off its axis). Both starts are optimised for
``cfg.start_iterations`` with every part at once (the parts' pixels barely overlap), the
parts' rendering errors measured inside their init labels (dilated) over every frame, and an
edge start is kept where it lowers its part's error by ``cfg.start_min_gain``."""

from __future__ import annotations

from dataclasses import replace

import numpy as np


def edge_directions(frames: list, parts: list, max_deg: float, min_deg: float, min_points: int = 50,
                    fallback: list | None = None) -> dict:
    """{part id: unit direction [3]} for each R part whose face, the depth points of its largest
    label among ``frames`` (render resolution), has a principal direction between ``min_deg``
    and ``max_deg`` of its axis (the one nearest the axis: the hinge's edge). A part with fewer
    than ``min_points`` such points takes its face from the frames ``fallback`` instead."""
    from video2sim.geometry import backproject
    from video2sim.metrics import axis_angle_deg

    out = {}
    for k, pm in enumerate(parts, start=1):
        if pm.motion_type != "R":
            continue
        for src in [frames] + ([fallback] if fallback else []):
            j = int(np.argmax([(f.labels == k).sum() for f in src]))
            f = src[j]
            sel = (f.labels == k) & (f.depth > 0)
            if sel.sum() >= min_points:
                break
        else:
            continue
        pts = backproject(f.depth, f.K, f.c2w)[sel]  # [P, 3]
        _, _, vt = np.linalg.svd(pts - pts.mean(axis=0), full_matrices=False)
        d = min(vt[:2], key=lambda v: axis_angle_deg(v, pm.direction))
        ang = axis_angle_deg(d, pm.direction)
        if min_deg <= ang <= max_deg:
            out[k] = d * np.sign(d @ pm.direction)
    return out


def part_errors(res, frames: list, cfg, dilate_px: int = 3) -> dict:
    """{input part id: mean |rendered - observed| RGB error over every frame's init label of
    the part (frames[i].labels == k, dilated by ``dilate_px``)} of an OptimResult ``res``."""
    import cv2
    import torch

    from video2sim.optimise.labels import pose_scene
    from video2sim.optimise.train import _draw, culls

    scene = res.scene
    ker = np.ones((2 * dilate_px + 1,) * 2, np.uint8)
    ids = dict(enumerate(res.kept, start=1))  # the result's part id -> the input's
    err = dict.fromkeys(ids.values(), 0.0)
    cnt = dict.fromkeys(err, 0)
    Ts = {j: pm.transforms() for j, pm in enumerate(res.parts, start=1)}
    with torch.no_grad():
        opac = torch.sigmoid(scene.opacity_logits)
        scales = scene.log_scales.exp()
        bg = torch.as_tensor(cfg.background, dtype=torch.float32)
        for i, f in enumerate(frames):
            mu, qu = pose_scene(scene.means, scene.quats, scene.part, {k: T[i] for k, T in Ts.items()})
            view = torch.as_tensor(np.linalg.inv(f.c2w), dtype=torch.float32)
            K = torch.as_tensor(f.K, dtype=torch.float32)
            h, w = f.depth.shape
            out = _draw(mu, qu, scales, opac, scene, view, K, w, h, bg, cfg, culls(cfg), res.shading, i)
            e = (out["rgb"] - torch.as_tensor(f.image, dtype=torch.float32)).abs().mean(-1).numpy()  # [h, w]
            for k in err:
                m = cv2.dilate((f.labels == k).astype(np.uint8), ker) > 0
                err[k] += float(e[m].sum())
                cnt[k] += int(m.sum())
    return {k: err[k] / cnt[k] for k in err if cnt[k]}


def rendered_frames(res, frames: list) -> list:
    """``frames`` with the label maps an OptimResult ``res`` renders (optimise/labels.py at the
    render resolution, the frames' labels where the render decides nothing), in the input's
    part ids."""
    from video2sim.optimise.labels import render_labels

    Ks = np.stack([f.K for f in frames])
    c2w = np.stack([f.c2w for f in frames])
    h, w = frames[0].depth.shape
    lut = np.zeros(len(res.kept) + 1, np.int64)
    lut[1:] = res.kept  # the result's ids -> the input's
    inv = np.zeros(max(max(int(f.labels.max(initial=0)) for f in frames), max(res.kept, default=0)) + 1, np.int64)
    inv[res.kept] = np.arange(1, len(res.kept) + 1)  # the input's ids -> the result's (0: pruned)
    fallback = [inv[f.labels] for f in frames]
    labels, _ = render_labels(res.scene, res.parts, Ks, c2w, [f.depth for f in frames], w, h, fallback)
    return [replace(f, labels=lut[lab]) for f, lab in zip(frames, labels)]


def screen_starts(frames: list, parts: list, tracks: dict, cfg, held: frozenset, small: frozenset) -> tuple:
    """The parts (PartMotion, ids 1..) to start the full optimisation from: each R part with an
    edge direction takes it where a short optimisation from it lowers the part's rendering
    error (part_errors) by cfg.start_min_gain against the short one from the init. The edge
    comes from the labels that short run renders (rendered_frames: cleaner than the init's,
    fridge_mono_s2's left door 2.0 deg from the true hinge against 36 deg), the init's where
    they hold too few points (edge_directions).
    Returns (parts, info {part id: {"turn_deg", "error_init", "error_edge", "taken"}})."""
    from video2sim.metrics import axis_angle_deg
    from video2sim.optimise.train import optimise

    hinges = [k for k, pm in enumerate(parts, start=1) if pm.motion_type == "R" and k not in held and k not in small]
    if not hinges:
        return parts, {}
    short = replace(cfg, iterations=cfg.start_iterations)
    base = optimise(frames, parts, tracks, short, False, held, small, judge=False)
    alt = edge_directions(rendered_frames(base, frames), parts, cfg.start_max_deg, cfg.start_min_deg, fallback=frames)
    alt = {k: d for k, d in alt.items() if k in hinges}
    if not alt:
        return parts, {}
    edge_parts = [replace(pm, direction=alt[k]) if k in alt else pm for k, pm in enumerate(parts, start=1)]
    errs = [part_errors(base, frames, short),
            part_errors(optimise(frames, edge_parts, tracks, short, False, held, small, judge=False), frames, short)]
    out, info = list(parts), {}
    for k, d in alt.items():
        e0, e1 = errs[0].get(k), errs[1].get(k)
        taken = e0 is not None and e1 is not None and e1 < (1.0 - cfg.start_min_gain) * e0
        if taken:
            out[k - 1] = edge_parts[k - 1]
        info[str(k)] = {"turn_deg": axis_angle_deg(d, parts[k - 1].direction), "error_init": e0, "error_edge": e1,
                        "taken": bool(taken)}
    return out, info
