"""Per-link meshes at the frame-0 pose, by TSDF fusion of per-link depth views.

The fusion core takes per-link *views* (:class:`LinkView`: a depth map that shows only
that link, the intrinsics, a camera pose *relative to the link at its frame-0 pose*, and
optionally colour), so any source of per-link depth plugs in:

- ground-truth / init-only runs (:func:`capture_link_views`): the capture's depth,
  masked by the label maps (ground-truth masks or analysis ``segmentation/``); a moving
  part's view of frame t uses the camera pose mapped back by the part's motion,
  ``c2w' = T_k(t)^-1 @ c2w(t)``, so the part is fused at its frame-0 pose from every
  frame (observed interiors included: a drawer's box seen when pulled out) and never
  with the base;
- trained Gaussians (later): render depth from the capture's cameras with only one
  link's Gaussians and pass those renderings to :func:`mesh_from_views`.

Each link: fuse (open3d tensor ``VoxelBlockGrid``; ``ScalableTSDFVolume`` returns empty
meshes in open3d 0.20; a moving link at voxels no coarser than its pixels,
:func:`link_voxel_size`, with its silhouettes' free space, :func:`_silhouette_free_space`),
extract, keep the relevant connected components, simplify to a face budget (fast-simplification) and keep vertex colour. The static base is cropped to
a box around the moving parts' swept volume (``crop_margin``, grown where the kept base
reaches it), the room's planes (floor, walls: :func:`_remove_env_planes`) are removed,
and only components attached to the moving parts (near them, near a rotating part's
axis, or through a chain of close components) are kept. TSDF output is put in a
canonical order first, so that the result does not vary from run to run. ``with_scene``
also fuses the whole static scene coarsely.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable, Iterable

import numpy as np
import trimesh
from scipy import ndimage
from scipy.spatial import cKDTree

from video2sim import carving
from video2sim.geometry import backproject, project

log = logging.getLogger(__name__)


@dataclass
class MeshingConfig:
    voxel_size: float = 0.005  # m, moving links and base ...
    min_voxel_size: float = 0.002  # m: ... a moving link seen finer gets its pixel width, down to this (link_voxel_size)
    trunc_voxels: float = 4.0  # TSDF truncation in voxels (of voxel_size)
    depth_max: float = 5.0  # m, farther pixels are ignored
    max_views: int = 60  # frames used (evenly subsampled)
    mask_erode_px: int = 1  # drop mixed pixels on label borders ...
    rim_keep_tol: float = 0.01  # m: ... but keep those within this of the mean of their inner 4-neighbours ...
    fill_rim: bool = True  # ... but give a link's pixels without depth their neighbours' (fill_rim)
    edge_threshold: float = 0.04  # relative depth jump that marks a flying pixel
    weight_threshold: float = 1.5  # min fused observations for a surface voxel
    face_budget: int = 20_000  # per link after simplification
    min_component_fraction: float = 0.05  # keep components >= this share of the largest's area ...
    solid_component_area: float = 5e-5  # m^2: ... or at least this large (a drawer's inside seen through a gap)
    speck_area: float = 2e-5  # m^2: components smaller than this are never kept
    crop_margin: float = 0.6  # m around the moving parts' swept box, for the base
    attach_distance: float = 0.06  # m: base components this close to a moving part are kept ...
    axis_reach: float = 0.15  # m: ... or this close to a rotating part's axis within reach of its ends ...
    link_distance: float = 0.015  # m: ... and then those this close to a kept one ...
    support_touch: float = 0.03  # m: ... or standing on the floor (lowest point this close to it) ...
    support_height: float = 0.03  # m: ... at least this tall ...
    support_radius: float = 0.05  # m: ... with the object above its top within this across
    crop_grow_steps: int = 2  # times the crop box may grow where the base reaches it ...
    crop_grow_vertices: int = 20  # ... with at least this many vertices (within two voxels)
    env_overhang: float = 0.1  # m: a plane sticking out this far both sides of the swept box ...
    env_touch: float = 0.05  # m: ... its regions reaching this close to the crop box's boundary are environment
    env_slab: float = 0.015  # m: faces parallel to an environment plane within this are on it
    env_region_gap: float = 0.1  # m: pieces of a plane closer than this are one region
    min_plane_fraction: float = 0.03  # planes with fewer inliers (share of vertices) are ignored
    max_env_planes: int = 6
    plane_distance_voxels: float = 1.0  # RANSAC inlier distance
    ransac_seed: int = 0
    min_env_region_faces: int = 50  # smaller regions on an environment plane are dropped too
    carve: bool = True  # moving links: unmeasured mask pixels get the carved hull's depth (carving.py) ...
    free_space: bool = True  # ... and the silhouettes' free space is fused too (fuse) ...
    # ... where at least this many views' silhouettes put a voxel outside the link: one view whose label map
    # missed the link (laptop_mono_s1's lid seen edge-on at frame 16, 1 of its 239 pixels labelled) carved all of
    # it away. Replay IoU of the bench's analysed assets, 1 view -> 2: laptop_mono_s1 0.693 -> 0.728,
    # liftchair_mono_s1 0.608 -> 0.707, cupboard_sensor_s0 door_2 0.661 -> 0.710, faucet / laptop / drawer
    # sensor within +-0.004; ground-truth path (benchmarks/gt_check.sh) faucet lever 0.904 -> 0.903, cupboard
    # door_2 0.913 -> 0.926. 3 and 5 views gain more on those assets (laptop_mono 0.817 / 0.845) but let the
    # back of a small part's hub, outside the silhouettes of few views, stay (tests/test_carving.py lever: 0.72 <
    # 0.75 worst view at 3)
    free_space_min_views: int = 2
    scene_voxel_size: float = 0.02
    scene_face_budget: int = 60_000
    block_count: int = 40_000


@dataclass
class LinkView:
    depth: np.ndarray  # [H, W] float32 metres; 0 = not this link / invalid
    K: np.ndarray  # [3, 3]
    c2w_cv: np.ndarray  # [4, 4] camera pose relative to the link's frame-0 pose
    color: np.ndarray | None = None  # [H, W, 3] uint8
    mask: np.ndarray | None = None  # [H, W] bool, the link's whole label mask (for carving)
    scene_depth: np.ndarray | None = None  # [H, W] the frame's measured depth, all labels (for carving)


# --------------------------------------------------------------------------- fusion core


def fuse(views: Iterable[LinkView], voxel_size: float, trunc: float, depth_max: float,
         weight_threshold: float, block_count: int = 40_000, free_space: bool = False,
         free_min_views: int = 1) -> trimesh.Trimesh:
    """TSDF-fuse the views and extract a triangle mesh (vertex colours when given).

    Voxel blocks are allocated around every valid pixel's point (open3d's own allocation
    from a depth image samples every 4th pixel, so a part a few pixels wide -- a faucet
    lever -- lost its rims). With ``free_space`` and views that carry ``mask`` and
    ``scene_depth``, the silhouettes bound the TSDF from below as well, at voxels that at
    least ``free_min_views`` silhouettes put outside the link (:func:`_silhouette_free_space`)."""
    import open3d as o3d

    views = list(views)
    dev = o3d.core.Device("CPU:0")
    vbg = o3d.t.geometry.VoxelBlockGrid(
        attr_names=("tsdf", "weight", "color"), attr_dtypes=(o3d.core.float32,) * 3,
        attr_channels=((1), (1), (3)), voxel_size=voxel_size, block_resolution=8,
        block_count=block_count, device=dev)
    n = 0
    for v in views:
        d = np.ascontiguousarray(v.depth, dtype=np.float32)
        if not np.any(d > 0):
            continue
        depth = o3d.t.geometry.Image(o3d.core.Tensor(d))
        col = v.color if v.color is not None else np.full(d.shape + (3,), 180, np.uint8)
        color = o3d.t.geometry.Image(o3d.core.Tensor(np.ascontiguousarray(col, dtype=np.float32) / 255.0))
        K = o3d.core.Tensor(np.asarray(v.K, np.float64))
        ext = o3d.core.Tensor(np.linalg.inv(v.c2w_cv).astype(np.float64))
        P = backproject(d, v.K, v.c2w_cv)[(d > 0) & (d <= depth_max)]  # [N, 3]
        if len(P) == 0:
            continue
        pcd = o3d.t.geometry.PointCloud(o3d.core.Tensor(P.astype(np.float32)))
        try:
            blocks = vbg.compute_unique_block_coordinates(pcd, trunc_voxel_multiplier=trunc / voxel_size)
        except RuntimeError as exc:  # open3d aborts on a view whose pixels touch no block
            if "No block is touched" not in str(exc):
                raise
            continue
        vbg.integrate(blocks, depth, color, K, K, ext, 1.0, depth_max, trunc_voxel_multiplier=trunc / voxel_size)
        n += 1
    if n == 0:
        return trimesh.Trimesh()
    if free_space and all(v.mask is not None and v.scene_depth is not None for v in views):
        _silhouette_free_space(vbg, views, voxel_size, trunc, free_min_views)
    m = vbg.extract_triangle_mesh(weight_threshold=weight_threshold).to_legacy()
    V, F = np.asarray(m.vertices), np.asarray(m.triangles)
    if len(F) == 0:
        return trimesh.Trimesh()
    C = (np.clip(np.asarray(m.vertex_colors), 0, 1) * 255).astype(np.uint8) if m.has_vertex_colors() else None
    V, F, C = _canonical_order(V, F, C)
    return trimesh.Trimesh(V, F, vertex_colors=C, process=False)


def _silhouette_free_space(vbg, views: list[LinkView], voxel_size: float, trunc: float, min_views: int = 1) -> None:
    """Silhouettes as TSDF observations, in place: a voxel that at least ``min_views`` views'
    silhouettes put outside the link (one label map that missed the link must not carve
    it) is at least the bound of :func:`carving.silhouette_distance` away from it, so its
    TSDF is raised to that (over ``trunc``) and a voxel no depth observed gets it with one
    observation per such view. The masked depth alone says nothing
    outside the link's pixels: where the link's side was never measured (the back of a
    faucet lever's hub, seen only from the front) the voxels beyond its rim stayed
    unobserved, marching cubes stopped a voxel short of the silhouette, and voxels
    behind a thin part's front (within the truncation) stayed "inside" past its back."""
    coords, flat = vbg.voxel_coordinates_and_flattened_indices()
    C = coords.numpy().astype(np.float64)  # [M, 3] voxel positions (link frame)
    flat = flat.numpy()  # [M] into the flattened attributes
    tsdf = vbg.attribute("tsdf").numpy().reshape(-1)  # views into the grid's memory
    weight = vbg.attribute("weight").numpy().reshape(-1)
    count, dist = carving.silhouette_distance(C, views, voxel_size)  # [M], [M]
    free = count >= max(min_views, 1)
    f = flat[free]
    bound = np.minimum(dist[free] / trunc, 1.0).astype(np.float32)
    seen = weight[f] > 0
    tsdf[f] = np.where(seen, np.maximum(tsdf[f], bound), bound)
    weight[f] = np.where(seen, weight[f], count[free])


def _canonical_order(V: np.ndarray, F: np.ndarray, C: np.ndarray | None):
    """Vertices sorted by position, faces by their (rotated) vertex indices: the block
    hash map of the TSDF returns the same surface in a different order on every run, and
    all that follows (component labels, RANSAC samples) must not depend on that order."""
    order = np.lexsort((V[:, 2], V[:, 1], V[:, 0]))
    inv = np.empty_like(order)
    inv[order] = np.arange(len(order))
    F = inv[F]
    r = np.argmin(F, axis=1)  # rotate each face to start at its smallest index (winding kept)
    F = np.take_along_axis(F, (r[:, None] + np.arange(3)) % 3, axis=1)
    F = F[np.lexsort((F[:, 2], F[:, 1], F[:, 0]))]
    return V[order], F, (C[order] if C is not None else None)


def keep_components(mesh: trimesh.Trimesh, min_fraction: float,
                    keep: Callable[[trimesh.Trimesh], bool] | None = None, solid_area: float = np.inf,
                    speck_area: float = 0.0) -> trimesh.Trimesh:
    """Connected components of area >= ``speck_area`` for which ``keep(component)`` holds
    (all when None), then of those the ones with area >= ``min_fraction`` x the largest's
    or >= ``solid_area`` (m^2): a surface seen only in pieces (a drawer's inside through
    its opening, a chair's column under the seat) is kept, specks and slivers of
    mislabelled pixels are not."""
    if len(mesh.faces) == 0:
        return mesh
    labels = trimesh.graph.connected_component_labels(mesh.face_adjacency, node_count=len(mesh.faces))
    areas = np.bincount(labels, weights=mesh.area_faces)
    comps = np.flatnonzero(areas >= speck_area)
    if keep is not None:
        comps = np.array([c for c in comps if keep(_submesh(mesh, labels == c))], dtype=int)
    if len(comps) == 0:
        return trimesh.Trimesh()
    comps = comps[areas[comps] >= min(min_fraction * areas[comps].max(), solid_area)]
    return _submesh(mesh, np.isin(labels, comps))


def _submesh(mesh: trimesh.Trimesh, face_mask: np.ndarray) -> trimesh.Trimesh:
    if not np.any(face_mask):
        return trimesh.Trimesh()
    F = mesh.faces[face_mask]
    used, inv = np.unique(F, return_inverse=True)
    colors = None
    if getattr(mesh.visual, "kind", None) == "vertex":
        colors = np.asarray(mesh.visual.vertex_colors)[used]
    return trimesh.Trimesh(mesh.vertices[used], inv.reshape(-1, 3), vertex_colors=colors, process=False)


def simplify(mesh: trimesh.Trimesh, face_budget: int) -> trimesh.Trimesh:
    """Quadric decimation to at most ``face_budget`` faces; colours moved to the new
    vertices from their nearest original vertex."""
    import fast_simplification

    if len(mesh.faces) <= face_budget:
        return mesh
    V, F = fast_simplification.simplify(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64),
                                        target_reduction=1.0 - face_budget / len(mesh.faces))
    colors = None
    if getattr(mesh.visual, "kind", None) == "vertex":
        _, idx = cKDTree(mesh.vertices).query(V)
        colors = np.asarray(mesh.visual.vertex_colors)[idx]
    out = trimesh.Trimesh(V, F, vertex_colors=colors, process=False)
    out.remove_unreferenced_vertices()
    return out


