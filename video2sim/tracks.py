"""Long point tracks chained from consecutive-frame flows, and their 3D trajectories.

A track is seeded at a pixel of a seed frame and advanced frame by frame with the
forward flow; it dies when it leaves the image, lands on invalid depth, or fails a loose
forward-backward check (tight checks discard the moving part's own pixels, DESIGN.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from video2sim.flow import sample
from video2sim.geometry import pixel_grid


@dataclass
class Tracks:
    uv: np.ndarray  # [M, N, 2] continuous pixel coordinates per track per frame, NaN where invalid
    xyz: np.ndarray  # [M, N, 3] world points (depth at the track position), NaN where invalid
    seed_frame: np.ndarray  # [M] frame each track starts in

    @property
    def valid(self) -> np.ndarray:  # [M, N]
        return np.isfinite(self.xyz[..., 0])


def depth_at(depth: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Nearest-pixel depth at continuous coordinates uv [N, 2] (0 outside / invalid)."""
    h, w = depth.shape
    x = np.floor(uv[:, 0]).astype(int)
    y = np.floor(uv[:, 1]).astype(int)
    ok = (x >= 0) & (x < w) & (y >= 0) & (y < h)
    out = np.zeros(len(uv), np.float32)
    out[ok] = depth[y[ok], x[ok]]
    return out


def lift(uv: np.ndarray, z: np.ndarray, K: np.ndarray, c2w: np.ndarray) -> np.ndarray:
    """Pixels uv [N, 2] with z-depth [N] -> world points [N, 3]."""
    x = (uv[:, 0] - K[0, 2]) / K[0, 0] * z
    y = (uv[:, 1] - K[1, 2]) / K[1, 1] * z
    pc = np.stack([x, y, z], 1)
    return pc @ c2w[:3, :3].T + c2w[:3, 3]


def seed_grid(depth: np.ndarray, stride: int, mask: np.ndarray | None = None) -> np.ndarray:
    """Pixel centres on a stride grid with valid depth (and inside ``mask``) -> uv [M, 2]."""
    h, w = depth.shape
    u, v = pixel_grid(h, w)
    sel = np.zeros((h, w), bool)
    sel[stride // 2 :: stride, stride // 2 :: stride] = True
    sel &= depth > 0
    if mask is not None:
        sel &= mask
    return np.stack([u[sel], v[sel]], 1)


def _refine_from_seed(images: list[np.ndarray], fw: list[np.ndarray], f: int, uv: np.ndarray) -> None:
    """Replace chained positions of tracks seeded at frame f by drift-free ones: the dense
    flow f -> t is composed from consecutive flows, then re-estimated directly between the
    images f and t (DIS uses a same-size float flow argument as its initialisation), so each step is anchored to frame f's
    appearance instead of accumulating per-step errors. uv [M, N, 2] is updated in place
    where tracks are alive; the next composition starts from the refined field."""
    import cv2

    n = len(images)
    h, w = images[0].shape[:2]
    gx, gy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    g0 = cv2.cvtColor(images[f], cv2.COLOR_RGB2GRAY)
    F = np.zeros((h, w, 2), np.float32)
    for t in range(f + 1, n):
        step = cv2.remap(fw[t - 1], gx + F[..., 0], gy + F[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        F = F + step
        F = dis.calc(g0, cv2.cvtColor(images[t], cv2.COLOR_RGB2GRAY), F.copy())
        alive = np.isfinite(uv[:, t, 0])
        if alive.any():
            uv[alive, t] = uv[alive, f] + sample(F, uv[alive, f])


def chain(fw: list[np.ndarray], bw: list[np.ndarray], depths: list[np.ndarray], K: np.ndarray, c2w: np.ndarray,
          seeds: dict[int, np.ndarray], fb_px: float = 1.5, fb_rel: float = 0.1, both_ways: bool = True,
          images: list[np.ndarray] | None = None) -> Tracks:
    """Advance tracks seeded at {frame: uv [M_f, 2]} through the video.

    ``fw[t]`` / ``bw[t]`` are the flows t -> t+1 and t+1 -> t ([H, W, 2]). Tracks seeded after
    frame 0 are also followed backwards to frame 0 when ``both_ways``. With ``images``, the
    forward positions are re-anchored to the seed frame (see _refine_from_seed); survival
    still follows the consecutive-frame checks. Returns all tracks."""
    n = len(depths)
    h, w = depths[0].shape
    all_uv = []
    all_seed = []
    for f, uv0 in seeds.items():
        m = len(uv0)
        uv = np.full((m, n, 2), np.nan, np.float32)
        uv[:, f] = uv0
        for direction in ((1,) if not both_ways or f == 0 else (1, -1)):
            cur = uv0.astype(np.float32).copy()
            alive = np.ones(m, bool)
            t = f
            while alive.any() and 0 <= t + direction < n:
                a = np.flatnonzero(alive)
                if direction > 0:
                    f1, f2 = fw[t], bw[t]
                else:
                    f1, f2 = bw[t - 1], fw[t - 1]
                d = sample(f1, cur[a])
                nxt = cur[a] + d
                back = sample(f2, nxt)
                err = np.linalg.norm(d + back, axis=1)
                t += direction
                ok = (err < fb_px + fb_rel * np.linalg.norm(d, axis=1)) & (nxt[:, 0] >= 0) & (nxt[:, 0] < w) \
                    & (nxt[:, 1] >= 0) & (nxt[:, 1] < h)
                ok &= depth_at(depths[t], nxt) > 0
                alive[a[~ok]] = False
                cur[a[ok]] = nxt[ok]
                uv[a[ok], t] = nxt[ok]
        if images is not None:
            _refine_from_seed(images, fw, f, uv)
            h_, w_ = depths[0].shape
            for t in range(f + 1, n):  # re-anchored positions must stay in the image on valid depth
                ok = np.isfinite(uv[:, t, 0])
                bad = np.flatnonzero(ok)[(uv[ok, t, 0] < 0) | (uv[ok, t, 0] >= w_) | (uv[ok, t, 1] < 0)
                                         | (uv[ok, t, 1] >= h_)]
                uv[bad, t:] = np.nan
                ok = np.isfinite(uv[:, t, 0])
                bad = np.flatnonzero(ok)[depth_at(depths[t], uv[ok, t]) <= 0]
                uv[bad, t] = np.nan
        all_uv.append(uv)
        all_seed.append(np.full(m, f))
    uv = np.concatenate(all_uv)
    xyz = np.full(uv.shape[:2] + (3,), np.nan)
    for t in range(n):
        ok = np.isfinite(uv[:, t, 0])
        z = depth_at(depths[t], uv[ok, t])
        xyz[np.flatnonzero(ok), t] = lift(uv[ok, t], z, K, c2w[t])
    return Tracks(uv, xyz, np.concatenate(all_seed))
