"""A small part's turn fitted to its tracks' pixels (the fallback of small_parts.small_motion).

Under monocular-like depth a small lever's lifted 3D points are 1-3 cm off, as large as its
motion, and the 3D fit (small_parts.fit_joint) tilts its axis by tens of degrees
(faucet_mono_s1: 72 deg). Its pixels carry the motion: the flow follows the lever to 0.1-0.5 px.
Here each track's seed point is free along its pixel's ray (a log-depth scale per track, with a
prior of ``depth_prior``), the part turns about one line by one angle per frame, and the
residuals are the reprojection errors in every frame where the track is kept.

Two things mislead such a fit, and are cut first:
- tracks of the background beside the part that the flow drags along with it (the 1-2 px rim
  of a 4-px-wide lever): they lie behind the part, so the candidates' seed depths split in two
  (front_tracks) and the far cluster is dropped;
- tracks that slip off the part (a lever turning end-on) and follow the background from then
  on: the fit is grown outwards from the seed frame a few frames at a time (grow_turn), and a
  track ends where its reprojection error exceeds ``slip_px`` for ``slip_run`` frames.
The fit is kept only when it explains the tracks ``min_gain`` times better than a static scene
with the same free depths (pixel_gain).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from video2sim.geometry import perpendicular_basis
from video2sim.tracks import lift


@dataclass
class PixelTurnConfig:
    enabled: bool = True
    sigma_px: float = 0.5  # flow noise of a track (px): the residual unit
    f_scale: float = 2.0  # soft-L1 scale, in sigma_px units
    depth_prior: float = 0.1  # sigma of each track's log-depth scale about the measured depth
    step_rad: float = 0.03  # sigma of the joint's step between consecutive frames (carries untracked frames)
    window_step: int = 5  # frames added to the fit per growth step
    slip_px: float = 2.0  # a track slipped where its reprojection error exceeds this ...
    slip_run: int = 2  # ... in this many consecutive kept frames
    min_tracks: int = 6  # the fit stops growing when fewer tracks are left
    min_start_tracks: int = 20  # near tracks a set needs to be tried (a 6-track set of drawer_sensor_s2_posenoise,
    # static, scored 2.75 against the bar of 3; the lever 5.75 with 119)
    max_tracks: int = 150  # tracks per set at most (a fixed random subset of the near ones)
    front_gap: float = 0.06  # m: the seed depths split in two where the clusters' medians lie this far apart
    max_nfev: int = 60  # per fit (each growth step starts from the last one's solution)
    ftol: float = 1e-5  # relative change of the cost (and of the parameters) that ends a fit


def project_frames(P: np.ndarray, K: np.ndarray, w2c: np.ndarray) -> np.ndarray:
    """World points P [G, F, 3], one per frame of the world-to-camera transforms w2c [F, 4, 4] ->
    pixels [G, F, 2]."""
    pc = np.einsum("fij,gfj->gfi", w2c[:, :3, :3], P) + w2c[None, :, :3, 3]  # [G, F, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.stack([K[0, 0] * pc[..., 0] / pc[..., 2] + K[0, 2], K[1, 1] * pc[..., 1] / pc[..., 2] + K[1, 2]], -1)


def rotate_frames(X: np.ndarray, d: np.ndarray, q: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Points X [G, 3] turned by each angle phi [F] about the line (unit d [3], point q [3]) -> [G, F, 3]."""
    p = X - q  # [G, 3]
    c, s = np.cos(phi)[None, :, None], np.sin(phi)[None, :, None]  # [1, F, 1]
    along = (p @ d)[:, None, None] * d  # [G, 1, 3]
    return q + p[:, None] * c + np.cross(d, p)[:, None] * s + along * (1 - c)


