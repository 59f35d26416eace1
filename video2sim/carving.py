"""Silhouette carving: depth for the pixels of a link that the depth sensor never measured.

A depth sensor drops the pixels of surfaces seen at a grazing angle (a door's edge, a
fridge door seen edge-on, a chair back's side, most of a faucet lever: every 3x3
neighbourhood spans more than its depth-edge threshold), so TSDF fusion of the measured
depth alone leaves those surfaces out, and the link comes out short of its silhouette in
every frame that sees them. The label maps still say where the link is. This module
turns that into depth:

1. candidate voxels: a band of ``reach`` around the link's measured points (link frame);
2. carving, every view voting on every candidate (link-frame camera of that view):
   - *silhouette*: the voxel projects outside the link's mask onto a pixel with no
     occluder (no measured depth of another surface clearly nearer, within
     ``occluder_px``: sensors drop the depth on both sides of an edge, so the pixels
     around a silhouette have none) -> it is not part of the link;
   - *depth*: the voxel projects inside the mask in front of the link's measured depth
     there -> free space; a voxel is carved by depth when most views that measured it say
     so (depth noise), by silhouette when any view does (masks are sharp);
   kept voxels must also fall inside the mask in ``min_views`` views;
3. each mask pixel without depth gets the depth of the first kept voxel along its ray
   (the kept voxels: the link's visual hull, cut by the measured free space).
The filled views are then TSDF-fused as usual, with the silhouettes' free space as well
(:func:`silhouette_distance`, used by meshing.fuse). The hull only gives depth where the
sensor gave none, so over-carving (noisy masks) costs fill and never removes measured
surface; the hull is consistent with every used view's silhouette, so what it adds does
not stick out of any of them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from video2sim.geometry import backproject, project


@dataclass
class CarveConfig:
    reach: float = 0.05  # m: candidate voxels this close to the link's measured points
    min_views: int = 3  # kept voxels fall inside the mask in at least this many views
    occlusion_voxels: float = 2.0  # a pixel this much (in voxels) nearer than the voxel, or ...
    occlusion_rel: float = 0.004  # ... this share of its depth, occludes it
    occluder_px: int = 2  # an occluder's depth is the nearest non-link depth this close (edges lose depth)
    free_voxels: float = 1.5  # in front of the measured link depth by this much (voxels) is free ...
    free_share: float = 0.5  # ... when more than this share of the views measuring it say so
    max_candidates: int = 3_000_000  # the voxel is coarsened until the band fits


@dataclass
class Grid:
    lo: np.ndarray  # [3] corner of voxel (0, 0, 0)
    voxel: float
    dims: np.ndarray  # [3] int
    idx: np.ndarray  # [M, 3] int, the candidate voxels

    @property
    def centres(self) -> np.ndarray:  # [M, 3]
        return self.lo + (self.idx + 0.5) * self.voxel


def candidate_grid(points: np.ndarray, voxel: float, reach: float, max_candidates: int) -> Grid:
    """The voxels within ``reach`` of ``points`` [N, 3], at ``voxel`` doubled until the
    band has at most ``max_candidates``."""
    while True:
        lo = points.min(0) - reach - voxel
        dims = np.ceil((points.max(0) + reach + voxel - lo) / voxel).astype(int) + 1
        seed = np.zeros(dims, bool)
        idx = np.clip(np.floor((points - lo) / voxel).astype(int), 0, dims - 1)
        seed[idx[:, 0], idx[:, 1], idx[:, 2]] = True
        band = ndimage.distance_transform_edt(~seed) * voxel <= reach
        if band.sum() <= max_candidates:
            return Grid(lo, voxel, dims, np.argwhere(band))
        voxel *= 2.0


def _pixels(points: np.ndarray, view) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Indices into ``points`` [M, 3] of those in front of the camera inside the image,
    and their pixel column, row and z-depth."""
    h, w = view.mask.shape
    uv, z = project(points, view.K, view.c2w_cv)  # [M, 2], [M]
    with np.errstate(invalid="ignore"):
        i, j = np.floor(uv[:, 0]), np.floor(uv[:, 1])
        ok = (z > 1e-3) & (i >= 0) & (j >= 0) & (i < w) & (j < h)
    idx = np.flatnonzero(ok)
    return idx, i[idx].astype(int), j[idx].astype(int), z[idx]


