"""Depth-based registration of a part's frame-0 points along its screw axis: an exhaustive
joint-value search (1 DOF for R / T, 2 for RT) that follows a part after its flow tracks die,
and a point-to-plane refinement of the axis over every frame. Constrained to the axis, the
fits do not slide along a flat door the way free 6-DOF ICP does."""

from __future__ import annotations

import numpy as np

from video2sim.geometry import backproject, screw_transforms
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
    P = np.ascontiguousarray(backproject(depth, K, c2w))  # contiguous: _assoc looks pixels up by flat index
    N = depth_normals(P)
    valid = depth > 0
    v = valid.copy()
    v[:, 1:-1] &= valid[:, 2:] & valid[:, :-2]
    v[1:-1] &= valid[2:] & valid[:-2]
    v[[0, -1], :] = False
    v[:, [0, -1]] = False
    return P, N, v


def _assoc(Q: np.ndarray, nQ: np.ndarray, cloud, K, c2w, max_dist: float, w2c: np.ndarray | None = None):
    """Projective association: transformed points Q [P, 3] with normals nQ [P, 3] -> the
    frame's surface point and normal at their pixel, kept where visible, front-facing and
    within max_dist in depth. w2c: inv(c2w), when the caller has it. Returns (mask [P],
    target points [p, 3], normals [p, 3])."""
    P, N, valid = cloud
    h, w = valid.shape
    if w2c is None:
        w2c = np.linalg.inv(c2w)
    pc = Q @ w2c[:3, :3].T + w2c[:3, 3]  # [P, 3] camera coordinates
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x = np.floor(K[0, 0] * pc[:, 0] / z + K[0, 2])
        y = np.floor(K[1, 1] * pc[:, 1] / z + K[1, 2])
    idx = np.flatnonzero((z > 0) & (x >= 0) & (x < w) & (y >= 0) & (y < h))
    lin = y[idx].astype(np.intp) * w + x[idx].astype(np.intp)  # flat pixel index: one take per array
    ok = valid.reshape(-1)[lin]
    idx, lin = idx[ok], lin[ok]
    tgt = P.reshape(-1, 3)[lin]
    Qi = Q[idx]
    ray = Qi - c2w[:3, 3]  # camera -> point
    facing = np.einsum("ij,ij->i", nQ[idx], ray) < 0
    close = np.abs(np.einsum("ij,ij->i", tgt - Qi, ray)) < max_dist * np.sqrt(np.einsum("ij,ij->i", ray, ray))
    keep = facing & close
    m = np.zeros(len(Q), bool)
    m[idx[keep]] = True
    return m, tgt[keep], N.reshape(-1, 3)[lin[keep]]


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

    w2c = np.linalg.inv(np.asarray(c2w))  # [N, 4, 4]

    def residuals(T, t, assoc=None):  # frame t's part transform T [4, 4] -> (r [p], assoc)
        if assoc is None:
            assoc = _assoc(apply(T, src), src_n @ T[:3, :3].T, clouds[t], K, c2w[t], max_dist, w2c[t])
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
        if not moved:
            break
        T_moved = screw_transforms(d, q, phi[moved], alpha[moved])  # [M, 4, 4]
        base = {t: residuals(T_moved[i], t) for i, t in enumerate(moved)}
        frames = [t for t in moved if len(base[t][0]) >= (min_assoc if free_joints else 1)]
        if not frames or sum(len(base[t][0]) for t in frames) < 10:
            break
        fr = np.array(frames)
        # per frame, the transforms one parameter step eps away: axis parameters, then the frame's joint values
        moves = []
        for k in range(na):
            p = np.zeros(4)
            p[k] = eps
            moves.append(screw_transforms(*axis_of(p), phi[fr], alpha[fr]))
        if nj and use_phi:
            moves.append(screw_transforms(d, q, phi[fr] + eps, alpha[fr]))
        if nj and use_alpha:
            moves.append(screw_transforms(d, q, phi[fr], alpha[fr] + eps))
        T0 = T_moved[[moved.index(t) for t in frames]]  # [F, 4, 4]
        dT = (np.stack(moves, 1) - T0[:, None]) / eps  # [F, na + nj, 4, 4]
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
            Cw = _transform_jacobian(src[m], nt, dT[i]) * wi[:, None]  # [p, na + nj]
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
            Ts = screw_transforms(dv, qv, ph[fr], al[fr])
            e = np.abs(np.concatenate([residuals(Ts[i], t, base[t][1])[0] for i, t in enumerate(frames)]))
            return float(np.where(e < hub, 0.5 * e ** 2, hub * (e - 0.5 * hub)).sum())

        if free_joints:  # the linearised step undershoots while far off (the Huber weights cut the big residuals): try it doubled
            d, q, phi, alpha = min((stepped(1.0), stepped(2.0)), key=cost)
        else:
            d, q, phi, alpha = stepped(1.0)
        scale = float(1.4826 * np.median(np.abs(r)))
        if np.abs(step[:na]).max() < tol:
            break
    return d, q, phi, alpha, frames, scale


