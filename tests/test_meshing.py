"""Meshing: TSDF fusion core on analytic depth views, and ground-truth meshing of the
shipped synthetic cabinet (Chamfer to the true geometry <= 1 cm per link)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from video2sim.geometry import look_at
from video2sim.meshing import (LinkView, MeshingConfig, chamfer, mesh_distance, mesh_from_views, mesh_links,
                               observed_points, simplify)

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "samples" / "cabinet"


def render_depth(mesh: trimesh.Trimesh, K: np.ndarray, c2w: np.ndarray, w: int, h: int) -> np.ndarray:
    """z-depth of ``mesh`` seen from camera ``c2w`` (OpenCV axes), 0 where nothing is hit."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)), o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    v, u = np.mgrid[0:h, 0:w] + 0.5
    dirs_c = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    dirs_w = dirs_c @ c2w[:3, :3].T
    rays = np.concatenate([np.broadcast_to(c2w[:3, 3], dirs_w.shape), dirs_w], -1).astype(np.float32)
    t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    return np.where(np.isfinite(t), t, 0).astype(np.float32)  # ray dirs have unit z: t = z-depth


def test_fusion_recovers_a_box_with_colour():
    """12 analytic views around a 40x30x20 cm box: the fused, simplified mesh lies within
    2 mm of the box on average (accuracy) and covers it within one voxel (completeness
    5 mm, edges are rounded by the TSDF), respects the face budget and keeps the colour."""
    box = trimesh.creation.box(extents=(0.4, 0.3, 0.2))
    box.apply_translation([0.1, -0.2, 0.5])
    w, h = 160, 120
    K = np.array([[120.0, 0, w / 2], [0, 120.0, h / 2], [0, 0, 1]])
    colour = np.array([200, 40, 90], np.uint8)
    views = []
    for k in range(12):
        a = 2 * np.pi * k / 12
        eye = np.array([0.1 + 1.2 * np.cos(a), -0.2 + 1.2 * np.sin(a), 0.5 + 0.6 * (-1) ** k])
        c2w = look_at(eye, [0.1, -0.2, 0.5])
        views.append(LinkView(render_depth(box, K, c2w, w, h), K, c2w, np.broadcast_to(colour, (h, w, 3)).copy()))
    cfg = MeshingConfig(voxel_size=0.005, face_budget=3000, weight_threshold=1.0)
    m = mesh_from_views(views, cfg)
    assert 0 < len(m.faces) <= 3000
    res = chamfer(m, box, trimesh.sample.sample_surface_even(box, 5000, seed=1)[0])
    assert res["accuracy"] < 0.002 and res["completeness"] < 0.005, res
    vc = np.asarray(m.visual.vertex_colors)[:, :3].astype(float)
    assert np.abs(vc - colour).max() <= 3


def test_simplify_keeps_budget_and_colour():
    s = trimesh.creation.icosphere(subdivisions=5)  # 20480 faces
    s.visual.vertex_colors = np.where(s.vertices[:, :1] > 0, [255, 0, 0, 255], [0, 0, 255, 255]).astype(np.uint8)
    out = simplify(s, 2000)
    assert 1500 <= len(out.faces) <= 2000
    assert np.abs(np.linalg.norm(out.vertices, axis=1) - 1).max() < 0.02
    red = np.asarray(out.visual.vertex_colors)[:, 0] == 255
    assert np.all(out.vertices[red, 0] > -0.05) and np.all(out.vertices[~red, 0] < 0.05)


@pytest.fixture(scope="module")
def cabinet_meshes():
    from video2sim.articulation import load_ground_truth_parts
    from video2sim.capture import load_transforms

    cap = load_transforms(SAMPLE)
    parts, gt = load_ground_truth_parts(SAMPLE)
    return cap, parts, gt, mesh_links(cap, parts, cap.gt_mask, MeshingConfig())


