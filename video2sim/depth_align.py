"""Re-alignment of per-frame depth to a common static scene (DESIGN.md "Known hard parts":
with monocular-like depth, per-frame scale/shift drift of a few percent exceeds every motion
threshold and flags half of the static scene).

Each frame's disparity d_t = 1 / z_t is corrected by a scale and shift, d_t' = s_t d_t + b_t,
fitted robustly (Tukey IRLS) so that it agrees with the disparity predicted from reference
frames through the camera poses. Moving parts are a minority of the pixels and fall out as
outliers. Exact or sensor depth comes out nearly unchanged (s ~ 1, b ~ 0).
"""

from __future__ import annotations

import numpy as np

from video2sim.geometry import backproject, project


def _pairs(src_depth, K, src_c2w, dst_depth, dst_c2w, stride: int = 2):
    """Disparity of dst at the pixels where src's points land, and the disparity those
    points should have there: (observed d [P], predicted d [P])."""
    pts = backproject(src_depth[::stride, ::stride], _scaled(K, stride), src_c2w)
    pts = pts[src_depth[::stride, ::stride] > 0]
    uv, z = project(pts, K, dst_c2w)
    h, w = dst_depth.shape
    x, y = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
    ok = (z > 0.05) & (x >= 0) & (x < w) & (y >= 0) & (y < h)
    obs = np.zeros(len(z))
    obs[ok] = dst_depth[y[ok], x[ok]]
    ok &= obs > 0
    return 1.0 / obs[ok], 1.0 / z[ok]


def _scaled(K: np.ndarray, stride: int) -> np.ndarray:
    """Intrinsics of ``image[::stride, ::stride]``: sub-pixel i is full pixel stride*i, whose
    centre is at stride*i + 0.5, so u_full = stride*u_sub - stride/2 + 0.5."""
    Ks = K.copy()
    Ks[0, 0] /= stride
    Ks[1, 1] /= stride
    Ks[0, 2] = (K[0, 2] + stride / 2 - 0.5) / stride
    Ks[1, 2] = (K[1, 2] + stride / 2 - 0.5) / stride
    return Ks


def scale_shift(depth: np.ndarray, s: float, b: float) -> np.ndarray:
    """z-depth [H, W] (0 = invalid) corrected in disparity, 1/z' = s/z + b (0 where that is not positive)."""
    valid = depth > 0
    disp = s * np.where(valid, 1.0 / np.where(valid, depth, 1.0), 0.0) + b
    ok = valid & (disp > 1e-6)
    return np.where(ok, 1.0 / np.where(ok, disp, 1.0), 0.0).astype(depth.dtype)


def fit_scale_shift(d_obs: np.ndarray, d_ref: np.ndarray, iters: int = 10, max_rel: float = 0.08) -> tuple[float, float]:
    """Robust fit of d_ref ~ s d_obs + b in disparity: starts from the median ratio, then
    iteratively reweighted least squares with Tukey's biweight (moving parts give large,
    one-sided residuals that a Huber loss would still follow). Returns (s, b)."""
    if len(d_obs) < 50:
        return 1.0, 0.0
    ratio = d_ref / d_obs
    s, b = float(np.median(ratio)), 0.0
    keep = np.abs(ratio / s - 1) < max_rel  # occlusions and moving parts: far off, drop them first
    d_obs, d_ref = d_obs[keep], d_ref[keep]
    if len(d_obs) < 50:
        return s, 0.0
    A = np.stack([d_obs, np.ones_like(d_obs)], 1)
    for _ in range(iters):
        r = s * d_obs + b - d_ref
        c = 4.685 * 1.4826 * np.median(np.abs(r - np.median(r))) + 1e-12
        w = np.clip(1 - (r / c) ** 2, 0, None) ** 2
        if w.sum() < 10:
            break
        sw = np.sqrt(w)
        s, b = (float(x) for x in np.linalg.lstsq(A * sw[:, None], d_ref * sw, rcond=None)[0])
    return s, b


