"""A sliding part's direction from the image motion of its tracks (not in the paper).

The initialisation registers a part's tracked 3D points frame to frame (screw.py, icp.py).
Under monocular depth those points carry each frame's depth error along the viewing rays:
per-frame scale drift and smooth distortion of a few percent move a drawer front 1-3 cm
along the rays at 1.5 m, against a slide of 20-30 cm, and the slide direction comes out
3-5 deg off (mono bench drawers). The tracks' pixels carry no such error: with known cameras
the image motion of a translating part fixes its direction (a static camera sees the tracks
run to the direction's vanishing point), and depth is needed only for the slide's length.

Here every track j becomes a free frame-0 point P_j [3] and the part's frame-t position is
P_j + alpha_t d. d (2 dof about the start), alpha_t and all P_j are fitted (Huber loss,
Levenberg-Marquardt with an analytic sparse Jacobian: scipy's least_squares, trf/lsmr, took
2000 evaluations, 20-40 s per part, to converge on it) to
  - each tracked pixel, at ``px_sigma`` px, and
  - each track's first depth, as z_pred / z_obs - 1 at ``depth_sigma`` (20 %): depth sets
    the scale of the points and the slide; their shape comes from the parallax. The later
    frames' depth is left out: its drift is what the fit is to get rid of. A prior at the
    depth's own spread (4 %) pinned the shape to monocular depth's smooth distortion, and a
    2 % ripple then cost 0.4-1.2 deg on a synthetic slide (0.04-0.35 deg at 20 %).
A track that slips (a neighbouring part slides over it, or the flow loses it as the part
looms) is cut from the first frame its pixel error ends far above the others', and the fit is
repeated once. A slipped track does not come back, and its earlier frames are sound: cutting
per observation kept drawer_mono_s1's drawer_2, whose top strip the drawer above covers just
before it opens (its tracks dragged 5-12 px), at 2.3 deg, where dropping whole tracks by their
median error left it at 20.7 deg (not taken: 11.2 deg from the 3D registration)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from video2sim.depth_align import MONO_LIKE_SPREAD


@dataclass
class SlideFitConfig:
    min_spread: float = MONO_LIKE_SPREAD  # depth_spread at or above which T parts take the fit (sensor bench
    # 0.004-0.007, mono 0.013-0.039). Under sensor depth the dense depth registration is far better: fitted from
    # the init (all frames, before after_stop_frames), drawer_sensor_s0's 6 drawers went 0.03-0.60 -> 0.50-2.64 deg,
    # flatdoor_sensor_s0 0.13 -> 0.38; mono, same fit: drawer_mono_s1 1.58-5.27 -> 0.47-4.64 (mean 3.61 -> 1.62),
    # flatdoor_mono_s1 3.02 -> 0.24. drawer_sensor_s2_posenoise (pose noise): 0.0094
    px_sigma: float = 0.5  # px, the tracks' accuracy (median pixel error after the fit: 0.15-0.3 px)
    depth_sigma: float = 0.2  # relative, the first depth of each track
    max_tracks: int = 200  # a fixed random subset of the part's tracks
    min_tracks: int = 30  # (drawer_sensor_s2_posenoise's drawer_2, 23 tracks: 5.55 -> 6.69 deg; its others, 73-200: 3.4-5.1 -> 1.1-3.2)
    min_frames: int = 3  # frames a track must be seen in
    reject_factor: float = 3.0  # a track is cut from the first frame its pixel error exceeds this x the median ...
    reject_min_px: float = 1.0  # ... and this, before the second fit
    stop_frac: float = 0.98  # the slide has stopped once it is this share of its largest value ...
    after_stop_frames: int = 5  # ... and the tracks count this many frames beyond that. Chained flow tracks drift
    # with time, and after the stop the frames add drift, not direction: drawer_mono_s1's drawer_6 (stops at
    # frame 14 of 60) 4.85 -> 0.89 deg (median pixel error 0.30 -> 0.13 px); its 5 drawers' mean 1.66 -> 0.76
    # (all frames / 0, 5, 10 frames after: 1.66 / 1.24 / 0.76 / 0.88)
    max_px_median: float = 1.0  # px: a fit that leaves the tracks further off (median over all their
    # observations, before any is cut) is not taken (bench: 0.08-0.41)
    max_turn_deg: float = 15.0  # a fit that turns the direction further than this is not taken
    max_iter: int = 100  # Levenberg-Marquardt steps


def _observations(Xt: np.ndarray, K: np.ndarray, c2w: np.ndarray, cfg: SlideFitConfig, rng):
    """Tracks Xt [M, N, 3] (world points, NaN = untracked) -> the kept tracks' indices, and per
    observation: track jj, frame tt, pixel uv [O, 2], depth z [O]."""
    from video2sim.geometry import project

    ok = np.isfinite(Xt).all(2)  # [M, N]
    tracks = np.nonzero(ok.sum(1) >= cfg.min_frames)[0]
    if len(tracks) > cfg.max_tracks:
        tracks = np.sort(rng.choice(tracks, cfg.max_tracks, replace=False))
    jj, tt = np.nonzero(ok[tracks])  # jj indexes ``tracks``
    uv = np.empty((len(jj), 2))
    z = np.empty(len(jj))
    for t in np.unique(tt):
        m = tt == t
        uv[m], z[m] = project(Xt[tracks[jj[m]], t], K, c2w[t])
    return tracks, jj, tt, uv, z


def _levenberg_marquardt(fun, jac, x: np.ndarray, max_iter: int, rtol: float = 1e-7) -> np.ndarray:
    """Minimise sum huber(fun(x)) (threshold 1: residuals are in sigma units) by
    Levenberg-Marquardt on the reweighted normal equations; jac(x) is a sparse [R, X]
    Jacobian, and J^T W J is small enough ([X, X], X ~ 700) to solve densely."""
    def cost(r):
        a = np.abs(r)
        return float(np.where(a <= 1.0, 0.5 * r * r, a - 0.5).sum())

    r = fun(x)
    c = cost(r)
    lam = 1e-3
    for _ in range(max_iter):
        J = jac(x)
        w = 1.0 / np.maximum(np.abs(r), 1.0)  # IRLS weights of the Huber loss
        H = (J.T @ J.multiply(w[:, None])).toarray()  # [X, X]
        g = J.T @ (w * r)  # [X]
        diag = np.maximum(np.diag(H), 1e-12)
        while True:
            try:
                dx = np.linalg.solve(H + lam * np.diag(diag), -g)
            except np.linalg.LinAlgError:
                dx = None
            if dx is not None:
                r_new = fun(x + dx)
                c_new = cost(r_new)
                if np.isfinite(c_new) and c_new < c:
                    break
            lam *= 10.0
            if lam > 1e8:
                return x
        x, r, gain, c = x + dx, r_new, c - c_new, c_new
        lam = max(lam / 3.0, 1e-9)
        if gain <= rtol * c:
            break
    return x


def _problem(d0, n: int, M: int, jj, tt, uv, z_obs, K, c2w, px_sigma: float, depth_sigma: float):
    """The fit's residuals in sigma units and their analytic sparse Jacobian, over the
    parameters x = [w (2): d0's tilt in its perpendicular plane, alpha_1..alpha_{N-1}, P (3M)],
    for the observations (track jj [O], sorted; frame tt [O]; pixel uv [O, 2]) and each track's
    first depth (z_obs [O], read at its first observation). Returns (fun, jac, unpack): fun(x)
    [2O + M], jac(x) sparse [2O + M, X], unpack(x) -> (d [3], alpha [N], P [M, 3])."""
    from scipy.sparse import csr_matrix

    from video2sim.geometry import perpendicular_basis

    O = len(jj)
    B = perpendicular_basis(d0)  # [3, 2]
    w2c = np.linalg.inv(c2w)  # [N, 4, 4]
    A, b = w2c[tt, :3, :3], w2c[tt, :3, 3]  # [O, 3, 3], [O, 3]
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    n_a = n - 1  # alpha_0 = 0: frame 0 is the rest state
    zi = np.unique(jj, return_index=True)[1]  # [M] each track's first observation (jj is sorted)

    def unpack(x):
        v = d0 + B @ x[:2]
        d = v / np.linalg.norm(v)
        alpha = np.concatenate([[0.0], x[2:2 + n_a]])
        return v, d, alpha, x[2 + n_a:].reshape(M, 3)

    def camera(x):
        v, d, alpha, P = unpack(x)
        X = P[jj] + alpha[tt, None] * d  # [O, 3]
        pc = np.einsum("oij,oj->oi", A, X) + b  # [O, 3]
        return v, d, alpha, pc

    def fun(x):
        _, _, _, pc = camera(x)
        u = (fx * pc[:, 0] / pc[:, 2] + cx - uv[:, 0]) / px_sigma
        w = (fy * pc[:, 1] / pc[:, 2] + cy - uv[:, 1]) / px_sigma
        return np.concatenate([u, w, (pc[zi, 2] / z_obs[zi] - 1.0) / depth_sigma])

    rows3 = np.arange(O)
    a_col = np.where(tt > 0, 2 + tt - 1, -1)

    def jac(x):
        v, d, alpha, pc = camera(x)
        z = pc[:, 2]
        Gu = fx / px_sigma * (A[:, 0] / z[:, None] - (pc[:, 0] / z ** 2)[:, None] * A[:, 2])  # [O, 3]
        Gv = fy / px_sigma * (A[:, 1] / z[:, None] - (pc[:, 1] / z ** 2)[:, None] * A[:, 2])
        Gz = A[zi, 2] / (z_obs[zi] * depth_sigma)[:, None]  # [M, 3]
        Jd = (np.eye(3) - np.outer(d, d)) @ B / np.linalg.norm(v)  # [3, 2] dd/dw
        r, c, val = [], [], []
        for row, G, o in ((rows3, Gu, rows3), (O + rows3, Gv, rows3), (2 * O + np.arange(M), Gz, zi)):
            r += [row] * 5
            c += [2 + n_a + 3 * jj[o] + i for i in range(3)] + [np.zeros(len(o), int), np.ones(len(o), int)]
            gw = (G @ Jd) * alpha[tt[o], None]  # [., 2]
            val += [G[:, i] for i in range(3)] + [gw[:, 0], gw[:, 1]]
            m = a_col[o] >= 0
            r.append(row[m])
            c.append(a_col[o][m])
            val.append((G @ d)[m])
        return csr_matrix((np.concatenate(val), (np.concatenate(r), np.concatenate(c))), shape=(2 * O + M, 2 + n_a + 3 * M))

    return fun, jac, lambda x: unpack(x)[1:]


def _solve(d0, alpha0, P0, jj, tt, uv, z_obs, K, c2w, px_sigma, depth_sigma, max_iter):
    """One robust fit from (d0 [3], alpha0 [N], P0 [M, 3]) (observations as in _problem).
    Returns d [3], alpha [N], P [M, 3], pixel error [O]."""
    O = len(jj)
    fun, jac, unpack = _problem(d0, len(alpha0), len(P0), jj, tt, uv, z_obs, K, c2w, px_sigma, depth_sigma)
    x = _levenberg_marquardt(fun, jac, np.concatenate([np.zeros(2), alpha0[1:], P0.ravel()]), max_iter)
    d, alpha, P = unpack(x)
    r = fun(x)
    err = px_sigma * np.hypot(r[:O], r[O:2 * O])
    return d, alpha, P, err


def _unslipped(jj: np.ndarray, tt: np.ndarray, err: np.ndarray, m: int, cfg: SlideFitConfig) -> np.ndarray:
    """[O] bool: the observations (track jj [O], frame tt [O], pixel error err [O] after a fit)
    before their track's first one whose error exceeds cfg.reject_factor x the median error
    and cfg.reject_min_px. A track's first observation is its depth anchor: one that is already
    off there is cut whole."""
    bad = err > max(cfg.reject_factor * float(np.median(err)), cfg.reject_min_px)
    slip = np.full(m, np.iinfo(np.int64).max)  # [M] first bad frame per track
    np.minimum.at(slip, jj[bad], tt[bad])
    return tt < slip[jj]


def fit_slide(pm, Xt: np.ndarray, K: np.ndarray, c2w: np.ndarray, cfg: SlideFitConfig | None = None,
              seed: int = 0):
    """A T part's motion pm (initialise.PartMotion) with its direction and slide values
    re-fitted to the image motion of its tracks Xt [M, N, 3] (world points per frame, NaN =
    untracked; the pixels are their projections) under cameras K [3, 3], c2w [N, 4, 4] (OpenCV).
    Returns (motion, info): the input motion and info["taken"] False where the fit has too few
    tracks, turns the direction beyond cfg.max_turn_deg or leaves the pixels further off than
    cfg.max_px_median."""
    from video2sim.initialise import PartMotion

    cfg = cfg or SlideFitConfig()
    rng = np.random.default_rng(seed)
    Xt = np.array(Xt, np.float64)  # [M, N, 3], a copy
    a = np.abs(np.asarray(pm.alpha, np.float64))
    last = min(len(a) - 1, int(np.argmax(a >= cfg.stop_frac * a.max())) + cfg.after_stop_frames)
    Xt[:, last + 1:] = np.nan
    tracks, jj, tt, uv, z = _observations(Xt, K, c2w, cfg, rng)
    info = {"tracks": int(len(tracks)), "taken": False}
    if len(tracks) < cfg.min_tracks:
        return pm, info
    d0 = np.asarray(pm.direction, np.float64) / np.linalg.norm(pm.direction)
    alpha0 = np.asarray(pm.alpha, np.float64)
    # start: each track's first observed point carried back to frame 0 by the motion
    first = tt[np.unique(jj, return_index=True)[1]]  # [M] (jj is sorted)
    P0 = Xt[tracks, first] - alpha0[first, None] * d0
    d, alpha, P, err = _solve(d0, alpha0, P0, jj, tt, uv, z, K, c2w, cfg.px_sigma, cfg.depth_sigma, cfg.max_iter)
    px_all = float(np.median(err))  # the guard's measure: over every observation (cutting the tracks a
    # straight slide cannot follow would let a turning door through)
    keep = _unslipped(jj, tt, err, len(tracks), cfg)  # [O]
    good = np.bincount(jj[keep], minlength=len(tracks)) >= cfg.min_frames  # [M] tracks left with enough frames
    keep &= good[jj]
    if not keep.all() and good.sum() >= cfg.min_tracks:
        remap = np.cumsum(good) - 1
        d, alpha, P, err = _solve(d, alpha, P[good], remap[jj[keep]], tt[keep], uv[keep], z[keep], K, c2w,
                                  cfg.px_sigma, cfg.depth_sigma, cfg.max_iter)
    else:
        good[:], keep[:] = True, True
    alpha[last + 1:] = alpha[last] + alpha0[last + 1:] - alpha0[last]  # the init's (small) steps after the window
    turn = float(np.degrees(np.arccos(np.clip(d @ d0, -1.0, 1.0))))
    info.update({"used": int(good.sum()), "cut": int((~keep).sum()), "px_median": px_all,
                 "px_median_kept": float(np.median(err)), "turn_deg": turn})
    if turn > cfg.max_turn_deg or info["px_median"] > cfg.max_px_median:
        return pm, info
    info["taken"] = True
    return PartMotion("T", d, pm.point, np.zeros_like(alpha), alpha, None, pm.radius), info