def test_ground_truth_meshing_chamfer(cabinet_meshes):
    """Each link of the sample cabinet (fused from sensor depth) is within 1 cm Chamfer of
    its true geometry over the observed surface; accuracy alone within 5 mm, so moving
    links are not fused with the base nor the base with the room."""
    cap, parts, gt, meshes = cabinet_meshes
    assert set(meshes) == {0} | {p.id for p in parts}
    results = {}
    for k, m in meshes.items():
        if k == 0:
            gtm = trimesh.load(SAMPLE / gt["static_mesh"], force="mesh")
            T = lambda t: np.eye(4)  # noqa: E731
        else:
            part = next(p for p in parts if p.id == k)
            gtm = trimesh.load(SAMPLE / next(q["mesh"] for q in gt["parts"] if q["id"] == k), force="mesh")
            T = part.transform
        obs = observed_points(gtm, cap, cap.gt_mask, k, T, n=10_000)
        assert len(obs) > 500
        results[k] = chamfer(m, gtm, obs, n=10_000)
    for k, r in results.items():
        assert r["chamfer"] <= 0.01 and r["accuracy"] <= 0.005, (k, r)


def test_moving_links_include_interior_and_frame0_pose(cabinet_meshes):
    """The door mesh holds its back face, seen only once the door opens (mapped back to
    frame 0), at the frame-0 pose of the true door."""
    cap, parts, gt, meshes = cabinet_meshes
    door = next(p for p in parts if p.motion_type == "R")
    gtm = trimesh.load(SAMPLE / next(q["mesh"] for q in gt["parts"] if q["id"] == door.id), force="mesh")
    m = meshes[door.id]
    d = mesh_distance(gtm, m.vertices)
    assert np.percentile(d, 99) < 0.01
    # both large faces of the thin door slab are present: normals point both ways along its thin axis
    thin = np.argmin(gtm.extents)
    n = m.face_normals[:, thin]
    area_pos, area_neg = m.area_faces[n > 0.8].sum(), m.area_faces[n < -0.8].sum()
    assert min(area_pos, area_neg) > 0.3 * max(area_pos, area_neg)


def _synth_meshes(tmp_path_factory, category: str, frames: int = 40, size=(256, 192)):
    from video2sim.articulation import load_ground_truth_parts
    from video2sim.capture import load_transforms
    from video2sim.synth import SynthOptions, synthesize

    root = synthesize(SynthOptions(category, seed=0, frames=frames, width=size[0], height=size[1], depth="sensor"),
                      tmp_path_factory.mktemp(category) / "cap", progress=False)
    cap = load_transforms(root)
    parts, gt = load_ground_truth_parts(root)
    meshes = mesh_links(cap, parts, cap.gt_mask, MeshingConfig())
    return cap, parts, gt, meshes


def test_observed_points_respect_occlusion(cabinet_meshes):
    """Completeness only counts true surface that a frame's depth shows: with the 1 cm
    depth-agreement test far fewer of the base's true points count as observed than with
    the test off (1 m: inside faces behind the closed door and drawer then pass), and
    ground_truth_link_errors reports exactly the strict set."""
    from video2sim.meshing import ground_truth_link_errors

    cap, parts, gt, meshes = cabinet_meshes
    errs = ground_truth_link_errors(cap, parts, gt, meshes, n=5000)
    base = trimesh.load(SAMPLE / gt["static_mesh"], force="mesh")
    loose = observed_points(base, cap, cap.gt_mask, 0, lambda t: np.eye(4), n=5000, tol=1.0)
    strict = observed_points(base, cap, cap.gt_mask, 0, lambda t: np.eye(4), n=5000, tol=0.01)
    assert 0 < len(strict) < 0.8 * len(loose)
    assert errs[0]["observed"] == len(strict)


def test_ground_truth_meshing_chamfer_drawer_links(tmp_path_factory):
    """Freshly synthesised six-drawer cabinet (sensor depth, 40 frames, 256x192): every
    drawer, its inside included (seen only through the opening, in slivers), is within 1 cm
    Chamfer of its true geometry and accurate to 5 mm."""
    from video2sim.meshing import ground_truth_link_errors

    cap, parts, gt, meshes = _synth_meshes(tmp_path_factory, "drawer")
    errs = ground_truth_link_errors(cap, parts, gt, meshes)
    assert set(errs) == {0} | {p.id for p in parts}
    for p in parts:
        r = errs[p.id]
        assert r["observed"] > 100, (p.id, r)
        assert r["chamfer"] <= 0.01 and r["accuracy"] <= 0.005, (p.id, r)