def mesh_from_views(views: Iterable[LinkView], cfg: MeshingConfig | None = None,
                    keep: Callable[[trimesh.Trimesh], bool] | None = None,
                    voxel_size: float | None = None, face_budget: int | None = None,
                    trunc: float | None = None) -> trimesh.Trimesh:
    """One link: fuse -> extract -> relevant components -> simplify (colour kept);
    ``trunc`` defaults to ``trunc_voxels`` voxels."""
    cfg = cfg or MeshingConfig()
    vs = voxel_size or cfg.voxel_size
    m = fuse(views, vs, trunc or cfg.trunc_voxels * vs, cfg.depth_max, cfg.weight_threshold, cfg.block_count,
             cfg.free_space, cfg.free_space_min_views)
    m = keep_components(m, cfg.min_component_fraction, keep, cfg.solid_component_area, cfg.speck_area)
    return simplify(m, face_budget or cfg.face_budget)


def link_voxel_size(views: list[LinkView], cfg: MeshingConfig) -> float:
    """A moving link's voxel: ``voxel_size``, or the width of a pixel at the link's median
    measured depth where that is finer (down to ``min_voxel_size``): a part only a few
    pixels wide (a faucet lever, 5 px across) needs its rims placed to a fraction of a
    pixel, which 5 mm voxels 3 mm pixels apart cannot (replay IoU 0.84 -> 0.9)."""
    z = np.concatenate([v.depth[v.depth > 0] for v in views] + [np.zeros(0, np.float32)])
    if len(z) == 0:
        return cfg.voxel_size
    foot = float(np.median(z)) / float(np.median([v.K[0, 0] for v in views]))
    return float(np.clip(foot, cfg.min_voxel_size, cfg.voxel_size))


