"""Per-frame slide of a part that the initialisation called R (its type has no slide),
fitted to the part's track correspondences about the init's axis. The 2DGS optimisation
starts from the init's joint values (config.joint_init "init"): a component that starts at
zero in every frame has to be learned frame by frame (each frame's parameter moves only
when that frame is sampled), and a true one (the rise of a swivel chair the init called R)
is still under-fit when the motion type is judged. A filled slide is judged like every
other component (train.explained): a spurious one explains nothing and is dropped."""

from __future__ import annotations

import numpy as np


def fill_slide(d: np.ndarray, q: np.ndarray, phi: np.ndarray, Xt: np.ndarray, tol: float,
               min_tracks: int) -> np.ndarray:
    """Slide alpha [N] along the unit axis d [3] through q [3] that, after the rotation phi [N],
    carries the frame-0 points Xt[:, 0] to Xt[:, t] (tracks Xt [M, N, 3], NaN = invalid):
    per frame the median, over the tracks the rotation explains (residual across the axis
    < tol metres: a slide cannot change it), of the residual along d. Frames with fewer than
    min_tracks such tracks take the previous frame's value (the tracks of a door seen
    edge-on go astray by decimetres: they must not make a slide)."""
    n = Xt.shape[1]
    alpha = np.zeros(n)  # [N]
    ok0 = np.isfinite(Xt[:, 0]).all(-1)  # [M]
    for t in range(1, n):
        ok = ok0 & np.isfinite(Xt[:, t]).all(-1)
        res = Xt[ok, t] - ((Xt[ok, 0] - q) @ _rot(d, phi[t]).T + q)  # [m, 3]
        along = res @ d  # [m]
        inl = np.linalg.norm(res - np.outer(along, d), axis=1) < tol
        alpha[t] = float(np.median(along[inl])) if inl.sum() >= min_tracks else alpha[t - 1]
    return alpha


def _rot(d: np.ndarray, phi: float) -> np.ndarray:
    """Rotation [3, 3] by phi about the unit axis d [3] (Rodrigues)."""
    K = np.array([[0, -d[2], d[1]], [d[2], 0, -d[0]], [-d[1], d[0], 0]])
    return np.eye(3) + np.sin(phi) * K + (1 - np.cos(phi)) * K @ K