def test_ground_truth_meshing_liftchair_base(tmp_path_factory):
    """Lift chair (seat turns and rises on the column): the seat and the static base (star
    base + column, whose contact with the seat hides inside the seat's tube, found through
    the seat's axis) are within 1 cm Chamfer and accurate to 5 mm; the star leg seen only
    at its tip, 11 cm from the hub, is kept as it stands on the floor under the seat
    (completeness was 2.4 cm without it)."""
    from video2sim.meshing import ground_truth_link_errors

    cap, parts, gt, meshes = _synth_meshes(tmp_path_factory, "liftchair")
    errs = ground_truth_link_errors(cap, parts, gt, meshes)
    assert len(meshes[0].faces) > 1000
    for k, r in errs.items():
        assert r["chamfer"] <= 0.01 and r["accuracy"] <= 0.005, (k, r)
    # the seat's silhouette, posed by its true motion and seen past the meshed base, covers
    # its true mask (the replay check wants mean IoU >= 0.9; a seat one pixel short all
    # round, its rim without sensor depth, scored 0.82-0.92)
    import open3d as o3d

    seat = parts[0]
    ious = []
    for t in (0, 20, 39):
        scene = o3d.t.geometry.RaycastingScene()
        moved = meshes[seat.id].copy().apply_transform(seat.transform(t))
        sid = scene.add_triangles(o3d.core.Tensor(moved.vertices.astype(np.float32)),
                                  o3d.core.Tensor(moved.faces.astype(np.uint32)))
        scene.add_triangles(o3d.core.Tensor(meshes[0].vertices.astype(np.float32)),
                            o3d.core.Tensor(meshes[0].faces.astype(np.uint32)))
        v, u = np.mgrid[0:cap.height, 0:cap.width] + 0.5
        K, c2w = cap.K, cap.c2w_cv[t]
        d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1) @ c2w[:3, :3].T
        rays = np.concatenate([np.broadcast_to(c2w[:3, 3], d.shape), d], -1).astype(np.float32)
        hit = scene.cast_rays(o3d.core.Tensor(rays))["geometry_ids"].numpy() == sid
        mask = cap.gt_mask(t) == seat.id
        ious.append((hit & mask).sum() / (hit | mask).sum())
    assert min(ious) >= 0.92, ious


def test_fill_rim_gives_a_links_edge_pixels_its_depth():
    """A 1-pixel ring without depth round a square (as a depth sensor leaves it at a depth
    edge) is filled with the square's depth inside the square's mask; nothing is filled
    outside the mask, nor where the valid neighbours disagree (a depth edge inside it)."""
    from video2sim.meshing import fill_rim

    depth = np.zeros((20, 20), np.float32)
    depth[6:14, 6:14] = 1.0
    depth[6:14, 13] = 2.0  # a step inside the square
    depth[6, :] = depth[13, :] = depth[:, 6] = 0  # its rim has no depth
    depth[7:13, 12] = 0  # the pixels between the two depths neither
    mask = np.zeros((20, 20), bool)
    mask[6:14, 6:14] = True
    out = fill_rim(depth, mask, 0.04)
    assert np.allclose(out[6, 7:12], 1.0) and np.allclose(out[7:12, 6], 1.0)
    assert np.all(out[~mask] == 0)
    assert np.all(out[7:13, 12] == 0)  # valid neighbours 1.0 and 2.0 disagree
    assert np.all(out[depth > 0] == 0)  # valid pixels are left alone


@pytest.mark.parametrize("category", ["door", "faucet", "laptop"])
def test_ground_truth_meshing_base(tmp_path_factory, category):
    """The static base against the object's true static geometry (sensor depth, 40 frames,
    256x192): within 1 cm Chamfer and accurate to 5 mm, as are the moving links. The door:
    its jamb without the wall it stands in, the floor under the swing or the room behind
    (accuracy was 8 cm with them); the faucet: the counter, sink and column it stands on,
    a finite plane wider than the lever that is not the room's (completeness was 21 cm
    without it); the laptop: its desk, legs included (seen only below the desk's shadow,
    kept as they stand on the floor under it; completeness was 21 cm without the desk,
    4 cm without the legs)."""
    from video2sim.meshing import ground_truth_link_errors

    cap, parts, gt, meshes = _synth_meshes(tmp_path_factory, category)
    errs = ground_truth_link_errors(cap, parts, gt, meshes)
    assert set(errs) == {0} | {p.id for p in parts}
    for k, r in errs.items():
        assert r["observed"] > 200, (k, r)
        assert r["chamfer"] <= 0.01 and r["accuracy"] <= 0.005, (k, r)


