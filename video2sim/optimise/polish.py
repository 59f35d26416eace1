"""After the optimisation: each moving part's axis (direction, and position for a hinge) and
joint values re-fitted to the observed depth (not in the paper).

The photometric losses pin a hinge's direction only to about a degree, and leave its surface,
and with it the axis line, free to slide along the viewing rays: the optimised Gaussians of the
sensor bench's parts sit 1-2 cm behind the depth they started on (laptop lid median +1.8 cm),
the axis lines came out 0.5-2 cm from the truth where the initialisation's, fitted to depth,
were 0.03-0.9 cm off, and the directions 0.2-2.2 deg off; the drawers' slides 0.2-0.6 deg.

Here the part's dense label points of one frame (its anchor) are registered to every other
frame's depth (icp.refine_screw_joints, point-to-plane) under the motion relative to the
anchor, from the optimised motion: first with its direction held, then free. The points stay
where the anchor's depth put them: carried to frame 0 by the motion being corrected, as this
module did at first, they took that motion's error along (the sensor laptop lid's free fit
stayed 1.1-1.4 deg off from a 0.9 deg start; 0.15 anchored). One anchor's fit is still 0.1-0.9
deg off (label borders, the anchor frame's own depth noise; a slide's now and then 1-2.6 deg),
differently for each anchor, so the fit is made from several anchors spread over the joint
range and their axes averaged, leaving out the farthest third. Offline, from the sensor
bench's pre-polish motions (fast, seed 0, 11 hinges): mean AE with one anchor at frame 0 (the
old polish) 0.50 deg, one anchored at the largest label 0.37, the plain mean of four anchors
0.20, of six 0.15. In the pipeline: see OptimConfig.polish_anchors."""

from __future__ import annotations

from dataclasses import replace

import numpy as np


def polish_axes(cap, labels: list[np.ndarray], res, min_gain: float, sigma: float, min_share: float = 0.5,
                min_points: int = 100, free_direction: bool = True, free_tol: float = 2.5e-3, anchors: int = 6,
                max_points: int = 4000, min_area: float = 0.5, slides: bool = True, skip=()) -> dict:
    """Re-fit the axis and joint values of every retained R / RT part (and, with ``slides``, T
    part) of the optimiser's result ``res`` (in place) to the capture's depth, but those in
    ``skip`` (ids 1..), from up to ``anchors`` frames (_anchor_frames)
    whose label points (at most max_points) are each registered to the other frames: first the
    axis position and joints with the direction held, then, with ``free_direction``, the
    direction too from there; the second fit is taken unless its depth agreement
    (initialise._depth_score with ``sigma``, per point and frame) is more than ``free_tol`` below
    the first's (it vetoes a clear loss only: the agreement is nearly flat in the direction).
    The anchors' axes are averaged (_mean_axis: a trimmed mean), and the joint values and
    position fitted once more at the first anchor with that direction held. A slide's
    direction, fitted to a drawer front alone, is ill-posed (point-to-plane sees the slide,
    not the direction); the anchors where it is open show its sides as well.
    A part takes the re-fit only if its agreement there gains at least ``min_gain`` over the
    optimised motion's. ``labels``: label maps [H, W] per frame in res.parts' ids 1..
    (pipeline.rendered_labels: the optimised scene's; fitted to the init's, the sensor
    cupboard's doors stayed 0.5-1.4 deg off). Only the frames where at least ``min_share`` of an
    anchor's points face the camera take part (optimise/turned.py's rule): fitted to the inner
    face that a door turned past ~80 deg shows, the front face's points pulled the shipped
    sample's hinge 2 cm off by the board's thickness. Parts that kept the init's motion
    (res.stats["init_motion"]) are left alone. The motions replaced are kept in
    res.trained_parts: the Gaussians were trained under them, and render the label maps right
    only under them.
    Returns {part id: {"shift_cm", "turn_deg", "score_before", "score_after", "anchors": [frame,
    ...], "anchor_turn_deg": [each anchor's axis from the mean], "free_taken": [bool per
    anchor], "kept"}}."""
    from video2sim.icp import frame_cloud
    from video2sim.metrics import axis_angle_deg

    c2w = cap.c2w_cv
    clouds = None
    out = {}
    for k, pm in enumerate(res.parts, start=1):
        turning = pm.motion_type in ("R", "RT")
        if not (turning or slides) or k in skip or k in res.stats.get("init_motion", []):
            continue
        frames = _anchor_frames([(lab == k).sum() for lab in labels], pm.phi if turning else pm.alpha, anchors,
                                min_area)
        if clouds is None:
            clouds = [frame_cloud(cap.depth(i), cap.K, c2w[i]) for i in range(cap.num_frames)]
        fits = []  # (anchor, its data, motion, free taken)
        for a in frames:
            data = _anchor_data(a, labels[a] == k, pm, clouds, cap, min_share, max_points)
            if len(data[0]) < min_points:
                continue
            held, score_held = _fit(pm, True, a, data, cap, sigma)  # the position first, the direction held
            new, taken = held, False
            if free_direction:  # then the direction too, from there
                free, score_free = _fit(held, False, a, data, cap, sigma)
                if score_free >= score_held - free_tol:
                    new, taken = free, True
            fits.append((a, data, new, taken))
        if not fits:
            continue
        d, q = _mean_axis([f[2] for f in fits], pm.direction)
        a0, data = fits[0][:2]
        before = _score(pm, a0, data, cap, sigma)
        new, after = _fit(replace(pm, direction=d, point=q), True, a0, data, cap, sigma)
        dq = new.point - pm.point
        shift = float(np.linalg.norm(dq - (dq @ pm.direction) * pm.direction)) if turning else 0.0
        kept = after >= before + min_gain
        if kept:
            if getattr(res, "trained_parts", None) is None:
                res.trained_parts = list(res.parts)
            res.parts[k - 1] = new
        out[str(k)] = {"shift_cm": 100 * shift, "turn_deg": axis_angle_deg(new.direction, pm.direction),
                       "score_before": before, "score_after": after, "anchors": [f[0] for f in fits],
                       "anchor_turn_deg": [axis_angle_deg(f[2].direction, d) for f in fits],
                       "free_taken": [f[3] for f in fits], "kept": bool(kept)}
    return out