def front_tracks(z: np.ndarray, min_gap: float) -> np.ndarray:
    """[G] bool: the near cluster of the seed depths z [G] (Otsu's two-class split) where the two
    clusters' medians lie more than ``min_gap`` m apart (a small part's own depths span a few cm:
    its two halves' medians lie closer), else every track."""
    zs = np.sort(z)
    if len(zs) < 6:
        return np.ones(len(z), bool)
    cs, n = np.cumsum(zs), len(zs)
    i = np.arange(2, n - 1)  # the near class holds zs[:i]
    m0, m1 = cs[i - 1] / i, (cs[-1] - cs[i - 1]) / (n - i)
    k = i[np.argmax(i * (n - i) * (m1 - m0) ** 2)]
    if np.median(zs[k:]) - np.median(zs[:k]) <= min_gap:
        return np.ones(len(z), bool)
    return z < 0.5 * (zs[k - 1] + zs[k])


@dataclass
class PixelTurn:
    direction: np.ndarray  # [3] unit
    point: np.ndarray  # [3]
    x: np.ndarray  # [N] joint values (rad), 0 at frame 0
    scale: np.ndarray  # [G] log-depth scale of each track's seed point
    res: np.ndarray  # [G, N] reprojection error (px), NaN outside the mask and at the seed frame


def fit_turn(uv: np.ndarray, mask: np.ndarray, ref: int, K: np.ndarray, c2w: np.ndarray, z_ref: np.ndarray,
             d0: np.ndarray, q0: np.ndarray, x0: np.ndarray, cfg: PixelTurnConfig, static: bool = False) -> PixelTurn:
    """One turn (axis direction and point, an angle per frame) and a log-depth scale per track fitted
    to the pixels uv [G, N, 2] where mask [G, N] holds (the seed frame ``ref`` is the model's
    start, not a residual), robust (soft-L1) least squares from (d0, q0, x0 [N]); the seed points
    lie on their pixels' rays through the camera c2w[ref] at depth z_ref [G] x exp(scale).
    ``static``: no motion, only the scales (the null model of pixel_gain)."""
    from scipy.optimize import least_squares
    from scipy.sparse import lil_matrix

    G, N = mask.shape
    m = mask.copy()
    m[:, ref] = False
    gi, ti = np.nonzero(m)
    w2c = np.linalg.inv(c2w)  # [N, 4, 4]
    E = perpendicular_basis(d0)  # [3, 2]
    na = 0 if static else 4 + N  # axis (2 direction + 2 point) and joint parameters come first

    def unpack(p):
        if static:
            return d0, q0, np.zeros(N), p
        d = d0 + E @ p[:2]
        return d / np.linalg.norm(d), q0 + E @ p[2:4], p[4 : 4 + N], p[na:]

    def pixels(p):  # [G, N, 2]
        d, q, x, s = unpack(p)
        X = lift(uv[:, ref], z_ref * np.exp(s), K, c2w[ref])  # [G, 3] seed points on their rays
        P = np.repeat(X[:, None], N, 1) if static else rotate_frames(X, d, q, x - x[ref])
        return project_frames(P, K, w2c)

    target = np.nan_to_num(uv)

    def fun(p):
        _, _, x, s = unpack(p)
        r = [((pixels(p) - target)[gi, ti] / cfg.sigma_px).ravel(), s / cfg.depth_prior]
        if not static:
            r += [np.diff(x) / cfg.step_rad, [100.0 * x[0]]]  # frame 0 is the zero of the joint
        return np.concatenate(r)

    nr = 2 * len(gi)
    J = lil_matrix((nr + G + (0 if static else N), na + G), dtype=np.int8)  # sparsity of the Jacobian
    rows = np.arange(nr)
    J[rows, na + np.repeat(gi, 2)] = 1
    J[nr + np.arange(G), na + np.arange(G)] = 1
    if not static:
        for k in range(4):
            J[rows, k] = 1
        J[rows, 4 + np.repeat(ti, 2)] = 1
        J[rows, 4 + ref] = 1
        t = np.arange(N - 1)
        J[nr + G + t, 4 + t] = 1
        J[nr + G + t, 5 + t] = 1
        J[nr + G + N - 1, 4] = 1
    p0 = np.zeros(G) if static else np.r_[np.zeros(4), x0, np.zeros(G)]
    sol = least_squares(fun, p0, jac_sparsity=J.tocsr(), loss="soft_l1", f_scale=cfg.f_scale, x_scale="jac",
                        max_nfev=cfg.max_nfev, ftol=cfg.ftol, xtol=cfg.ftol)
    d, q, x, s = unpack(sol.x)
    res = np.full((G, N), np.nan)
    res[gi, ti] = np.linalg.norm(pixels(sol.x) - target, axis=2)[gi, ti]
    return PixelTurn(d, q, x - x[0], s, res)


