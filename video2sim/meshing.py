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
meshes in open3d 0.20), extract, keep the relevant connected components, simplify to a
face budget (fast-simplification) and keep vertex colour. The static base is cropped to
a box around the moving parts' swept volume (``crop_margin``), environment planes
(floor, walls: planes overhanging the swept box on both sides) are removed, and only components attached
to the moving parts (near them, or near a rotating part's axis) are kept. ``with_scene`` also fuses the whole static scene coarsely.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable, Iterable

import numpy as np
import trimesh
from scipy import ndimage
from scipy.spatial import cKDTree

from video2sim.geometry import backproject, project

log = logging.getLogger(__name__)


@dataclass
class MeshingConfig:
    voxel_size: float = 0.005  # m, moving links and base
    trunc_voxels: float = 4.0  # TSDF truncation in voxels
    depth_max: float = 5.0  # m, farther pixels are ignored
    max_views: int = 60  # frames used (evenly subsampled)
    mask_erode_px: int = 1  # drop mixed pixels on label borders
    edge_threshold: float = 0.04  # relative depth jump that marks a flying pixel
    weight_threshold: float = 1.5  # min fused observations for a surface voxel
    face_budget: int = 20_000  # per link after simplification
    min_component_fraction: float = 0.05  # keep components >= this share of the largest's area ...
    solid_component_area: float = 5e-5  # m^2: ... or at least this large (a drawer's inside seen through a gap)
    speck_area: float = 2e-5  # m^2: components smaller than this are never kept
    crop_margin: float = 0.6  # m around the moving parts' swept box, for the base
    attach_distance: float = 0.06  # m: base components this close to a moving part are kept ...
    axis_reach: float = 0.15  # m: ... or this close to a rotating part's axis within reach of its ends
    env_overhang: float = 0.1  # m: a plane sticking out this far both sides of the swept box ...
    env_touch: float = 0.05  # m: ... and reaching this close to the crop box's boundary is environment
    env_slab: float = 0.015  # m: faces parallel to an environment plane within this are on it
    min_plane_fraction: float = 0.03  # planes with fewer inliers (share of vertices) are ignored
    max_env_planes: int = 6
    plane_distance_voxels: float = 1.0  # RANSAC inlier distance
    min_env_region_faces: int = 50  # smaller regions on an environment plane are dropped too
    scene_voxel_size: float = 0.02
    scene_face_budget: int = 60_000
    block_count: int = 40_000


@dataclass
class LinkView:
    depth: np.ndarray  # [H, W] float32 metres; 0 = not this link / invalid
    K: np.ndarray  # [3, 3]
    c2w_cv: np.ndarray  # [4, 4] camera pose relative to the link's frame-0 pose
    color: np.ndarray | None = None  # [H, W, 3] uint8


# --------------------------------------------------------------------------- fusion core


def fuse(views: Iterable[LinkView], voxel_size: float, trunc: float, depth_max: float,
         weight_threshold: float, block_count: int = 40_000) -> trimesh.Trimesh:
    """TSDF-fuse the views and extract a triangle mesh (vertex colours when given)."""
    import open3d as o3d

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
        try:
            blocks = vbg.compute_unique_block_coordinates(depth, K, ext, 1.0, depth_max,
                                                          trunc_voxel_multiplier=trunc / voxel_size)
        except RuntimeError as exc:  # open3d aborts on a view whose pixels touch no block
            if "No block is touched" not in str(exc):
                raise
            continue
        vbg.integrate(blocks, depth, color, K, K, ext, 1.0, depth_max, trunc_voxel_multiplier=trunc / voxel_size)
        n += 1
    if n == 0:
        return trimesh.Trimesh()
    m = vbg.extract_triangle_mesh(weight_threshold=weight_threshold).to_legacy()
    V, F = np.asarray(m.vertices), np.asarray(m.triangles)
    if len(F) == 0:
        return trimesh.Trimesh()
    C = (np.clip(np.asarray(m.vertex_colors), 0, 1) * 255).astype(np.uint8) if m.has_vertex_colors() else None
    return trimesh.Trimesh(V, F, vertex_colors=C, process=False)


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
                    voxel_size: float | None = None, face_budget: int | None = None) -> trimesh.Trimesh:
    """One link: fuse -> extract -> relevant components -> simplify (colour kept)."""
    cfg = cfg or MeshingConfig()
    vs = voxel_size or cfg.voxel_size
    m = fuse(views, vs, cfg.trunc_voxels * vs, cfg.depth_max, cfg.weight_threshold, cfg.block_count)
    m = keep_components(m, cfg.min_component_fraction, keep, cfg.solid_component_area, cfg.speck_area)
    return simplify(m, face_budget or cfg.face_budget)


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
            mask = lab == k
            if cfg.mask_erode_px:
                mask = ndimage.binary_erosion(mask, st, iterations=cfg.mask_erode_px)
            if not mask.any():
                continue
            pose = c2w[t]
            if k:
                part = next(p for p in parts if p.id == k)
                pose = np.linalg.inv(part.transform(int(t))) @ pose
            views[k].append(LinkView(np.where(mask, depth, 0).astype(np.float32), capture.K, pose, img))
    return views