# --------------------------------------------------------------------------- capture views


def frame_indices(n: int, max_views: int) -> np.ndarray:
    return np.unique(np.linspace(0, n - 1, min(n, max_views)).round().astype(int))


def clean_depth(depth: np.ndarray, edge_threshold: float) -> np.ndarray:
    """Zero flying pixels: those whose depth differs from a valid 4-neighbour by more than
    ``edge_threshold`` x depth. Invalid (0) neighbours do not count: a sensor that drops
    its edge pixels leaves genuine surface beside the hole (a drawer's inside seen through
    a one-pixel gap), which must not be eroded away."""
    d = depth.astype(np.float32).copy()
    pad = np.pad(d, 1, mode="edge")
    jump = np.zeros_like(d)
    for dy, dx in ((0, 1), (2, 1), (1, 0), (1, 2)):
        nb = pad[dy:dy + d.shape[0], dx:dx + d.shape[1]]
        jump = np.maximum(jump, np.where(nb > 0, np.abs(nb - d), 0))
    d[jump > edge_threshold * np.maximum(d, 1e-6)] = 0
    return d


def fill_rim(depth: np.ndarray, mask: np.ndarray, edge_threshold: float) -> np.ndarray:
    """Pixels of ``mask`` without depth whose valid 4-neighbours in ``mask`` agree (within
    ``edge_threshold`` x depth), filled with their mean; 0 elsewhere. A depth sensor drops
    the pixels on both sides of a depth edge, so a link's outermost pixel ring has no depth
    in any frame and the fused link would come out a pixel short all round (the lift
    chair's seat: replay IoU 0.89 with the true seat mesh at 1.0); the label map still
    says the ring is the link's, at about its neighbours' depth."""
    h, w = depth.shape
    d = np.where(mask & (depth > 0), depth, 0).astype(np.float32)
    pad = np.pad(d, 1)
    s = np.zeros_like(d)
    c = np.zeros_like(d)
    lo = np.full_like(d, np.inf)
    hi = np.zeros_like(d)
    for dy, dx in ((0, 1), (2, 1), (1, 0), (1, 2)):
        nb = pad[dy:dy + h, dx:dx + w]
        ok = nb > 0
        s += np.where(ok, nb, 0)
        c += ok
        lo = np.where(ok, np.minimum(lo, nb), lo)
        hi = np.maximum(hi, nb)
    fill = mask & (depth <= 0) & (c > 0) & (hi - lo <= edge_threshold * np.where(c > 0, lo, 1))
    return np.where(fill, s / np.maximum(c, 1), 0).astype(np.float32)