def _spread(n: int) -> np.ndarray:
    """0..n-1 in bit-reversed order (0, n/2, n/4, 3n/4, ...): views far apart come first,
    so most candidates are carved away before the rest of the views test them."""
    bits = max(1, int(np.ceil(np.log2(max(n, 2)))))
    rev = np.array([int(format(i, f"0{bits}b")[::-1], 2) for i in range(1 << bits)])
    return rev[rev < n]


def outside(view, cols: np.ndarray, rows: np.ndarray, z: np.ndarray, voxel: float, cfg: CarveConfig,
            seen_behind: bool = False) -> np.ndarray:
    """[P] bool: points at pixels (``cols``, ``rows``) [P] and z-depth ``z`` [P] that the
    view's silhouette puts outside the link: outside its mask, with no measured depth of
    another surface clearly nearer within ``occluder_px`` (an occluder would hide the
    link there; sensors drop the depth on both sides of an edge). With ``seen_behind``
    the other surfaces measured there (within ``occluder_px``) must also all lie clearly
    behind the point: where none was measured, an occluder seen edge-on (a neighbouring
    door) may hide the link, and one at the point's depth may be the link itself,
    mislabelled (estimated masks: the sample cabinet's drawer grew 3.5 cm and jammed)."""
    other = np.where((view.scene_depth > 0) & ~view.mask, view.scene_depth, np.inf)  # [H, W]
    if cfg.occluder_px:
        other = ndimage.grey_erosion(other, size=2 * cfg.occluder_px + 1)  # nearest other surface around
    tol = np.maximum(cfg.occlusion_voxels * voxel, cfg.occlusion_rel * z)
    o = other[rows, cols]
    out = ~view.mask[rows, cols] & ~(o < z - tol)
    return out & np.isfinite(o) & (o > z + tol) if seen_behind else out


def carve(grid: Grid, views, cfg: CarveConfig) -> np.ndarray:
    """[M] bool: the grid's candidate voxels that survive carving by the views
    (``LinkView`` with ``mask`` and ``scene_depth``). A silhouette veto is final, so each
    view only tests the voxels still alive."""
    voxel = grid.voxel
    centres = grid.centres
    M = len(centres)
    alive = np.ones(M, bool)
    inside = np.zeros(M, np.int32)
    front = np.zeros(M, np.int32)
    measured = np.zeros(M, np.int32)
    for k in _spread(len(views)):
        v = views[k]
        live = np.flatnonzero(alive)
        if len(live) == 0:
            break
        sel, ii, jj, zz = _pixels(centres[live], v)
        idx = live[sel]
        m = v.mask[jj, ii]
        alive[idx[outside(v, ii, jj, zz, voxel, cfg)]] = False
        inside[idx[m]] += 1
        link_d = v.depth[jj, ii]  # the link's own measured depth (0 where none)
        meas = m & (link_d > 0)
        measured[idx[meas]] += 1
        front[idx[meas & (zz < link_d - cfg.free_voxels * voxel)]] += 1
    return alive & (inside >= cfg.min_views) & (front <= cfg.free_share * measured)