def first_slip(res: np.ndarray, mask: np.ndarray, order: list, tau: float, run: int) -> np.ndarray:
    """[G] per track the position in ``order`` (frames outwards from the seed) where its first run of
    ``run`` kept frames with residual res [G, N] above tau starts (len(order): none)."""
    out = np.full(len(res), len(order))
    for g in range(len(res)):
        bad = 0
        for i, t in enumerate(order):
            if not mask[g, t]:
                continue
            bad = bad + 1 if res[g, t] > tau else 0
            if bad >= run:
                out[g] = i - run + 1
                break
    return out


def grow_turn(uv: np.ndarray, valid: np.ndarray, ref: int, K: np.ndarray, c2w: np.ndarray, z_ref: np.ndarray,
              init, cfg: PixelTurnConfig):
    """fit_turn grown outwards from the seed frame ``ref`` (0 or N-1) ``window_step`` frames at a
    time, each step from the last one's solution (``init``: (d, q, x [N]) for the first), cutting
    the tracks that slip (first_slip) and fitting again until none does (4 rounds at most); stops
    when fewer than ``min_tracks`` tracks reach the window's end. Returns (PixelTurn, mask [G, N]
    of the kept track frames, the last cuts applied) or None."""
    G, N = valid.shape
    order = list(range(ref - 1, -1, -1)) if ref > 0 else list(range(1, N))
    until = np.full(G, len(order))  # each track is kept on order[:until]
    d, q, x = init
    fit, mask = None, None
    for k in range(cfg.window_step, len(order) + cfg.window_step, cfg.window_step):
        k = min(k, len(order))
        inside = np.zeros(N, bool)
        inside[[ref] + order[:k]] = True
        for _ in range(4):
            m = valid & inside[None]
            for g in np.flatnonzero(until < len(order)):
                m[g, order[until[g]:]] = False
            use = m.sum(1) >= 3  # the seed frame and two more
            if use.sum() < cfg.min_tracks:
                return (fit, mask) if fit is not None else None
            f = fit_turn(uv[use], m[use], ref, K, c2w, z_ref[use], d, q, x, cfg)
            d, q, x = f.direction, f.point, f.x
            res = np.full((G, N), np.nan)
            res[use] = f.res
            slip = first_slip(res, m, order, cfg.slip_px, cfg.slip_run)
            fit, mask = PixelTurn(d, q, x, np.full(G, np.nan), res), m
            fit.scale[use] = f.scale
            if not (slip < until).any():
                break
            until = np.minimum(until, slip)
        if (until >= k).sum() < cfg.min_tracks:  # too few tracks reach the window's end
            break
    for g in np.flatnonzero(until < len(order)):  # the last cuts, made after the last fit
        mask[g, order[until[g]:]] = False
    fit.res[~mask] = np.nan
    return fit, mask


def pixel_gain(uv: np.ndarray, mask: np.ndarray, ref: int, K: np.ndarray, c2w: np.ndarray, z_ref: np.ndarray,
               fit: PixelTurn, cfg: PixelTurnConfig) -> float:
    """How many times the turn explains the kept track frames mask [G, N] better than a static
    scene with the same free depths: ratio of the 75th percentiles of the two reprojection errors."""
    use = mask.sum(1) >= 3
    st = fit_turn(uv[use], mask[use], ref, K, c2w, z_ref[use], fit.direction, fit.point, fit.x, cfg, static=True)
    r_turn = np.nanquantile(fit.res[use], 0.75)
    r_static = np.nanquantile(st.res, 0.75)
    return float(r_static / max(r_turn, 1e-6))