def capture_link_views(capture, parts, labels_fn: Callable[[int], np.ndarray], cfg: MeshingConfig,
                       frames: np.ndarray | None = None) -> dict[int, list[LinkView]]:
    """Per link id (0 = static) the masked views of every used frame, moving links'
    camera poses mapped back to the frame-0 pose."""
    if capture.c2w_gl is None:
        from video2sim.errors import UserError

        raise UserError(f"{capture.root} has no camera poses: meshing needs transform_matrix per frame "
                        "(run video2sim analyze, which estimates them)")
    frames = frame_indices(capture.num_frames, cfg.max_views) if frames is None else frames
    c2w = capture.c2w_cv
    views: dict[int, list[LinkView]] = {0: []}
    for p in parts:
        views[p.id] = []
    st = np.ones((3, 3), bool)
    for t in frames:
        depth = clean_depth(capture.depth(int(t)), cfg.edge_threshold)
        depth[depth > cfg.depth_max] = 0
        img = capture.image(int(t))
        lab = labels_fn(int(t))
        for k in views:
            full = lab == k
            mask = full
            if cfg.mask_erode_px:
                mask = ndimage.binary_erosion(mask, st, iterations=cfg.mask_erode_px)
            dk = np.where(mask, depth, 0).astype(np.float32)
            for _ in range(cfg.mask_erode_px + 1 if cfg.rim_keep_tol else 0):  # ring depths that continue the inside
                inner = fill_rim(dk, full, cfg.edge_threshold)  # [H, W] inner 4-neighbours' mean, 0 where none
                keep = full & ~mask & (inner > 0) & (np.abs(depth - inner) <= cfg.rim_keep_tol)
                dk = np.where(keep, depth, dk)  # (passes: a ring's corners have no inner 4-neighbour)
            if cfg.fill_rim:
                rim = fill_rim(depth, full, cfg.edge_threshold)
                dk = np.where(rim > 0, rim, dk)
            if not np.any(dk > 0) and not (k and cfg.carve):  # carving uses views without the link too
                continue
            pose = c2w[t]
            if k:
                part = next(p for p in parts if p.id == k)
                pose = np.linalg.inv(part.transform(int(t))) @ pose
            views[k].append(LinkView(dk, capture.K, pose, img, full if k else None, depth if k else None))
    return views


def _crop_views(views: list[LinkView], lo: np.ndarray, hi: np.ndarray) -> list[LinkView]:
    out = []
    for v in views:
        P = backproject(v.depth, v.K, v.c2w_cv)
        inside = np.all((P >= lo) & (P <= hi), axis=-1) & (v.depth > 0)
        out.append(LinkView(np.where(inside, v.depth, 0).astype(np.float32), v.K, v.c2w_cv, v.color))
    return out


def _band(P: np.ndarray, NP: np.ndarray, q: np.ndarray, n: np.ndarray, t: float) -> np.ndarray:
    """[M] bool: points P [M, 3] within ``t`` of the plane (q, n) whose normals NP [M, 3] are
    within ~25 deg of n."""
    return (np.abs((P - q) @ n) < t) & (np.abs(NP @ n) > 0.9)


