"""Rigid registration and screw (Chasles) decomposition for motion-axis initialisation
(paper Sec. 4.3): Kabsch, RANSAC on correspondences, screw axis from (R, t), the
theta_min rule, and a joint fit of one screw axis to a whole point-track sequence."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from video2sim.geometry import screw_transform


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


def ransac_rigid(P: np.ndarray, Q: np.ndarray, thresh: np.ndarray | float, iters: int = 200,
                 rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Robust rigid fit Q ~ T P: RANSAC on minimal 3-point samples, then Kabsch on inliers
    (twice). ``thresh`` per point or scalar (metres). Returns (T [4, 4], inliers [N] bool)."""
    rng = rng or np.random.default_rng(0)
    n = len(P)
    best = np.zeros(n, bool)
    if n < 3:
        return np.eye(4), best
    for _ in range(iters):
        idx = rng.choice(n, 3, replace=False)
        if np.linalg.norm(np.cross(P[idx[1]] - P[idx[0]], P[idx[2]] - P[idx[0]])) < 1e-6:
            continue
        T = kabsch(P[idx], Q[idx])
        inl = np.linalg.norm(apply(T, P) - Q, axis=1) < thresh
        if inl.sum() > best.sum():
            best = inl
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


def _perp_basis(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.array([1.0, 0, 0]) if abs(d[0]) < 0.9 else np.array([0, 1.0, 0])
    e1 = np.cross(d, a)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(d, e1)


def fit_screw_sequence(X0: np.ndarray, Xt: np.ndarray, valid: np.ndarray, init: Screw, kind: str,
                       phi0: np.ndarray, alpha0: np.ndarray, scale: np.ndarray | None = None):
    """Fit one axis and per-frame joint values to tracks: X_t,i ~ S(axis, phi_t, alpha_t) X_0,i.

    X0 [M, 3], Xt [M, N, 3] (NaN where invalid), valid [M, N]; kind R (alpha = 0), T (phi = 0,
    axis point free) or RT. phi0/alpha0 [N] initial values (frame 0 fixed at 0). ``scale`` [M]
    divides residuals (noise level per point). Robust (soft-L1) least squares.
    Returns (direction [3], point [3], phi [N], alpha [N])."""
    n = Xt.shape[1]
    frames = [t for t in range(1, n) if valid[:, t].sum() >= 3]
    d0 = init.direction / np.linalg.norm(init.direction)
    e1, e2 = _perp_basis(d0)
    q0 = init.point
    s = np.ones(len(X0)) if scale is None else scale
    use_phi, use_alpha = kind in ("R", "RT"), kind in ("T", "RT")

    def unpack(x):
        d = d0 + x[0] * e1 + x[1] * e2
        d = d / np.linalg.norm(d)
        q = q0 + x[2] * e1 + x[3] * e2
        k = 4
        phi = np.zeros(n)
        alpha = np.zeros(n)
        if use_phi:
            phi[frames] = x[k : k + len(frames)]
            k += len(frames)
        if use_alpha:
            alpha[frames] = x[k : k + len(frames)]
        return d, q, phi, alpha

    def resid(x):
        d, q, phi, alpha = unpack(x)
        out = []
        for t in frames:
            m = valid[:, t]
            T = screw_transform(d, q, phi[t], alpha[t])
            out.append(((apply(T, X0[m]) - Xt[m, t]) / s[m, None]).ravel())
        return np.concatenate(out)

    x0 = [0.0, 0.0, 0.0, 0.0]
    if use_phi:
        x0 += list(phi0[frames])
    if use_alpha:
        x0 += list(alpha0[frames])
    res = least_squares(resid, np.array(x0), loss="soft_l1", f_scale=1.0, max_nfev=60)
    d, q, phi, alpha = unpack(res.x)
    if kind == "T":
        q = init.point
    return d, q, phi, alpha, frames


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
