"""After the optimisation: each turning part's axis (direction and position) and joint values
re-fitted to the observed depth (not in the paper).

The photometric losses pin a hinge's direction only to about a degree, and leave its surface,
and with it the axis line, free to slide along the viewing rays: the optimised Gaussians of the
sensor bench's parts sit 1-2 cm behind the depth they started on (laptop lid median +1.8 cm),
the axis lines came out 0.5-2 cm from the truth where the initialisation's, fitted to depth,
were 0.03-0.9 cm off, and the directions 0.2-2.2 deg off. Here the part's dense label points
(the frame where its label is largest, carried to frame 0 by the optimised motion) are
registered to every frame's depth (icp.refine_screw_joints, point-to-plane), from the
optimised motion: first with its direction held, then free (sensor bench, fast, the 12 hinges:
AE 1.07 -> 0.62 deg, PE 0.25 -> 0.17 cm; see OptimConfig.polish_direction)."""

from __future__ import annotations

import numpy as np


def polish_axes(cap, labels: list[np.ndarray], res, min_gain: float, sigma: float, min_share: float = 0.5,
                min_points: int = 100, free_direction: bool = True, free_tol: float = 2.5e-3) -> dict:
    """Re-fit the axis and joint values of every retained R / RT part of the optimiser's result
    ``res`` (in place) to the capture's depth: first the axis position and joints with the
    direction held, then, with ``free_direction``, the direction too from there; the second fit
    is taken unless its depth agreement (initialise._depth_score with ``sigma``, per point and
    frame) is more than ``free_tol`` below the first's. Where the free fit took a tilted hinge
    back (sensor bench) it scored from 9e-4 above to 1.8e-3 below the held one; where it tilted
    one that was right, 5.5e-3 to 6.5e-3 below (the laptop lid, 0.93 -> 1.17 deg). The agreement
    is nearly flat in the direction, so here it only vetoes. A part takes the re-fit only if its
    agreement gains at least ``min_gain`` over the optimised motion's. ``labels``: label maps
    [H, W] per frame in res.parts' ids 1.. (pipeline.rendered_labels: the optimised scene's;
    fitted to the init's, the sensor cupboard's doors stayed 0.5-1.4 deg off). Only the frames
    where at least ``min_share`` of those points face the camera take part (optimise/turned.py's
    rule): fitted to the inner face that a door turned past ~80 deg shows, the front face's
    points pulled the shipped sample's hinge 2 cm off by the board's thickness. Parts that kept
    the init's motion (res.stats["init_motion"]) are left alone. The motions replaced are kept
    in res.trained_parts: the Gaussians were trained under them, and render the label maps right
    only under them.
    Returns {part id: {"shift_cm", "turn_deg", "score_before", "score_after", "score_held",
    "score_free" (with free_direction), "kept"}}."""
    from video2sim.icp import frame_cloud
    from video2sim.initialise import _depth_score, mask_points
    from video2sim.metrics import axis_angle_deg
    from video2sim.optimise.turned import facing_share
    from video2sim.screw import apply

    c2w = cap.c2w_cv
    clouds = None
    out = {}
    for k, pm in enumerate(res.parts, start=1):
        if pm.motion_type not in ("R", "RT") or k in res.stats.get("init_motion", []):
            continue
        t = int(np.argmax([(lab == k).sum() for lab in labels]))
        if clouds is None:
            clouds = [frame_cloud(cap.depth(i), cap.K, c2w[i]) for i in range(cap.num_frames)]
        src, src_n = mask_points(clouds[t], c2w[t], labels[t] == k)
        if len(src) < min_points:
            continue
        back = np.linalg.inv(pm.transforms()[t])  # the label's points where the motion puts them at frame 0
        src, src_n = apply(back, src), src_n @ back[:3, :3].T  # [P, 3], [P, 3]
        # frames where that face is turned away show the part's other face, a board's thickness off: no say there
        facing = facing_share(src, src_n, pm, c2w) >= min_share  # [N]
        seen = [c if f else (c[0], c[1], np.zeros_like(c[2])) for c, f in zip(clouds, facing)]
        before = _depth_score(src, src_n, pm.transforms(), seen, cap.K, c2w, sigma)
        new, after = _fit(pm, True, src, src_n, seen, cap, sigma)  # the position first, the direction held
        rec = {"score_held": after}
        if free_direction:  # then the direction too, from there; taken unless the agreement drops by > free_tol
            free, rec["score_free"] = _fit(new, False, src, src_n, seen, cap, sigma)
            if rec["score_free"] >= after - free_tol:
                new, after = free, rec["score_free"]
        dq = new.point - pm.point
        shift = float(np.linalg.norm(dq - (dq @ pm.direction) * pm.direction))
        kept = after >= before + min_gain
        if kept:
            if getattr(res, "trained_parts", None) is None:
                res.trained_parts = list(res.parts)
            res.parts[k - 1] = new
        turn = axis_angle_deg(new.direction, pm.direction)
        out[str(k)] = {"shift_cm": 100 * shift, "turn_deg": turn, "score_before": before, "score_after": after,
                       **rec, "kept": bool(kept)}
    return out


def _fit(pm, fix_direction: bool, src: np.ndarray, src_n: np.ndarray, seen: list, cap, sigma: float) -> tuple:
    """One re-fit of motion pm to the frames' depth ``seen`` from the part's frame-0 points src
    [P, 3] / normals src_n [P, 3] -> (the re-fitted PartMotion, its depth agreement)."""
    from video2sim.icp import refine_screw_joints
    from video2sim.initialise import PartMotion, _depth_score

    d, q, phi, alpha, _, _ = refine_screw_joints(src, src_n, pm.direction, pm.point, pm.motion_type, pm.phi,
                                                 pm.alpha, seen, cap.K, cap.c2w_cv, fix_direction=fix_direction)
    pitch = None if pm.pitch is None else float(phi @ alpha / (phi @ phi))  # helical: refitted to the new joints
    new = PartMotion(pm.motion_type, d, q, phi, alpha, pitch, pm.radius)
    return new, _depth_score(src, src_n, new.transforms(), seen, cap.K, cap.c2w_cv, sigma)
