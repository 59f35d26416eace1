"""Depth-based registration of a part's frame-0 points along its screw axis: an exhaustive
joint-value search (1 DOF for R / T, 2 for RT) that follows a part after its flow tracks die,
and a point-to-plane refinement of the axis over every frame. Constrained to the axis, the
fits do not slide along a flat door the way free 6-DOF ICP does."""

from __future__ import annotations

import numpy as np

from video2sim.geometry import backproject, project, screw_transform
from video2sim.screw import apply


def depth_normals(points: np.ndarray) -> np.ndarray:
    """Per-pixel normals [H, W, 3] from back-projected points [H, W, 3] (central differences)."""
    dx = np.zeros_like(points)
    dy = np.zeros_like(points)
    dx[:, 1:-1] = points[:, 2:] - points[:, :-2]
    dy[1:-1] = points[2:] - points[:-2]
    n = np.cross(dx, dy)
    return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)


def frame_cloud(depth: np.ndarray, K: np.ndarray, c2w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World points [H, W, 3], normals [H, W, 3] and validity [H, W] of one frame."""
    P = backproject(depth, K, c2w)
    N = depth_normals(P)
    valid = depth > 0
    v = valid.copy()
    v[:, 1:-1] &= valid[:, 2:] & valid[:, :-2]
    v[1:-1] &= valid[2:] & valid[:-2]
    v[[0, -1], :] = False
    v[:, [0, -1]] = False
    return P, N, v


def _assoc(Q: np.ndarray, nQ: np.ndarray, cloud, K, c2w, max_dist: float):
    """Projective association: transformed points Q [P, 3] with normals nQ [P, 3] -> the
    frame's surface point and normal at their pixel, kept where visible, front-facing and
    within max_dist in depth. Returns (mask [P], target points [p, 3], normals [p, 3])."""
    P, N, valid = cloud
    h, w = valid.shape
    uv, z = project(Q, K, c2w)
    x = np.floor(uv[:, 0]).astype(int)
    y = np.floor(uv[:, 1]).astype(int)
    m = (z > 0) & (x >= 0) & (x < w) & (y >= 0) & (y < h)
    idx = np.flatnonzero(m)
    m[idx] = valid[y[idx], x[idx]]
    idx = np.flatnonzero(m)
    tgt = P[y[idx], x[idx]]
    cam = c2w[:3, 3]
    facing = np.einsum("ij,ij->i", nQ[idx], cam - Q[idx]) > 0
    close = np.abs(np.einsum("ij,ij->i", tgt - Q[idx], (Q[idx] - cam) / np.linalg.norm(Q[idx] - cam, axis=1, keepdims=True))) < max_dist
    keep = facing & close
    m[idx[~keep]] = False
    idx = idx[keep]
    return m, P[y[idx], x[idx]], N[y[idx], x[idx]]


def _transform_jacobian(src: np.ndarray, nt: np.ndarray, dT: np.ndarray) -> np.ndarray:
    """Point-to-plane residual columns for transform changes: the residual
    r = n . (T src - tgt) is linear in T, so a parameter step that changes T by dT [K, 4, 4]
    changes r by n . (dT src) exactly. src [p, 3] (associated points, frame 0), nt [p, 3]
    (target normals) -> [p, K]. Replaces one full residual evaluation per parameter."""
    outer = (nt[:, :, None] * src[:, None, :]).reshape(len(src), 9)  # [p, 9]: n_i src_j
    return outer @ dT[:, :3, :3].reshape(len(dT), 9).T + nt @ dT[:, :3, 3].T


def refine_screw(src: np.ndarray, src_n: np.ndarray, direction, point, kind: str, phi: np.ndarray,
                 alpha: np.ndarray, clouds, K, c2w, rounds: int = 3, max_dist: float = 0.03):
    """Refine one screw axis, joint values phi / alpha [N] held fixed, against every frame's
    depth where the part has moved (point-to-plane, projective association, Huber weights;
    Gauss-Newton steps on 2 direction + 2 position parameters, direction only for T).
    src [P, 3] / src_n [P, 3]: the part at frame 0. Returns (direction [3], point [3])."""
    d, q, _, _, _, _ = refine_screw_joints(src, src_n, direction, point, kind, phi, alpha, clouds, K, c2w, rounds=rounds,
                                        max_dist=max_dist, free_joints=False)
    return d, q


def refine_screw_joints(src: np.ndarray, src_n: np.ndarray, direction, point, kind: str, phi: np.ndarray,
                        alpha: np.ndarray, clouds, K, c2w, rounds: int = 30, max_dist: float = 0.03,
                        free_joints: bool = True, huber: float = 0.005, huber_start: float = 0.02,
                        min_assoc: int = 30, tol: float = 1e-4, fix_direction: bool = False, ref: int = 0):
    """Refine one screw axis and, with ``free_joints``, the joint values phi / alpha [N] of the
    frames where the part has moved, together against those frames' depth (point-to-plane,
    projective association re-made each round, Huber weights shrinking from huber_start to
    huber; Levenberg-Marquardt steps with a step-doubling test on 2 direction + 2 position
    parameters (direction only for T) plus one or two per frame). Fitted together, a tilted
    axis cannot hide behind joint values that were measured along it: tracks sliding on a
    plain door leave a rotation about the door's normal in its tracked transforms, which tilts
    the fitted axis by degrees and over-rotates the frames measured along it, and refining the
    axis with those joint values held keeps both. src [P, 3] / src_n [P, 3]: the part at
    frame 0. Returns (direction [3], point [3], phi [N], alpha [N], frames [list]: those whose
    depth took part (at least min_assoc points associated)). With ``fix_direction``, the
    direction is held and only the position (R / RT) and the joint values move. With ``ref``,
    src is the part at that frame instead, and phi / alpha count from it (0 there): the frame
    is left out and its joint values held."""
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    q = np.asarray(point, float).copy()
    phi, alpha = np.asarray(phi, float).copy(), np.asarray(alpha, float).copy()
    n = len(phi)
    use_phi, use_alpha = kind in ("R", "RT"), kind in ("T", "RT")
    na = 4 if use_phi else 2  # axis parameters
    nj = (int(use_phi) + int(use_alpha)) if free_joints else 0  # per-frame parameters
    a = np.array([1.0, 0, 0]) if abs(d[0]) < 0.9 else np.array([0, 1.0, 0])

    def residuals(dv, qv, t, ph, al, assoc=None):  # -> (r [p], assoc)
        T = screw_transform(dv, qv, ph, al)
        if assoc is None:
            assoc = _assoc(apply(T, src), src_n @ T[:3, :3].T, clouds[t], K, c2w[t], max_dist)
        m, tgt, nt = assoc
        return np.einsum("ij,ij->i", apply(T, src[m]) - tgt, nt), assoc

    eps = 1e-5
    frames: list[int] = []
    scale = float("nan")
    for it in range(rounds):
        hub = max(huber, huber_start * 0.8 ** it) if free_joints else huber
        e1 = np.cross(d, a)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(d, e1)

        def axis_of(p):
            dv = d + p[0] * e1 + p[1] * e2
            return dv / np.linalg.norm(dv), q + p[2] * e1 + p[3] * e2

        moved = [t for t in range(n) if t != ref and (abs(phi[t] - phi[ref]) > 0.05 or abs(alpha[t] - alpha[ref]) > 0.01)]
        base = {t: residuals(d, q, t, phi[t], alpha[t]) for t in moved}
        frames = [t for t in moved if len(base[t][0]) >= (min_assoc if free_joints else 1)]
        if not frames or sum(len(base[t][0]) for t in frames) < 10:
            break
        r = np.concatenate([base[t][0] for t in frames])  # [sum p]
        w = 1.0 / np.maximum(1.0, np.abs(r) / hub)  # Huber weights
        ncol = na + nj * len(frames)
        H, g = np.zeros((ncol, ncol)), np.zeros(ncol)  # normal equations, filled frame by frame
        Jw_axis = []  # axis-only columns, for the plain Gauss-Newton solve (without free joints)
        start = 0
        for i, t in enumerate(frames):
            ri, (m, _, nt) = base[t]
            wi = w[start:start + len(ri)]
            start += len(ri)
            T0 = screw_transform(d, q, phi[t], alpha[t])
            moves = []  # the transforms one parameter step eps away: axis parameters, then this frame's joint values
            for k in range(na):
                p = np.zeros(4)
                p[k] = eps
                moves.append(screw_transform(*axis_of(p), phi[t], alpha[t]))
            if nj and use_phi:
                moves.append(screw_transform(d, q, phi[t] + eps, alpha[t]))
            if nj and use_alpha:
                moves.append(screw_transform(d, q, phi[t], alpha[t] + eps))
            Cw = _transform_jacobian(src[m], nt, (np.stack(moves) - T0) / eps) * wi[:, None]  # [p, na + nj]
            if fix_direction:
                Cw[:, :2] = 0.0  # the solves below then leave the direction's two parameters at 0
            cols = np.r_[0:na, na + nj * i:na + nj * (i + 1)]
            H[np.ix_(cols, cols)] += Cw.T @ Cw
            g[cols] += Cw.T @ (ri * wi)
            if not free_joints:
                Jw_axis.append(Cw[:, :na])
        if free_joints:  # a frame whose depth barely constrains its joint value stays put
            H += 1e-3 * np.diag(np.diag(H) + 1e-9)
            step = -np.linalg.solve(H, g)
        else:  # axis only: plain Gauss-Newton, as refine_screw always did
            step = np.linalg.lstsq(np.concatenate(Jw_axis), -r * w, rcond=None)[0]

        def stepped(factor):
            p = np.zeros(4)
            p[:na] = factor * step[:na]
            dv, qv = axis_of(p)
            ph, al = phi.copy(), alpha.copy()
            for i, t in enumerate(frames):
                c = na + nj * i
                if nj and use_phi:
                    ph[t] += factor * step[c]
                    c += 1
                if nj and use_alpha:
                    al[t] += factor * step[c]
            return dv, qv, ph, al

        def cost(cand):  # Huber cost on this round's associations
            dv, qv, ph, al = cand
            e = np.abs(np.concatenate([residuals(dv, qv, t, ph[t], al[t], base[t][1])[0] for t in frames]))
            return float(np.where(e < hub, 0.5 * e ** 2, hub * (e - 0.5 * hub)).sum())

        if free_joints:  # the linearised step undershoots while far off (the Huber weights cut the big residuals): try it doubled
            d, q, phi, alpha = min((stepped(1.0), stepped(2.0)), key=cost)
        else:
            d, q, phi, alpha = stepped(1.0)
        scale = float(1.4826 * np.median(np.abs(r)))
        if np.abs(step[:na]).max() < tol:
            break
    return d, q, phi, alpha, frames, scale


def joint_search(src: np.ndarray, src_n: np.ndarray, direction, point, kind: str, x_prev, depth: np.ndarray, K, c2w,
                 span=(np.radians(25.0), 0.06), steps: int = 51, tol_abs: float = 0.015, tol_rel: float = 0.02,
                 min_gain: float = 0.05, solid: bool = False):
    """Joint value(s) of one frame by exhaustive search around ``x_prev`` ([phi], [alpha] or
    [phi, alpha]): each candidate carries the part's frame-0 points src [P, 3] (normals
    src_n [P, 3]) to the frame, where front-facing points score +1 if the frame's depth agrees
    and -2 if the frame sees through them (occluded points score 0). Coarse grid, then a
    finer one around the best; the previous value is kept unless the best beats it by
    ``min_gain`` (a fraction of the points). Robust where local point-to-plane fits fall
    into wrong minima. With ``solid``, seeing through a point counts against a candidate
    whether or not the point faces the camera (a part turned away still occupies its place):
    otherwise a pose that turns the part away from the camera is never contradicted.
    Returns (x, best score per point)."""
    x_prev = np.atleast_1d(np.asarray(x_prev, float))
    h, w = depth.shape
    cam = c2w[:3, 3]

    def score(cands: np.ndarray) -> np.ndarray:  # cands [C, len(x)]
        out = np.zeros(len(cands))
        for i, x in enumerate(cands):
            phi = x[0] if kind in ("R", "RT") else 0.0
            alpha = x[-1] if kind in ("T", "RT") else 0.0
            T = screw_transform(direction, point, phi, alpha)
            Q = apply(T, src)
            nQ = src_n @ T[:3, :3].T
            uv, z = project(Q, K, c2w)
            px = np.floor(uv).astype(int)
            inside = (z > 0) & (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
            front = inside & (np.einsum("ij,ij->i", nQ, cam - Q) > 0)
            ok = inside if solid else front
            d = np.zeros(len(Q))
            d[ok] = depth[px[ok, 1], px[ok, 0]]
            ok &= d > 0
            tol = tol_abs + tol_rel * z
            agree = ok & front & (np.abs(d - z) < tol)
            through = ok & (d > z + tol)
            out[i] = (agree.sum() - 2.0 * through.sum()) / len(Q)
        return out

    def grid(centre, half, n):
        axes = []
        k = 0
        if kind in ("R", "RT"):
            axes.append(np.linspace(centre[k] - half[0], centre[k] + half[0], n))
            k += 1
        if kind in ("T", "RT"):
            axes.append(np.linspace(centre[k] - half[1], centre[k] + half[1], n))
        mesh = np.meshgrid(*axes, indexing="ij")
        return np.stack([m.ravel() for m in mesh], 1)

    n1 = steps if kind != "RT" else 21
    cands = grid(x_prev, span, n1)
    s = score(cands)
    best = cands[np.argmax(s)]
    fine = (span[0] / (n1 - 1) * 2, span[1] / (n1 - 1) * 2)
    cands = grid(best, fine, 11)
    s2 = score(cands)
    hold = float(score(x_prev[None])[0])
    if s2.max() < hold + min_gain:  # no clear evidence of a change: the part stays where it was
        return x_prev, hold
    return cands[np.argmax(s2)], float(s2.max())