def _crop_views(views: list[LinkView], lo: np.ndarray, hi: np.ndarray) -> list[LinkView]:
    out = []
    for v in views:
        P = backproject(v.depth, v.K, v.c2w_cv)
        inside = np.all((P >= lo) & (P <= hi), axis=-1) & (v.depth > 0)
        out.append(LinkView(np.where(inside, v.depth, 0).astype(np.float32), v.K, v.c2w_cv, v.color))
    return out


def _fit_plane(V: np.ndarray, N: np.ndarray, candidate: np.ndarray, thr: float, rng, iterations: int = 300):
    """Deterministic normal-guided RANSAC: the plane (point, normal) through a vertex
    along its normal with most inliers (distance < thr/2 and normal within ~25 deg), then
    least-squares refits on ever tighter bands (thr, thr/2, thr/4) so that the plane
    settles on one of two close parallel layers (a rug 9 mm above the floor) instead of
    tilting across both; returns the inlier mask (over all vertices, distance < thr)."""
    idx = np.flatnonzero(candidate)
    sample = idx if len(idx) <= 20_000 else rng.choice(idx, 20_000, replace=False)

    def band(q, n, t, pts=V, nrm=N):
        return (np.abs((pts - q) @ n) < t) & (np.abs(nrm @ n) > 0.9)

    best, best_count = None, 0
    for i in rng.choice(sample, min(iterations, len(sample)), replace=False):
        count = np.count_nonzero(band(V[i], N[i], 0.5 * thr, V[sample], N[sample]))
        if count > best_count:
            best, best_count = (V[i], N[i]), count
    if best is None:
        return np.zeros(len(V), bool)
    q, n = best
    for t in (thr, 0.5 * thr, 0.25 * thr):
        inl = candidate & band(q, n, t)
        if inl.sum() < 3:
            break
        q = V[inl].mean(0)
        n = np.linalg.svd(V[inl] - q, full_matrices=False)[2][-1]
    return candidate & band(q, n, thr)


def _is_env(P: np.ndarray, swept_lo, swept_hi, crop, cfg: MeshingConfig) -> bool:
    over = np.minimum(swept_lo - P.min(0), P.max(0) - swept_hi)
    if np.max(over) < cfg.env_overhang:
        return False
    if crop is None:
        return True
    gap = np.minimum(P.min(0) - crop[0], crop[1] - P.max(0))
    return bool(np.min(gap) <= cfg.env_touch)