def _anchor_frames(areas, phi: np.ndarray, n: int, min_area: float) -> list[int]:
    """Up to n anchor frames of a part from its label areas [N] (pixels) and joint values phi [N]:
    the largest label first, then frames whose label is at least min_area of the largest, spread
    evenly over their joint values."""
    areas = np.asarray(areas, float)
    first = int(np.argmax(areas))
    cand = np.flatnonzero(areas >= min_area * areas[first])
    by_joint = cand[np.argsort(phi[cand], kind="stable")]
    picks = [int(by_joint[int(round(f * (len(by_joint) - 1)))]) for f in np.linspace(0.0, 1.0, n)]
    return list(dict.fromkeys([first] + picks))[:n]


def _anchor_data(a: int, mask: np.ndarray, pm, clouds, cap, min_share: float, max_points: int) -> tuple:
    """The anchor frame a's label points [P, 3] / normals [P, 3] (mask [H, W]) and the frames'
    clouds, emptied where fewer than min_share of those points face the camera under pm."""
    from video2sim.initialise import mask_points
    from video2sim.optimise.turned import facing_share

    src, src_n = mask_points(clouds[a], cap.c2w_cv[a], mask, max_pts=max_points)
    if len(src) == 0:
        return src, src_n, clouds
    # frames where that face is turned away show the part's other face, a board's thickness off: no say there
    facing = facing_share(src, src_n, _relative(pm, a), cap.c2w_cv) >= min_share  # [N]
    seen = [c if f else (c[0], c[1], np.zeros_like(c[2])) for c, f in zip(clouds, facing)]
    return src, src_n, seen


def _relative(pm, a: int):
    """pm with its joint values counted from frame a (PartMotion.relative_to)."""
    return pm.relative_to(a)


def _score(pm, a: int, data: tuple, cap, sigma: float) -> float:
    from video2sim.initialise import _depth_score

    src, src_n, seen = data
    return _depth_score(src, src_n, _relative(pm, a).transforms(), seen, cap.K, cap.c2w_cv, sigma, ref=a)


def _fit(pm, fix_direction: bool, a: int, data: tuple, cap, sigma: float) -> tuple:
    """One re-fit of motion pm to the frames' depth from anchor frame a's points (data:
    _anchor_data) -> (the re-fitted PartMotion, its joint values counted from frame 0 again,
    and its depth agreement at the anchor)."""
    from video2sim.icp import refine_screw_joints

    src, src_n, seen = data
    rel = _relative(pm, a)
    d, q, phi, alpha, _, _ = refine_screw_joints(src, src_n, rel.direction, rel.point, rel.motion_type, rel.phi,
                                                 rel.alpha, seen, cap.K, cap.c2w_cv, fix_direction=fix_direction,
                                                 ref=a)
    phi, alpha = phi - phi[0], alpha - alpha[0]
    pitch = None if pm.pitch is None else float(phi @ alpha / (phi @ phi))  # helical: refitted to the new joints
    new = replace(pm, direction=d, point=q, phi=phi, alpha=alpha, pitch=pitch)
    return new, _score(new, a, data, cap, sigma)


def _mean_axis(motions: list, ref_dir: np.ndarray, trim: float = 1 / 3) -> tuple[np.ndarray, np.ndarray]:
    """Trimmed mean of several fits' axis lines: directions turned to agree with ref_dir [3] and
    averaged, then averaged again without the ``trim`` share farthest from that mean (one
    anchor's fit now and then lands 1-2.6 deg off: offline, 6 anchors, sensor bench, mean AE of
    9 hinges 0.18 -> 0.15 deg, of 6 drawers 0.24 -> 0.12); the kept lines' points nearest the
    first kept one's, averaged (a slide's point means nothing)."""
    from video2sim.metrics import axis_angle_deg

    ds = np.array([m.direction * np.sign(m.direction @ ref_dir) for m in motions])  # [A, 3]
    d = ds.mean(axis=0)
    d /= np.linalg.norm(d)
    keep = np.sort(np.argsort([axis_angle_deg(x, d) for x in ds], kind="stable")[: len(ds) - int(trim * len(ds))])
    d = ds[keep].mean(axis=0)
    d /= np.linalg.norm(d)
    q0 = motions[keep[0]].point
    qs = [motions[i].point + ((q0 - motions[i].point) @ motions[i].direction) * motions[i].direction for i in keep]
    return d, np.mean(qs, axis=0)