def align_depths(depths: list[np.ndarray], K: np.ndarray, c2w: np.ndarray, rounds: int = 2,
                 n_refs: int = 4, min_change: float = 0.003) -> tuple[list[np.ndarray], np.ndarray]:
    """Align every frame's depth to the others through the poses. Round 1 aligns each frame to
    frame 0; later rounds align each frame to several already aligned frames spread over the
    video (so frame 0's own error does not become everyone's). A correction that changes the
    frame's median depth by less than ``min_change`` is not applied (sensor depth stays as it
    is; a fit disturbed by large moving parts cannot bend good depth). Returns the aligned
    depths and the applied [N, 2] (scale, shift) per frame, composed over rounds."""
    n = len(depths)
    out = [d.astype(np.float64).copy() for d in depths]
    params = np.tile([1.0, 0.0], (n, 1))

    def apply(i, s, b):
        d = out[i]
        valid = d > 0
        if not valid.any():
            return
        dmed = 1.0 / np.median(d[valid])
        if abs((s * dmed + b) / dmed - 1.0) < min_change:
            return
        out[i] = scale_shift(d, s, b)
        params[i] = [params[i, 0] * s, params[i, 1] * s + b]

    for i in range(1, n):
        obs, ref = _pairs(out[0], K, c2w[0], out[i], c2w[i])
        apply(i, *fit_scale_shift(obs, ref))
    for _ in range(rounds - 1):
        refs = np.unique(np.linspace(0, n - 1, n_refs).round().astype(int))
        for i in range(n):
            obs_all, ref_all = [], []
            for r in refs:
                if r == i:
                    continue
                o, p = _pairs(out[r], K, c2w[r], out[i], c2w[i])
                obs_all.append(o)
                ref_all.append(p)
            if obs_all:
                apply(i, *fit_scale_shift(np.concatenate(obs_all), np.concatenate(ref_all)))
    return [d.astype(np.float32) for d in out], params


def align_if_drifting(depths: list[np.ndarray], K: np.ndarray, c2w: np.ndarray, min_mean: float = 0.007,
                      max_change: float = 0.08) -> tuple[list[np.ndarray], dict]:
    """Apply :func:`align_depths` only when its corrections look like monocular drift: on average
    at least ``min_mean`` of the median depth (sensor depth needs none) and nowhere more than
    ``max_change`` (larger ones mean large moving parts pulled the fit, not drift). Returns the
    depths to use and a summary {"applied", "mean_change", "max_change"} (+ "scale_shift": the
    applied [N, 2] disparity scale and shift per frame, when applied)."""
    aligned, params = align_depths(depths, K, c2w)
    med = np.array([1.0 / np.median(d[d > 0]) if (d > 0).any() else 1.0 for d in depths])
    change = np.abs((params[:, 0] * med + params[:, 1]) / med - 1.0)
    ok = change.mean() >= min_mean and change.max() <= max_change
    info = {"applied": bool(ok), "mean_change": float(change.mean()), "max_change": float(change.max())}
    if ok:  # what every later stage applies to the capture's depth (Capture.depth_fix)
        info["scale_shift"] = params.tolist()
    return (aligned if ok else depths), info


# depth_spread at or above which a capture's depth is treated as monocular-like: the slide fit
# (slide_fit.py) and the optimiser's monocular settings (optimise/config.py: for_depth) apply.
# Bench: sensor 0.004-0.007 (0.0094 with pose noise), monocular-like 0.013-0.039
MONO_LIKE_SPREAD = 0.01


def depth_spread(depths: list[np.ndarray], K: np.ndarray, c2w: np.ndarray, step: int = 6) -> float:
    """How far the depth of one frame disagrees with another's through the poses: the median
    over frame pairs (i, i + N/3, i every ``step`` frames) of the robust spread (1.4826 MAD) of
    their relative disparity difference. Moving parts and occlusions fall out as outliers.
    Measured on the bench: sensor depth 0.004-0.007 (0.0094 with pose noise), monocular-like
    0.013-0.039 (its smooth distortion drifts over the video)."""
    n = len(depths)
    gap = max(1, n // 3)
    spreads = []
    for i in range(0, max(1, n - gap), step):
        obs, ref = _pairs(depths[i], K, c2w[i], depths[i + gap], c2w[i + gap])
        if len(obs) < 50:
            continue
        r = obs / ref - 1.0
        spreads.append(1.4826 * float(np.median(np.abs(r - np.median(r)))))
    return float(np.median(spreads)) if spreads else 0.0