def _remove_env_planes(mesh: trimesh.Trimesh, swept_lo, swept_hi, cfg: MeshingConfig,
                       crop: tuple[np.ndarray, np.ndarray] | None = None) -> trimesh.Trimesh:
    """Drop faces on environment planes: large planes (floor, walls) whose inliers stick
    out of the moving parts' swept box by ``env_overhang`` on both sides of some axis and,
    given the ``crop`` box, run on to its boundary (within ``env_touch``) on some side:
    the room continues past the crop, a desk under a laptop or a counter round a faucet
    (wider than the moving part, but finite) does not. The object's own faces (a
    cabinet's sides, top, front) stay inside the swept box."""
    V = np.asarray(mesh.vertices)
    if len(V) < 100:
        return mesh
    N = np.asarray(mesh.vertex_normals)
    rng = np.random.default_rng(0)
    candidate = np.ones(len(V), bool)  # not yet explained by a plane
    env = np.zeros(len(V), bool)
    thr = cfg.plane_distance_voxels * cfg.voxel_size
    for _ in range(cfg.max_env_planes):
        if candidate.sum() < max(100, cfg.min_plane_fraction * len(V)):
            break
        inl = _fit_plane(V, N, candidate, thr, rng)
        if inl.sum() < cfg.min_plane_fraction * len(V):
            break
        P = V[inl]
        if _is_env(P, swept_lo, swept_hi, crop, cfg):
            # the slab round an environment plane is environment too: a second layer a few
            # mm off it (a rug on the floor) would otherwise be left as a remnant smaller
            # than min_plane_fraction, or tilt the fit across both layers
            q = P.mean(0)
            n = np.linalg.svd(P - q, full_matrices=False)[2][-1]
            inl = inl | (candidate & (np.abs((V - q) @ n) < cfg.env_slab) & (np.abs(N @ n) > 0.9))
            env |= inl
        candidate &= ~inl
    if not env.any():
        return mesh
    # remove the connected regions of environment-plane faces that overhang themselves
    # (a cabinet's inner bottom, 2 cm above the floor plane, is a separate region)
    faces = np.flatnonzero(np.all(env[mesh.faces], axis=1))
    sub = mesh.submesh([faces], append=True, only_watertight=False)
    labels = trimesh.graph.connected_component_labels(sub.face_adjacency, node_count=len(sub.faces))
    drop = np.zeros(len(mesh.faces), bool)
    for c in np.unique(labels):
        fc = faces[labels == c]
        P = V[np.unique(mesh.faces[fc])]
        if _is_env(P, swept_lo, swept_hi, crop, cfg) or len(fc) < cfg.min_env_region_faces:
            drop[fc] = True
    return _submesh(mesh, ~drop)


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


def mesh_links(capture, parts, labels_fn: Callable[[int], np.ndarray], cfg: MeshingConfig | None = None,
               with_scene: bool = False) -> dict:
    """World-frame meshes at frame 0: ``{0: base, k: part k, 'scene': environment}``
    (the scene only ``with_scene``)."""
    cfg = cfg or MeshingConfig()
    views = capture_link_views(capture, parts, labels_fn, cfg)
    out: dict = {}
    for p in parts:
        m = mesh_from_views(views[p.id], cfg)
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
        allp = np.vstack(swept)
        lo, hi = allp.min(0) - cfg.crop_margin, allp.max(0) + cfg.crop_margin
        moving = cKDTree(np.vstack([out[p.id].vertices for p in parts if len(out[p.id].vertices)]))
        axes = _axis_segments(parts, out, cfg.axis_reach)
        vs = cfg.voxel_size
        m = fuse(_crop_views(views[0], lo, hi), vs, cfg.trunc_voxels * vs, cfg.depth_max, cfg.weight_threshold,
                 cfg.block_count)
        m = _remove_env_planes(m, allp.min(0), allp.max(0), cfg)

        def attached(comp):
            d, _ = moving.query(comp.vertices, distance_upper_bound=cfg.attach_distance)
            if np.isfinite(d).any():
                return True
            return any(bool((_segment_distance(comp.vertices, a, b) < cfg.attach_distance).any()) for a, b in axes)

        m = keep_components(m, cfg.min_component_fraction, attached, cfg.solid_component_area, cfg.speck_area)
        out[0] = simplify(m, cfg.face_budget)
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
    number of observed points and the observed share of the true surface."""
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
