"""Rigid registration and screw (Chasles) decomposition for motion-axis initialisation
(paper Sec. 4.3): Kabsch, RANSAC on correspondences, screw axis from (R, t), the
theta_min rule, and one screw axis fitted in closed form to a sequence of per-frame transforms."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation



def kabsch(P: np.ndarray, Q: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """Least-squares rigid T [4, 4] with Q ~ R P + t for P, Q [N, 3] (optional weights [N])."""
    w = np.ones(len(P)) if w is None else w
    w = w / w.sum()
    cp, cq = w @ P, w @ Q
    H = (P - cp).T @ ((Q - cq) * w[:, None])
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = cq - R @ cp
    return T


def apply(T: np.ndarray, P: np.ndarray) -> np.ndarray:
    return P @ T[:3, :3].T + T[:3, 3]


def _kabsch_batch(P: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Kabsch on a batch of equally weighted point sets P, Q [B, k, 3] -> R [B, 3, 3], t [B, 3]."""
    cp, cq = P.mean(1), Q.mean(1)  # [B, 3]
    H = np.einsum("bki,bkj->bij", P - cp[:, None], Q - cq[:, None])  # [B, 3, 3]
    U, _, Vt = np.linalg.svd(H)
    V, Ut = np.swapaxes(Vt, 1, 2), np.swapaxes(U, 1, 2)
    D = np.tile(np.eye(3), (len(P), 1, 1))
    D[:, 2, 2] = np.sign(np.linalg.det(V @ Ut))
    R = V @ D @ Ut
    return R, cq - np.einsum("bij,bj->bi", R, cp)


def ransac_rigid(P: np.ndarray, Q: np.ndarray, thresh: np.ndarray | float, iters: int = 200,
                 rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Robust rigid fit Q ~ T P: RANSAC on minimal 3-point samples (all hypotheses scored at
    once), then Kabsch on inliers (twice). ``thresh`` per point or scalar (metres). Returns
    (T [4, 4], inliers [N] bool)."""
    rng = rng or np.random.default_rng(0)
    n = len(P)
    best = np.zeros(n, bool)
    if n < 3:
        return np.eye(4), best
    idx = np.stack([rng.choice(n, 3, replace=False) for _ in range(iters)])  # [I, 3]
    A, B = P[idx], Q[idx]  # [I, 3, 3]
    ok = np.linalg.norm(np.cross(A[:, 1] - A[:, 0], A[:, 2] - A[:, 0]), axis=1) >= 1e-6
    if ok.any():
        R, t = _kabsch_batch(A[ok], B[ok])
        res = np.linalg.norm(np.einsum("bij,nj->bni", R, P) + t[:, None] - Q[None], axis=2)  # [I', N]
        count = (res < thresh).sum(1)
        best = res[int(np.argmax(count))] < thresh
    if best.sum() < 3:
        return np.eye(4), best
    for _ in range(2):
        T = kabsch(P[best], Q[best])
        best = np.linalg.norm(apply(T, P) - Q, axis=1) < thresh
        if best.sum() < 3:
            break
    return T, best


@dataclass
class Screw:
    direction: np.ndarray  # [3] unit
    point: np.ndarray  # [3] on the axis (closest to the part centroid)
    angle: float  # rotation about direction, rad
    slide: float  # translation along direction, m


def screw_from_transform(T: np.ndarray, centroid: np.ndarray) -> Screw:
    """Chasles: any rigid motion is a rotation about a line plus a slide along it."""
    rv = Rotation.from_matrix(T[:3, :3]).as_rotvec()
    angle = float(np.linalg.norm(rv))
    t = T[:3, 3]
    if angle < 1e-9:
        n = np.linalg.norm(t)
        d = t / n if n > 0 else np.array([0.0, 0.0, 1.0])
        return Screw(d, centroid.copy(), 0.0, float(n))
    d = rv / angle
    slide = float(d @ t)
    q = np.linalg.lstsq(np.eye(3) - T[:3, :3], t - slide * d, rcond=None)[0]
    q = q + ((centroid - q) @ d) * d
    return Screw(d, q, angle, slide)


def motion_type(max_angle: float, max_slide: float, radius: float, phi_min: float = 0.05 * np.pi,
                alpha_min_frac: float = 0.1) -> str | None:
    """The paper's rule: R if the part turns by >= phi_min, T if it slides >= alpha_min
    (a fraction of its enclosing-sphere radius), RT if both; None if neither."""
    rot = abs(max_angle) >= phi_min
    lin = abs(max_slide) >= alpha_min_frac * radius
    if rot and lin:
        return "RT"
    if rot:
        return "R"
    if lin:
        return "T"
    return None


def fit_axis_to_transforms(Ts: dict, centroid: np.ndarray, kind: str):
    """One screw axis for a set of per-frame transforms {t: [4, 4]} from frame 0 (closed form).

    Direction: principal direction of the rotation vectors (R, RT) or of the centroid
    displacements (T). Point: least squares of (I - R_t) q = t_t - alpha_t d over frames,
    constrained to the plane through the centroid normal to d. Joint values per frame:
    phi_t = rotvec_t . d, alpha_t = d . (T_t c - c) for the part centroid c (exact for a screw
    about the line; measured at the centroid, not the world origin, so that a small error in d
    leaks only angle x |c - axis| into the slide instead of angle x |origin - axis|).
    Returns (d [3], q [3], {t: phi}, {t: alpha})."""
    frames = sorted(t for t in Ts if t != 0)
    c = centroid
    if kind == "T":
        D = np.array([apply(Ts[t], c[None])[0] - c for t in frames])
        d = np.linalg.svd(D, full_matrices=False)[2][0]
        if (D @ d).sum() < 0:
            d = -d
        return d, c.copy(), {t: 0.0 for t in frames}, {t: float(D[i] @ d) for i, t in enumerate(frames)}
    V = np.array([Rotation.from_matrix(Ts[t][:3, :3]).as_rotvec() for t in frames])
    d = np.linalg.svd(V, full_matrices=False)[2][0]
    if (V @ d).sum() < 0:
        d = -d
    phi = {t: float(V[i] @ d) for i, t in enumerate(frames)}
    alpha = {t: float(d @ (apply(Ts[t], c[None])[0] - c)) for t in frames}
    A = [np.sqrt(1e3) * d[None]]
    b = [np.sqrt(1e3) * np.array([d @ c])]
    for t in frames:
        R = Ts[t][:3, :3]
        A.append(np.eye(3) - R)
        b.append(Ts[t][:3, 3] - alpha[t] * d)
    q = np.linalg.lstsq(np.concatenate(A), np.concatenate(b), rcond=None)[0]
    return d, q, phi, alpha


def fit_pitch(phi: np.ndarray, alpha: np.ndarray, rms_frac: float, rms_max: float) -> tuple[float | None, float]:
    """alpha ~ pitch phi through the origin over frames (phi, alpha [N]). Returns (pitch or None
    when the fit is poor, i.e. two independent joints, rms residual in metres): helical where
    the rms residual is within rms_frac x max|alpha| and rms_max. The initialisation
    (initialise._helix_pitch) and the optimiser's judgement (optimise.train) share it; here,
    not under optimise/, so that `--init-only` does not import torch."""
    if float(phi @ phi) < 1e-12:
        return None, float("inf")
    p = float(phi @ alpha / (phi @ phi))
    rms = float(np.sqrt(np.mean((alpha - p * phi) ** 2)))
    good = rms <= min(rms_max, rms_frac * float(np.abs(alpha).max()))
    return (p if good else None), rms
