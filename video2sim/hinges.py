"""Edge-hinge hypotheses: a turning part's motion tested against hinges along its label's
edges (not in the paper).

Doors, lids and flaps turn about one edge of their face. Where a part's flow tracks slide
(a black door that swings toward the camera fast, seen edge-on at the end: the bench's
fridge_mono_s1 right door), the tracked transforms give an axis that is far off
(AE 23.7 deg, PE 53 cm) and nothing downstream recovers from it. Here the part's dense
label points of one frame (its largest label) give four candidate hinges: the borders of
the points' principal-plane rectangle. Along each, the joint value of every frame is
searched against depth (icp.joint_search, outward from that frame), then the axis and the
joint values are refined together (icp.refine_screw_joints). A hinge replaces the part's
motion only where its depth agreement (initialise._depth_score, per point and frame) beats
that of the current motion, refined the same way, by ``min_gain``: offline on the mono
bench's 14 R / RT parts, the right hinge came within 0.01-0.03 of a correctly found door's
refined motion, and beat the fridge's lost right door by 0.16 (AE 23.7 -> 1.9 deg). Slides
are left alone: under monocular depth a drawer's own motion scores low (its slide values
come from the tracks' pixels, slide_fit.py); offline, a hinge beat one mono drawer's motion
by 0.45, and the flat door's by 0.1 while turning it only 1-3 deg."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from video2sim.icp import refine_screw_joints
from video2sim.initialise import _depth_score, _orient, _search_joint, mask_points
from video2sim.metrics import axis_angle_deg, line_distance


@dataclass
class HingeConfig:
    enabled: bool = True
    min_gain: float = 0.05  # depth agreement (per point and frame) a hinge must add over the refined current motion
    sigma: float = 0.01  # m, the agreement's depth tolerance (initialise._depth_score)
    edge_quantile: float = 0.02  # the label rectangle's borders: these quantiles of the points along each side
    max_points: int = 1500
    min_points: int = 200
    span_deg: float = 15.0  # joint search per frame around the previous frame's value
    same_deg: float = 5.0  # a hinge this close to the current axis (and same_cm to its line) is not tried
    same_cm: float = 3.0
    polish_rounds: int = 1  # joint values searched again near their values on the refined hinge, then refined again,
    polish_reach: float = 0.15  # for a hinge whose score is within this of the bar (it raised the test door's by 0.06)


def edge_hinges(pts: np.ndarray, q: float = 0.02) -> list[tuple[np.ndarray, np.ndarray]]:
    """The four border lines of points pts [P, 3] on a roughly planar face: along each of the
    face's two principal directions, through the ``q`` and 1 - q quantiles across it.
    Returns [(direction [3], point [3])] * 4."""
    c = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - c, full_matrices=False)
    out = []
    for along, across in ((vt[0], vt[1]), (vt[1], vt[0])):
        for x in np.quantile((pts - c) @ across, [q, 1.0 - q]):
            out.append((along.copy(), c + x * across))
    return out


def _search_hinge(src, src_n, d, q, a: int, n: int, clouds, K, c2w, span: float) -> np.ndarray:
    """Joint values [N] of a turn about (d, q) from frame a (0 there), each frame searched near
    its neighbour's, outward from a."""
    phi, alpha = np.zeros(n), np.zeros(n)
    for t in range(a + 1, n):
        _search_joint(src, src_n, d, q, "R", phi, alpha, t, t - 1, clouds, K, c2w, span=(span, 0.04))
    for t in range(a - 1, -1, -1):
        _search_joint(src, src_n, d, q, "R", phi, alpha, t, t + 1, clouds, K, c2w, span=(span, 0.04))
    return phi


def check_hinges(motions: list, labels: list[np.ndarray], clouds, K, c2w, cfg: HingeConfig, phi_min: float,
                 progress=lambda it: it) -> tuple[list, dict]:
    """Each R / RT motion of ``motions`` (PartMotion, part k = labels' id k) tested against its
    label's edge hinges (module docstring); labels [N] label maps [H, W]. Returns the motions
    (a replaced one is R about the winning hinge, joint values from frame 0, opening positive)
    and {part id: {"anchor", "score_current", "score_refined", "scores": [per hinge tried],
    "replaced"}}."""
    out, info = list(motions), {}
    n = len(labels)
    for k, pm in progress(list(enumerate(motions, start=1))):
        if pm.motion_type not in ("R", "RT"):
            continue
        areas = [(lab == k).sum() for lab in labels]
        a = int(np.argmax(areas))
        src, src_n = mask_points(clouds[a], c2w[a], labels[a] == k, max_pts=cfg.max_points)
        if len(src) < cfg.min_points:
            continue

        def score(m) -> float:
            return _depth_score(src, src_n, m.transforms(), clouds, K, c2w, cfg.sigma, ref=a)

        def refined(d, q, mt, phi, alpha):  # -> the motion from frame a, refined against every frame's depth
            d, q, phi, alpha, _, _ = refine_screw_joints(src, src_n, d, q, mt, phi, alpha, clouds, K, c2w, ref=a)
            return replace(pm, motion_type=mt, direction=d, point=q, phi=phi, alpha=alpha, pitch=None)

        rel = pm.relative_to(a)
        s_cur = score(rel)
        s_ref = score(refined(rel.direction, rel.point, pm.motion_type, rel.phi, rel.alpha))
        bar = max(s_cur, s_ref) + cfg.min_gain
        best, scores = None, []
        for d, q in edge_hinges(src, cfg.edge_quantile):
            if (axis_angle_deg(d, pm.direction) < cfg.same_deg
                    and 100.0 * line_distance(q, d, pm.point, pm.direction) < cfg.same_cm):
                continue  # the current axis, refined above
            phi = _search_hinge(src, src_n, d, q, a, n, clouds, K, c2w, np.radians(cfg.span_deg))
            m = refined(d, q, "R", phi, np.zeros(n))
            s = score(m)
            for _ in range(cfg.polish_rounds if s > bar - cfg.polish_reach else 0):
                # the search held values short of the turn: again, near them, on the refined axis
                phi = m.phi.copy()
                for t in range(n):
                    if t != a:
                        _search_joint(src, src_n, m.direction, m.point, "R", phi, np.zeros(n), t, t, clouds, K, c2w,
                                      span=(np.radians(3.0), 0.01), steps=13, min_gain=0.02)
                m2 = refined(m.direction, m.point, "R", phi, np.zeros(n))
                s2 = score(m2)
                if s2 <= s:
                    break
                m, s = m2, s2
            scores.append(s)
            if s > bar and np.abs(m.phi).max() >= phi_min and (best is None or s > best[0]):
                best = (s, m)
        info[str(k)] = {"anchor": a, "score_current": s_cur, "score_refined": s_ref, "scores": scores,
                        "replaced": best is not None}
        if best is not None:
            m = best[1]
            d, phi, alpha = _orient(m.direction, m.phi - m.phi[0], np.zeros(n), "R")
            out[k - 1] = replace(pm, motion_type="R", direction=d, point=m.point, phi=phi, alpha=alpha, pitch=None)
    return out, info