def _lsq_plane(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares plane (centroid [3], unit normal [3]) of points P [M, 3]."""
    q = P.mean(0)
    return q, np.linalg.svd(P - q, full_matrices=False)[2][-1]


def _fit_plane(V: np.ndarray, N: np.ndarray, candidate: np.ndarray, thr: float, rng, iterations: int = 300,
               pairs: int = 4):
    """Normal-guided three-point RANSAC: per seed vertex, ``pairs`` planes through it and
    two random vertices of its rough plane (within 4 thr along its normal, normals
    within ~25 deg) -- wide baselines, so a hypothesis is not tilted by the noise of one
    vertex normal; the plane with most inliers (distance < thr/2 and normal within
    ~25 deg) is refitted by least squares on tight bands (thr/2, thr/4) so that it
    settles on one of two close parallel layers (a rug 8 mm above the floor, a door
    jamb 2 cm in front of its wall) instead of tilting across both; returns the inlier
    mask (over all vertices, distance < thr)."""
    idx = np.flatnonzero(candidate)
    sample = idx if len(idx) <= 20_000 else rng.choice(idx, 20_000, replace=False)
    S, SN = V[sample], N[sample]
    best, best_count = None, 0
    for i in rng.choice(len(S), min(iterations, len(S)), replace=False):
        q0, n0 = S[i], SN[i]
        rough = np.flatnonzero(_band(S, SN, q0, n0, 4 * thr))
        if len(rough) < 3:
            continue
        for _ in range(pairs):
            j, k = rng.choice(rough, 2, replace=False)
            n = np.cross(S[j] - q0, S[k] - q0)
            nn = float(np.linalg.norm(n))
            if nn < 1e-3:  # twice the triangle's area in m^2: too narrow to fix a normal
                continue
            n = n / nn
            if abs(float(n @ n0)) < 0.9:
                continue
            count = np.count_nonzero(_band(S, SN, q0, n, 0.5 * thr))
            if count > best_count:
                best, best_count = (q0, n), count
    if best is None:
        return np.zeros(len(V), bool)
    q, n = best
    for t in (0.5 * thr, 0.25 * thr):
        inl = candidate & _band(V, N, q, n, t)
        if inl.sum() < 3:
            break
        q, n = _lsq_plane(V[inl])
    return candidate & _band(V, N, q, n, thr)


def _overhangs(P: np.ndarray, swept_lo, swept_hi, cfg: MeshingConfig) -> bool:
    """Points sticking out of the swept box by ``env_overhang`` on both sides of some axis."""
    over = np.minimum(swept_lo - P.min(0), P.max(0) - swept_hi)
    return bool(np.max(over) >= cfg.env_overhang)


def _touches(P: np.ndarray, crop, tol: float) -> bool:
    """Points reaching within ``tol`` of the crop box's boundary on some side."""
    gap = np.minimum(P.min(0) - crop[0], crop[1] - P.max(0))
    return bool(np.min(gap) <= tol)


def _plane_regions(P: np.ndarray, gap: float) -> np.ndarray:
    """Labels of the points' regions: points (thinned to a gap/5 grid) closer than ``gap``
    are connected, so a plane's pieces separated by less (occlusion seams, label
    borders, a door jamb across a wall) form one region and pieces farther apart (a desk
    and a side table of the same height) do not."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    cell = np.floor(P / (gap / 5)).astype(np.int64)
    _, first, inv = np.unique(cell, axis=0, return_index=True, return_inverse=True)
    Q = P[first]
    pairs = cKDTree(Q).query_pairs(gap, output_type="ndarray")
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(Q), len(Q)))
    _, lab = connected_components(g, directed=False)
    return lab[inv.ravel()]


def _remove_env_planes(mesh: trimesh.Trimesh, swept_lo, swept_hi, cfg: MeshingConfig,
                       crop: tuple[np.ndarray, np.ndarray], rng_seed: int = 0,
                       planes_out: list | None = None, up: np.ndarray | None = None,
                       cameras: np.ndarray | None = None) -> trimesh.Trimesh:
    """Drop faces on environment planes (floor, walls).

    Planes are found by RANSAC (:func:`_fit_plane`, at most ``max_env_planes``, each
    holding at least ``min_plane_fraction`` of the vertices) and split into regions
    (:func:`_plane_regions`: pieces closer than ``env_region_gap`` joined). A plane is
    the room's when one of its regions both sticks out of the moving parts' swept box by
    ``env_overhang`` on both sides of some axis and runs on to the crop box's boundary
    (within ``env_touch``): the room continues past the crop round the object, while an
    object's own faces (a cabinet's sides, top, front) stay within the swept box on one
    side at least, and a desk under a laptop or a counter round a faucet (wider than the
    moving parts, but finite) stays inside the crop -- the crop box must therefore hold
    the whole object, and mesh_links grows it until it does. Given the cameras' ``up``,
    the lowest plane facing up is the room's floor too when no room plane facing up is
    lower (a floor seen only behind a desk, in pieces that do not overhang it on both
    sides). A room plane takes the faces parallel to it within ``env_slab`` (a rug on the
    floor) and the crease where it meets another (vertices within ``env_slab`` of both);
    of its faces, the regions that reach
    the crop boundary, or have fewer than ``min_env_region_faces`` faces, are dropped
    (a side table as high as the laptop's desk, 20 cm off it, is another region: the
    desk stays), and so are components left lying within its slab and within
    ``env_region_gap`` of a dropped region and facing along its normal on the whole
    (the plane's noise: bumps whose normals are off, as on a floor seen at a grazing
    angle through a doorway). The room planes (point, normal) are appended to
    ``planes_out`` when given."""
    V = np.asarray(mesh.vertices)
    if len(V) < 100:
        return mesh
    N = np.asarray(mesh.vertex_normals)
    rng = np.random.default_rng(rng_seed)
    candidate = np.ones(len(V), bool)  # not yet explained by a plane
    plane_of = np.full(len(V), -1)  # room plane per vertex
    planes, others = [], []
    thr = cfg.plane_distance_voxels * cfg.voxel_size
    for k in range(cfg.max_env_planes):
        if candidate.sum() < max(100, cfg.min_plane_fraction * len(V)):
            break
        inl = _fit_plane(V, N, candidate, thr, rng)
        if inl.sum() < cfg.min_plane_fraction * len(V):
            break
        P = V[inl]
        if _overhangs(P, swept_lo, swept_hi, cfg):
            reg = _plane_regions(P, cfg.env_region_gap)
            room = any(_overhangs(P[reg == r], swept_lo, swept_hi, cfg) and _touches(P[reg == r], crop, cfg.env_touch)
                       for r in np.unique(reg))
        else:
            room = False
        if room:
            # the slab round an environment plane is environment too: a second layer a few
            # mm off it (a rug on the floor) would otherwise be left as a remnant smaller
            # than min_plane_fraction; the plane is refitted to the whole slab, as a fit
            # across two wide layers tilts (its far ends would leave the slab)
            q, n = _lsq_plane(P)
            for _ in range(2):
                q, n = _lsq_plane(V[candidate & _band(V, N, q, n, cfg.env_slab)])
            inl = inl | (candidate & _band(V, N, q, n, cfg.env_slab))
            plane_of[inl] = k
            planes.append((k, q, n))
        else:
            others.append((k, *_lsq_plane(P), inl))
        candidate &= ~inl
    if up is not None and cameras is not None:
        # the floor is the room's even where the object hides it but for pieces that do not
        # overhang it on both sides (behind a desk): the lowest plane facing up, if lower
        # than any room plane facing up
        ups = [(float(q @ up), k, q, n, inl) for k, q, n, inl in others if _facing_up(q, n, cameras, up)]
        room_up = [float(q @ up) for _, q, n in planes if _facing_up(q, n, cameras, up)]
        if ups and (not room_up or min(ups)[0] < min(room_up)):
            _, k, q, n, inl = min(ups, key=lambda u: u[0])
            inl = inl | (candidate & _band(V, N, q, n, cfg.env_slab))
            plane_of[inl] = k
            planes.append((k, q, n))
            candidate &= ~inl
    if len(planes) >= 2:
        # the rounded crease where two such planes meet (floor and wall) is on neither by
        # its normals, but within the slab of both: it goes with the nearer
        free = np.flatnonzero(plane_of < 0)
        dist = np.stack([np.abs((V[free] - q) @ n) for _, q, n in planes], axis=1)
        crease = np.count_nonzero(dist < cfg.env_slab, axis=1) >= 2
        plane_of[free[crease]] = np.array([k for k, _, _ in planes])[np.argmin(dist[crease], axis=1)]
    if planes_out is not None:
        planes_out.extend((q, n) for _, q, n in planes)
    fp = plane_of[mesh.faces]
    on_plane = np.all(fp >= 0, axis=1)  # a face across a crease goes with its first vertex's plane
    if not on_plane.any():
        return mesh
    drop = np.zeros(len(mesh.faces), bool)
    env_planes = []
    for k, q, n in planes:
        fk = np.flatnonzero(on_plane & (fp[:, 0] == k))
        if len(fk) == 0:
            continue
        centres = V[mesh.faces[fk]].mean(1)
        reg = _plane_regions(centres, cfg.env_region_gap)
        env_k = np.zeros(len(mesh.faces), bool)
        for r in np.unique(reg):
            fr = fk[reg == r]
            if len(fr) < cfg.min_env_region_faces or _touches(V[np.unique(mesh.faces[fr])], crop, cfg.env_touch):
                env_k[fr] = True
        drop |= env_k
        if env_k.any():
            env_planes.append((q, n, cKDTree(centres[env_k[fk]])))
    rest = _submesh(mesh, ~drop)
    if len(rest.faces) == 0 or not env_planes:
        return rest
    # what is left lying flat within the slab amid an environment region is its noise (a
    # floor seen at a grazing angle through a doorway: bumps whose normals are off)
    labels = trimesh.graph.connected_component_labels(rest.face_adjacency, node_count=len(rest.faces))
    vlab = np.full(len(rest.vertices), -1)
    vlab[rest.faces.ravel()] = np.repeat(labels, 3)
    flat = np.zeros(labels.max() + 1, bool)
    area = np.bincount(labels, weights=rest.area_faces)
    for q, n, tree in env_planes:
        near = np.abs((rest.vertices - q) @ n) < cfg.env_slab
        near &= tree.query(rest.vertices, distance_upper_bound=cfg.env_region_gap)[0] < np.inf
        off = np.bincount(vlab[~near & (vlab >= 0)], minlength=len(flat)) > 0
        # facing along the plane on the whole (not an object's vertical strip just above the floor)
        facing = np.bincount(labels, weights=rest.area_faces * np.abs(rest.face_normals @ n)) > 0.5 * area
        flat |= ~off & facing
    return _submesh(rest, ~flat[labels])


def _axis_segments(parts, meshes: dict, reach: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per rotating part (R, RT) the stretch of its joint axis that the part spans at
    frame 0, extended by ``reach`` at both ends: the base holds a rotating part on its
    axis (a chair's column under the seat, a hinge's carcass edge), even where the
    contact itself is hidden (the column's top inside the seat's tube)."""
    segs = []
    for p in parts:
        V = meshes[p.id].vertices
        if p.motion_type not in ("R", "RT") or p.point is None or len(V) == 0:
            continue
        u = np.asarray(p.direction, float) / np.linalg.norm(p.direction)
        s = (V - p.point) @ u
        segs.append((p.point + (s.min() - reach) * u, p.point + (s.max() + reach) * u))
    return segs