def search_scores(src: np.ndarray, src_n: np.ndarray, direction, point, kind: str, cands: np.ndarray,
                  depth: np.ndarray, K, c2w, solid: bool = False, tol_abs: float = 0.015, tol_rel: float = 0.02,
                  batch_points: int = 2_000_000) -> np.ndarray:
    """joint_search's score of each candidate joint value cands [C, 1 or 2] ([phi], [alpha]
    or [phi, alpha]) in one frame (depth [H, W], camera c2w): the part's frame-0 points
    src [P, 3] (normals src_n [P, 3]) carried there, +1 per front-facing point the depth
    agrees with, -2 per point the frame sees through, over P. All candidates at once as
    [C, P] arrays, batch_points points at a time (~50 MB per batch). -> [C]"""
    h, w = depth.shape
    w2c = np.linalg.inv(c2w)
    out = []
    step = max(1, batch_points // max(1, len(src)))
    for i in range(0, len(cands), step):
        c = cands[i:i + step]
        phi = c[:, 0] if kind in ("R", "RT") else np.zeros(len(c))
        alpha = c[:, -1] if kind in ("T", "RT") else np.zeros(len(c))
        M = w2c[None] @ screw_transforms(direction, point, phi, alpha)  # [C, 4, 4]: frame 0 -> this camera
        pc = src @ M[:, :3, :3].transpose(0, 2, 1) + M[:, None, :3, 3]  # [C, P, 3] camera coordinates
        nc = src_n @ M[:, :3, :3].transpose(0, 2, 1)  # [C, P, 3]
        z = pc[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.floor(K[0, 0] * pc[..., 0] / z + K[0, 2])
            v = np.floor(K[1, 1] * pc[..., 1] / z + K[1, 2])
        inside = (z > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        front = inside & (np.einsum("cpi,cpi->cp", nc, -pc) > 0)  # facing the camera (at the origin)
        ok = inside if solid else front.copy()
        d = np.zeros(z.shape)
        d[ok] = depth[v[ok].astype(int), u[ok].astype(int)]
        ok &= d > 0
        tol = tol_abs + tol_rel * z
        agree = ok & front & (np.abs(d - z) < tol)
        through = ok & (d > z + tol)
        out.append((agree.sum(1) - 2.0 * through.sum(1)) / len(src))
    return np.concatenate(out)


def joint_search(src: np.ndarray, src_n: np.ndarray, direction, point, kind: str, x_prev, depth: np.ndarray, K, c2w,
                 span=(np.radians(25.0), 0.06), steps: int = 51, tol_abs: float = 0.015, tol_rel: float = 0.02,
                 min_gain: float = 0.05, solid: bool = False, pitch: float | None = None):
    """Joint value(s) of one frame by exhaustive search around ``x_prev`` ([phi], [alpha] or
    [phi, alpha]): each candidate carries the part's frame-0 points src [P, 3] (normals
    src_n [P, 3]) to the frame, where front-facing points score +1 if the frame's depth agrees
    and -2 if the frame sees through them (occluded points score 0). Coarse grid, then a
    finer one around the best; the previous value is kept unless the best beats it by
    ``min_gain`` (a fraction of the points). Robust where local point-to-plane fits fall
    into wrong minima. With ``solid``, seeing through a point counts against a candidate
    whether or not the point faces the camera (a part turned away still occupies its place):
    otherwise a pose that turns the part away from the camera is never contradicted. With
    ``pitch`` (kind RT, a helical part), only phi is searched and alpha = pitch * phi.
    Returns (x, best score per point)."""
    x_prev = np.atleast_1d(np.asarray(x_prev, float))

    def score(cands: np.ndarray) -> np.ndarray:  # cands [C, len(x)] -> [C]
        return search_scores(src, src_n, direction, point, kind, cands, depth, K, c2w, solid, tol_abs, tol_rel)

    def grid(centre, half, n):
        axes = []
        k = 0
        if kind in ("R", "RT"):
            axes.append(np.linspace(centre[k] - half[0], centre[k] + half[0], n))
            k += 1
        if kind in ("T", "RT"):
            axes.append(np.linspace(centre[k] - half[1], centre[k] + half[1], n))
        if pitch is not None:  # alpha follows phi
            return np.stack([axes[0], pitch * axes[0]], 1)
        mesh = np.meshgrid(*axes, indexing="ij")
        return np.stack([m.ravel() for m in mesh], 1)

    if pitch is not None and kind != "RT":
        raise ValueError(f"a pitch ties alpha to phi: kind must be RT, not {kind}")
    n1 = steps if kind != "RT" or pitch is not None else 21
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
