"""Motion-type judgement and pruning at iter_judge (paper Sec. 4.4, thresholds Sec. 5.4) and
the pitch of RT parts (helical vs cylindrical)."""

from __future__ import annotations

import numpy as np

from video2sim.screw import fit_pitch  # noqa: F401  (re-exported: train and the tests import it from here)


def enclosing_radius(points: np.ndarray) -> float:
    """Radius of (approximately) the smallest sphere enclosing points [M, 3]: Ritter's
    bounding sphere on the points within the 1st-99th percentile box (outlier-robust)."""
    lo, hi = np.percentile(points, [1, 99], axis=0)
    p = points[((points >= lo) & (points <= hi)).all(1)]
    if len(p) == 0:
        p = points
    a = p[0]
    b = p[np.argmax(np.linalg.norm(p - a, axis=1))]
    c = p[np.argmax(np.linalg.norm(p - b, axis=1))]
    centre, r = (b + c) / 2, np.linalg.norm(b - c) / 2
    for x in p[np.linalg.norm(p - centre, axis=1) > r]:
        d = np.linalg.norm(x - centre)
        if d > r:
            r_new = (r + d) / 2
            centre = centre + (d - r_new) / d * (x - centre)
            r = r_new
    return float(r)


def judge(phi: np.ndarray, alpha: np.ndarray, radius: float, phi_min: float, alpha_min_frac: float) -> str | None:
    """The paper's rule on the total rotation / translation (largest |cumulative| value over
    frames, joint values phi, alpha [N]): T, R, RT, or None (not a motion part: pruned)."""
    rot = float(np.abs(phi).max()) >= phi_min
    slide = float(np.abs(alpha).max()) >= alpha_min_frac * radius
    return {(True, False): "T", (False, True): "R", (True, True): "RT"}.get((slide, rot))


def decide(phi: np.ndarray, alpha: np.ndarray, radius: float, explained: dict, phi_min: float,
           alpha_min_frac: float, explain_min: float, init_type: str | None = None,
           explain_min_init: float | None = None) -> str | None:
    """The motion-type decision at iter_judge: a screw component (rotation, translation) is
    part of the type when it is large (the paper's rule, judge()) and when it explains the
    part's loss: switching it off raises the part's loss by at least explain_min of the loss
    so left (explained["R"], explained["T"], from train.explained). A part whose whole
    motion explains less than explain_min of its static loss (explained["motion"]) is not
    a motion part (None: pruned). Where the whole motion explains enough but neither large
    component does alone, the larger-explaining large one is kept. A component that the
    initialisation's own model selection also found (init_type, from the tracks) needs only
    explain_min_init: two independent tests agree (a swivel chair's rise, 9 cm in the second
    half of the video, explains 0.16 of its loss)."""
    big = judge(phi, alpha, radius, phi_min, alpha_min_frac)
    if big is None or explained["motion"] < explain_min:
        return None

    def bar(c):
        return explain_min_init if explain_min_init is not None and init_type and c in init_type else explain_min

    rot = "R" in big and explained["R"] >= bar("R")
    slide = "T" in big and explained["T"] >= bar("T")
    if not (rot or slide):
        cands = [c for c in "RT" if c in big]
        best = max(cands, key=lambda c: explained[c])
        rot, slide = best == "R", best == "T"
    return {(True, False): "T", (False, True): "R", (True, True): "RT"}[(slide, rot)]