def test_fusion_reaches_a_small_parts_rims():
    """A 20x20 cm plate 1 m in front of one camera (1 cm pixels), fused at 1 mm voxels,
    reaches its true edges within 1.5 voxels on every side; open3d's own block allocation
    (every 4th pixel) left it 12 mm short all round."""
    from video2sim.meshing import fuse

    K = np.array([[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]])
    d = np.zeros((48, 64), np.float32)
    d[14:34, 22:42] = 1.0  # pixels 22..41 cover x in [-0.1, 0.1) at 1 m
    m = fuse([LinkView(d, K, np.eye(4))], 0.001, 0.004, 5.0, 0.5)
    assert np.abs(m.bounds[:, :2] - [[-0.1, -0.1], [0.1, 0.1]]).max() <= 0.0015, m.bounds


def test_link_voxel_size_follows_the_pixel_width():
    """A link 0.6 m from a camera with fx = 200 (3 mm pixels) is fused at 3 mm voxels; one at
    2 m keeps voxel_size (5 mm); one at 0.2 m stops at min_voxel_size (2 mm)."""
    from video2sim.meshing import link_voxel_size

    K = np.array([[200.0, 0, 32], [0, 200.0, 24], [0, 0, 1]])
    cfg = MeshingConfig()
    for z, want in ((0.6, 0.003), (2.0, cfg.voxel_size), (0.2, cfg.min_voxel_size)):
        d = np.zeros((48, 64), np.float32)
        d[10:20, 10:20] = z
        assert link_voxel_size([LinkView(d, K, np.eye(4))], cfg) == pytest.approx(want, abs=1e-9)


class _StubCapture:
    """One frame of a capture: a depth map, labels and a camera at the origin."""

    def __init__(self, depth: np.ndarray):
        self._d = depth
        self.K = np.array([[100.0, 0, depth.shape[1] / 2], [0, 100.0, depth.shape[0] / 2], [0, 0, 1]])
        self.c2w_gl = np.eye(4)[None]
        self.c2w_cv = np.eye(4)[None]
        self.num_frames = 1
        self.root = Path(".")

    def depth(self, i):
        return self._d.copy()

    def image(self, i):
        return np.zeros(self._d.shape + (3,), np.uint8)


def test_eroded_ring_keeps_depth_that_continues_the_link():
    """A 5-pixel-wide bar (label 0) lying against a neighbour at the same depth (label 2,
    a contact border without a depth edge): eroding the label drops the bar's outer ring,
    but the ring pixels whose depth is within rim_keep_tol of their inner neighbours' keep
    their true depth (1.000 m, exact); a ring pixel 3 cm off (a mixed pixel) stays dropped,
    and with rim_keep_tol = 0 the whole ring beside the neighbour is lost."""
    from video2sim.meshing import capture_link_views

    depth = np.full((30, 40), 1.0, np.float32)
    lab = np.full((30, 40), 2, np.int32)
    lab[10:20, 10:15] = 0
    depth[12, 10] = 1.03  # a mixed pixel on the bar's left edge (< the 4 % flying-pixel jump)
    cap = _StubCapture(depth)
    ring = (lab == 0) & ~np.pad(np.ones((8, 3), bool), ((11, 11), (11, 26)))
    out = capture_link_views(cap, [], lambda t: lab, MeshingConfig())[0][0].depth
    kept = ring.copy()
    kept[12, 10] = False
    assert np.all(out[kept] == 1.0), out[10:20, 10:15]
    assert out[12, 10] == 0
    plain = capture_link_views(cap, [], lambda t: lab, MeshingConfig(rim_keep_tol=0.0))[0][0].depth
    assert np.all(plain[ring] == 0) and np.all(plain[(lab == 0) & ~ring] == 1.0)