def silhouette_distance(points: np.ndarray, views, voxel: float, cfg: CarveConfig | None = None
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Per point [M, 3] (link frame): the number of views whose silhouette puts it outside
    the link with some surface seen behind it (:func:`outside`, ``seen_behind``) [M] int,
    and a lower bound on its distance to the link [M] (m): the most, over those views, of
    its distance across the image to the mask, less a pixel (the mask is the silhouette
    sampled at pixel centres), at its depth."""
    cfg = cfg or CarveConfig()
    count = np.zeros(len(points), np.int32)
    dist = np.zeros(len(points))
    for v in views:
        sel, ii, jj, zz = _pixels(points, v)
        out = outside(v, ii, jj, zz, voxel, cfg, seen_behind=True)
        edt = ndimage.distance_transform_edt(~v.mask)  # [H, W] px to the nearest mask pixel
        lat = np.maximum(edt[jj, ii] - 1.0, 0.0) * zz / v.K[0, 0]
        s = sel[out]
        count[s] += 1
        dist[s] = np.maximum(dist[s], lat[out])
    return count, dist


def ray_depth(occupied: np.ndarray, grid: Grid, view, pixels: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """z-depth [P] of the first occupied voxel (``occupied`` [X, Y, Z] bool over the
    grid) along each pixel's ray (``pixels`` = columns, rows), 0 where the ray misses;
    marched at half-voxel steps over the grid's depth range."""
    cols, rows = pixels
    R, c = view.c2w_cv[:3, :3], view.c2w_cv[:3, 3]
    corners = grid.lo + np.stack(np.meshgrid(*[[0, 1]] * 3, indexing="ij"), -1).reshape(-1, 3) * grid.dims * grid.voxel
    zc = (corners - c) @ R[:, 2]
    z0, z1 = max(zc.min(), 1e-3), zc.max()
    if z1 <= z0 or len(cols) == 0:
        return np.zeros(len(cols))
    zs = np.arange(z0, z1 + grid.voxel, 0.5 * grid.voxel)  # [S]
    Kinv = np.linalg.inv(view.K)
    rays = np.stack([cols + 0.5, rows + 0.5, np.ones(len(cols))], -1) @ Kinv.T @ R.T  # [P, 3] per unit z
    out = np.zeros(len(cols))
    for a in range(0, len(cols), 512):
        P = c + rays[a:a + 512, None, :] * zs[None, :, None]  # [p, S, 3]
        g = np.floor((P - grid.lo) / grid.voxel).astype(int)
        ok = np.all((g >= 0) & (g < grid.dims), axis=-1)
        hit = np.zeros(ok.shape, bool)
        hit[ok] = occupied[g[ok][:, 0], g[ok][:, 1], g[ok][:, 2]]
        first = np.argmax(hit, axis=1)
        out[a:a + 512] = np.where(hit.any(axis=1), zs[first], 0.0)
    return out


def fill_views(views: list, voxel: float, cfg: CarveConfig | None = None) -> tuple[list, dict]:
    """The views with the link's unmeasured mask pixels given the carved hull's depth,
    and stats (voxels kept, pixels filled). Views need ``mask`` and ``scene_depth``."""
    from video2sim.meshing import LinkView

    cfg = cfg or CarveConfig()
    pts = [backproject(v.depth, v.K, v.c2w_cv)[v.depth > 0][::4] for v in views]
    pts = np.concatenate(pts) if pts else np.zeros((0, 3))
    if len(pts) < 10:
        return views, {"hull_voxels": 0, "filled_px": 0}
    grid = candidate_grid(pts, voxel, cfg.reach, cfg.max_candidates)
    keep = carve(grid, views, cfg)
    stats = {"hull_voxels": int(keep.sum()), "filled_px": 0, "voxel": grid.voxel}
    if not keep.any():
        return views, stats
    occupied = np.zeros(grid.dims, bool)
    occupied[tuple(grid.idx[keep].T)] = True
    out = []
    for v in views:
        rows, cols = np.nonzero(v.mask & (v.depth <= 0))
        if len(rows) == 0:
            out.append(v)
            continue
        z = ray_depth(occupied, grid, v, (cols, rows))
        d = v.depth.copy()
        d[rows, cols] = z
        stats["filled_px"] += int((z > 0).sum())
        out.append(LinkView(d.astype(np.float32), v.K, v.c2w_cv, v.color, v.mask, v.scene_depth))
    return out, stats