def _segment_distance(P: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    s = np.clip((P - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return np.linalg.norm(P - (a + s[:, None] * ab), axis=1)


def _attached_components(mesh: trimesh.Trimesh, attached: Callable[[np.ndarray], bool],
                         cfg: MeshingConfig,
                         supports: Callable[[np.ndarray, np.ndarray], bool] | None = None,
                         enclosing: np.ndarray | None = None) -> trimesh.Trimesh:
    """The base's components: those of area >= ``speck_area`` that ``attached(vertices)``
    accepts (near a moving part or a rotating part's axis), then, repeatedly, those within
    ``link_distance`` of a component already kept (a shelf seen apart from the side it
    rests on); then those that ``supports(vertices, kept vertices)`` accepts (legs whose
    join to what they hold up is never seen) and what links to them; then those inside
    (within a voxel) the convex hull of the kept ones and the ``enclosing`` points (the
    moving parts), and what links to them; of all these the
    ones of area >= ``min_component_fraction`` x the largest's or >= ``solid_component_area``."""
    if len(mesh.faces) == 0:
        return mesh
    labels = trimesh.graph.connected_component_labels(mesh.face_adjacency, node_count=len(mesh.faces))
    areas = np.bincount(labels, weights=mesh.area_faces)
    vlab = np.full(len(mesh.vertices), -1)
    vlab[mesh.faces.ravel()] = np.repeat(labels, 3)
    V = np.asarray(mesh.vertices)
    comps = np.flatnonzero(areas >= cfg.speck_area)
    kept = np.zeros(len(areas), bool)
    kept[[c for c in comps if attached(V[vlab == c])]] = True
    pending = np.zeros(len(areas), bool)
    pending[comps] = True
    pending &= ~kept

    def link(new):
        while new.any() and pending.any():
            tree = cKDTree(V[new[vlab] & (vlab >= 0)])
            cand = pending[vlab] & (vlab >= 0)
            d, _ = tree.query(V[cand], distance_upper_bound=cfg.link_distance)
            new = np.zeros(len(areas), bool)
            new[np.unique(vlab[cand][np.isfinite(d)])] = True
            new &= pending
            kept[new] = True
            pending[new] = False

    link(kept.copy())
    if supports is not None and kept.any() and pending.any():
        K = V[kept[vlab] & (vlab >= 0)]
        new = np.zeros(len(areas), bool)
        new[[c for c in np.flatnonzero(pending) if supports(V[vlab == c], K)]] = True
        kept[new] = True
        pending[new] = False
        link(new)
    if enclosing is not None and kept.any() and pending.any():
        # inside the convex hull of the object (kept base and moving parts): its interior,
        # seen through an opening but apart from the carcass (a cupboard's back wall
        # behind an opened door, its joins to the sides hidden)
        from scipy.spatial import ConvexHull, QhullError

        try:
            hull = ConvexHull(np.vstack([V[kept[vlab] & (vlab >= 0)], enclosing]))
        except QhullError:
            hull = None
        if hull is not None:
            E = hull.equations
            new = np.zeros(len(areas), bool)
            for c in np.flatnonzero(pending):
                P = V[vlab == c]
                new[c] = bool(np.all(P @ E[:, :3].T + E[:, 3] <= cfg.voxel_size))
            kept[new] = True
            pending[new] = False
            link(new)
    if not kept.any():
        return trimesh.Trimesh()
    ks = np.flatnonzero(kept)
    ks = ks[areas[ks] >= min(cfg.min_component_fraction * areas[ks].max(), cfg.solid_component_area)]
    return _submesh(mesh, np.isin(labels, ks))


def _facing_up(q: np.ndarray, n: np.ndarray, cameras: np.ndarray, up: np.ndarray) -> bool:
    """The plane's normal, turned towards the cameras, is within ~35 deg of ``up``."""
    n = n if float(np.mean((cameras - q) @ n)) > 0 else -n
    return float(n @ up) > np.cos(np.radians(35))


def _floor(planes: list, cameras: np.ndarray, up: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The room plane that is the floor: the lowest whose normal (turned towards the
    cameras) is within ~35 deg of ``up`` (the cameras' mean up axis: hand-held videos keep
    them nearly upright); normal returned upwards."""
    best = None
    for q, n in planes:
        if _facing_up(q, n, cameras, up) and (best is None or float(q @ up) < float(best[0] @ up)):
            best = (q, n if float(n @ up) > 0 else -n)
    return best


def _supports(P: np.ndarray, K: np.ndarray, floor, cfg: MeshingConfig) -> bool:
    """A component stands on the floor under the object: its lowest point within
    ``support_touch`` of the floor, at least ``support_height`` tall, and its top below
    some of ``K`` (the kept base and the moving parts) within ``support_radius`` across
    (a desk's legs under its top, a chair's star leg under its seat: the hidden joins
    leave them apart from what they hold up)."""
    q, n = floor
    h = (P - q) @ n
    if h.min() > cfg.support_touch or h.max() - h.min() < cfg.support_height:
        return False
    top = P[h >= h.max() - 0.01]
    hk = (K - q) @ n
    above = K[hk > h.max() + 0.01]
    if len(above) == 0:
        return False
    flat = lambda X: X - np.outer((X - q) @ n, n)  # noqa: E731 (projection onto the floor)
    d, _ = cKDTree(flat(above)).query(flat(top), distance_upper_bound=cfg.support_radius)
    return bool(np.isfinite(d).any())


def _mesh_base(static_views: list[LinkView], parts, meshes: dict, swept: np.ndarray,
               cfg: MeshingConfig, c2w_cv: np.ndarray | None = None) -> trimesh.Trimesh:
    """The static base: static views cropped to the swept box + ``crop_margin``, fused,
    environment planes removed (:func:`_remove_env_planes`), attached components kept
    (:func:`_attached_components`); while the kept base reaches a side of the crop box
    (``crop_grow_vertices`` within two voxels of it: the object goes on past it, like a
    fridge's back or a desk's legs), that side moves out by ``crop_margin`` and the base is meshed again (at most
    ``crop_grow_steps`` times)."""
    swept_lo, swept_hi = swept.min(0), swept.max(0)
    lo, hi = swept_lo - cfg.crop_margin, swept_hi + cfg.crop_margin
    moving_v = np.vstack([meshes[p.id].vertices for p in parts if len(meshes[p.id].vertices)])
    moving = cKDTree(moving_v)
    axes = _axis_segments(parts, meshes, cfg.axis_reach)
    vs = cfg.voxel_size
    cameras = up = None
    if c2w_cv is not None and len(c2w_cv):
        cameras = c2w_cv[:, :3, 3]
        up = -c2w_cv[:, :3, 1].mean(0)  # OpenCV cameras: y points down the image
        up = up / max(float(np.linalg.norm(up)), 1e-9)

    def attached(P):
        d, _ = moving.query(P, distance_upper_bound=cfg.attach_distance)
        if np.isfinite(d).any():
            return True
        return any(bool((_segment_distance(P, a, b) < cfg.attach_distance).any()) for a, b in axes)

    for step in range(cfg.crop_grow_steps + 1):
        m = fuse(_crop_views(static_views, lo, hi), vs, cfg.trunc_voxels * vs, cfg.depth_max, cfg.weight_threshold,
                 cfg.block_count)
        planes: list = []
        m = _remove_env_planes(m, swept_lo, swept_hi, cfg, (lo, hi), cfg.ransac_seed, planes, up, cameras)
        floor = None
        if up is not None:
            floor = _floor(planes, cameras, up)
            i = int(np.argmax(np.abs(up)))
            if floor is None and abs(up[i]) > np.cos(np.radians(35)):
                # no floor inside the crop yet: legs cut off by its bottom face are kept
                # (standing on it), so that the box grows down to the floor
                n = np.zeros(3)
                n[i] = np.sign(up[i])
                floor = (lo if up[i] > 0 else hi), n
        supports = None
        if floor is not None:
            def supports(P, K, floor=floor):
                return _supports(P, np.vstack([K, moving_v]), floor, cfg)
        m = _attached_components(m, attached, cfg, supports, moving_v)
        if len(m.faces) == 0 or step == cfg.crop_grow_steps:
            break
        Vb = np.asarray(m.vertices)
        grow_lo = np.count_nonzero(Vb <= lo + 2 * vs, axis=0) >= cfg.crop_grow_vertices
        grow_hi = np.count_nonzero(Vb >= hi - 2 * vs, axis=0) >= cfg.crop_grow_vertices
        if not (grow_lo.any() or grow_hi.any()):
            break
        log.debug("base reaches the crop box (%s, %s): growing it", grow_lo, grow_hi)
        lo, hi = lo - grow_lo * cfg.crop_margin, hi + grow_hi * cfg.crop_margin
    return m


def mesh_links(capture, parts, labels_fn: Callable[[int], np.ndarray], cfg: MeshingConfig | None = None,
               with_scene: bool = False) -> dict:
    """World-frame meshes at frame 0: ``{0: base, k: part k, 'scene': environment}``
    (the scene only ``with_scene``)."""
    cfg = cfg or MeshingConfig()
    views = capture_link_views(capture, parts, labels_fn, cfg)
    out: dict = {}
    for p in parts:
        vs = link_voxel_size(views[p.id], cfg)
        if cfg.carve:
            views[p.id], stats = carving.fill_views(views[p.id], vs)
            log.debug("part %s: carved hull %s", p.id, stats)
        m = mesh_from_views(views[p.id], cfg, voxel_size=vs, trunc=cfg.trunc_voxels * cfg.voxel_size)
        if len(m.faces) == 0:
            log.warning("part %s: no surface fused (too few observations)", p.id)
        out[p.id] = m
    frames = frame_indices(capture.num_frames, cfg.max_views)
    swept = [(p.transform(int(t))[:3, :3] @ out[p.id].vertices.T).T + p.transform(int(t))[:3, 3]
             for p in parts if len(out[p.id].vertices) for t in frames]
    if with_scene:
        out["scene"] = mesh_from_views(views[0], cfg, voxel_size=cfg.scene_voxel_size,
                                       face_budget=cfg.scene_face_budget)
    if swept:
        out[0] = simplify(_mesh_base(views[0], parts, out, np.vstack(swept), cfg, capture.c2w_cv[frames]),
                          cfg.face_budget)
    else:
        out[0] = mesh_from_views(views[0], cfg)
    return out


# --------------------------------------------------------------------------- evaluation


def observed_points(mesh: trimesh.Trimesh, capture, labels_fn, label: int, transform_fn, n: int = 20_000,
                    tol: float = 0.01, frames: np.ndarray | None = None, seed: int = 0,
                    two_sided: bool = False) -> np.ndarray:
    """Points sampled on a (ground-truth) frame-0 mesh that some frame observed: moved by
    ``transform_fn(t)`` they face the camera (unless ``two_sided``) and project inside the
    image onto a pixel of ``label`` whose depth is within ``tol`` of theirs."""
    if len(mesh.faces) == 0:
        return np.zeros((0, 3))
    pts, fid = trimesh.sample.sample_surface_even(mesh, n, seed=seed)
    pts = np.asarray(pts)
    normals = mesh.face_normals[fid]
    seen = np.zeros(len(pts), bool)
    frames = frame_indices(capture.num_frames, 60) if frames is None else frames
    c2w = capture.c2w_cv
    for t in frames:
        T = transform_fn(int(t))
        P = pts @ T[:3, :3].T + T[:3, 3]
        N = normals @ T[:3, :3].T
        uv, z = project(P, capture.K, c2w[t])
        i, j = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
        ok = (z > 0) & (i >= 0) & (j >= 0) & (i < capture.width) & (j < capture.height)
        if two_sided is False:
            ok &= np.einsum("ij,ij->i", N, c2w[t][:3, 3] - P) > 0  # front-facing
        d = capture.depth(int(t))
        lab = labels_fn(int(t))
        idx = np.flatnonzero(ok)
        hit = (lab[j[idx], i[idx]] == label) & (np.abs(d[j[idx], i[idx]] - z[idx]) < tol)
        seen[idx[hit]] = True
    return pts[seen]


def mesh_distance(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Exact unsigned distance of each point to the mesh surface (open3d raycasting)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    return scene.compute_distance(o3d.core.Tensor(np.asarray(points, np.float32))).numpy().astype(np.float64)


def chamfer(pred: trimesh.Trimesh, gt_mesh: trimesh.Trimesh, gt_observed: np.ndarray, n: int = 20_000,
            seed: int = 0) -> dict:
    """Accuracy (mean distance of points sampled on ``pred`` to the ground-truth surface),
    completeness (mean distance of the observed ground-truth points to ``pred``) and their
    mean, the Chamfer distance; metres."""
    if len(pred.faces) == 0 or len(gt_observed) == 0:
        return {"accuracy": float("inf"), "completeness": float("inf"), "chamfer": float("inf")}
    pp, _ = trimesh.sample.sample_surface_even(pred, n, seed=seed)
    acc = float(mesh_distance(gt_mesh, pp).mean())
    comp = float(mesh_distance(pred, gt_observed).mean())
    return {"accuracy": acc, "completeness": comp, "chamfer": 0.5 * (acc + comp)}


def ground_truth_link_errors(capture, parts, gt: dict, meshes: dict, n: int = 10_000,
                             tol: float = 0.01) -> dict:
    """Per link of a synthetic capture (``gt`` = its ground_truth.json): Chamfer, accuracy
    and completeness (m) of ``meshes`` (as :func:`mesh_links` returns them) against the
    true frame-0 geometry, completeness over the true surface that some frame observed
    (:func:`observed_points` with the capture's depth and label maps, ``tol``), plus the
    number of observed points and the observed share of the true surface.

    The base's reference is ``static_mesh``: the static geometry of the synthetic object
    itself -- a cabinet's carcass, a door's jamb, and what the object is built on (a
    laptop's desk with its legs, a faucet's counter, sink and column) -- and never the
    room (``scene_mesh``: floor, walls, rug, pictures, the furniture beside it, the room
    behind a door), which a base must not contain: room surfaces in the base count
    against its accuracy (their distance to the object), and object surfaces the base
    misses (a desk's legs, a fridge's back) against its completeness."""
    root = capture.root
    res = {}
    for k, m in meshes.items():
        if k == "scene":
            continue
        if k == 0:
            gtm = trimesh.load(root / gt["static_mesh"], force="mesh")
            T = lambda t: np.eye(4)  # noqa: E731
        else:
            gtm = trimesh.load(root / next(q["mesh"] for q in gt["parts"] if q["id"] == k), force="mesh")
            T = next(p for p in parts if p.id == k).transform
        obs = observed_points(gtm, capture, capture.gt_mask, k, T, n=n, tol=tol)
        r = chamfer(m, gtm, obs, n=n)
        r.update(observed=len(obs), observed_share=len(obs) / n)
        res[k] = r
    return res
