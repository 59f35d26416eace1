"""The synthetic captures are geometrically exact: depth, poses, masks and joints agree."""

import json

import numpy as np
import pytest
import trimesh

from video2sim.capture import load_transforms
from video2sim.geometry import backproject, project, screw_transform

SMALL = dict(frames=24, width=128, height=96, depth="exact")


def _world_points(cap, i):
    return backproject(cap.depth(i), cap.K, cap.c2w_cv[i])


def _sample(cap, t, uv):
    """Depth of frame t at continuous pixel coordinates uv [N, 2], bilinear in inverse depth
    (exact on planes); NaN outside the image or next to invalid pixels. Also the label of the
    pixel containing uv."""
    d = cap.depth(t)
    x, y = uv[:, 0] - 0.5, uv[:, 1] - 0.5  # pixel-centre grid
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    ok = (x0 >= 0) & (y0 >= 0) & (x0 + 1 < cap.width) & (y0 + 1 < cap.height)
    out = np.full(len(uv), np.nan)
    lab = np.full(len(uv), -1)
    x0, y0, fx, fy = x0[ok], y0[ok], (x - np.floor(x))[ok], (y - np.floor(y))[ok]
    nb = [d[y0, x0], d[y0, x0 + 1], d[y0 + 1, x0], d[y0 + 1, x0 + 1]]
    valid = np.all([n > 0 for n in nb], axis=0)
    inv = [1.0 / np.where(n > 0, n, 1.0) for n in nb]
    w = [(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy]
    z = 1.0 / sum(wi * ii for wi, ii in zip(w, inv))
    out[np.flatnonzero(ok)[valid]] = z[valid]
    px = np.floor(uv[ok]).astype(int)
    lab[ok] = cap.gt_mask(t)[np.clip(px[:, 1], 0, cap.height - 1), np.clip(px[:, 0], 0, cap.width - 1)]
    return out, lab


def _floor_errors(cap, K, frames):
    """|z| of static points near the floor plane z = 0. The rug (top at 8 mm) and the plinth
    (>= 15 mm) are excluded by the 3.5 mm window, so a depth or intrinsics error of 1-3 mm
    still shows as a shifted cluster."""
    errs = []
    for i in frames:
        d = cap.depth(i)
        pts = backproject(d, K, cap.c2w_cv[i])
        floor = (d > 0) & (np.abs(pts[..., 2]) < 0.0035) & (cap.gt_mask(i) == 0)
        errs.append(np.abs(pts[..., 2][floor]))
    return np.concatenate(errs)


def test_depth_backprojects_onto_the_floor_plane(synth_capture):
    """Pixels that see the floor (z = 0) back-project to it within 1 mm (depth is mm-quantised)."""
    cap = load_transforms(synth_capture("cabinet", **SMALL))
    errs = _floor_errors(cap, cap.K, (0, 12, 23))
    assert errs.size > 1500
    assert np.percentile(errs, 99) < 1e-3, np.percentile(errs, 99)
    # the check can fail: a one-pixel principal-point error already breaks it
    K = cap.K.copy()
    K[1, 2] += 1.0
    shifted = _floor_errors(cap, K, (0, 12, 23))
    assert shifted.size < 0.5 * errs.size or np.percentile(shifted, 99) > 1e-3


def test_depth_matches_ground_truth_meshes(synth_capture):
    """Back-projected depth lies on the true geometry (scene + object meshes), <= 1 mm."""
    root = synth_capture("drawer", **SMALL)
    cap = load_transforms(root)
    gt = cap.ground_truth
    meshes = [trimesh.load(root / gt["scene_mesh"]), trimesh.load(root / gt["static_mesh"])]
    meshes += [trimesh.load(root / p["mesh"]) for p in gt["parts"]]
    mesh = trimesh.util.concatenate(meshes)
    d = cap.depth(0)
    pts = _world_points(cap, 0)[d > 0]
    sel = np.random.default_rng(0).choice(len(pts), 1500, replace=False)
    _, dist, _ = trimesh.proximity.closest_point(mesh, pts[sel])
    assert np.percentile(dist, 99) < 1e-3, np.percentile(dist, 99)


def test_static_points_reproject_consistently_across_frames(synth_capture):
    """A static world point seen at frame 0 projects, through transforms.json, onto a pixel of
    frame t whose depth agrees (where visible)."""
    cap = load_transforms(synth_capture("fridge", **SMALL))
    d0, lab0 = cap.depth(0), cap.gt_mask(0)
    pts = _world_points(cap, 0)[(d0 > 0) & (lab0 == 0)]
    for t in (5, 15, 23):
        uv, z = project(pts, cap.K, cap.c2w_cv[t])
        zt, _ = _sample(cap, t, uv)
        seen = np.isfinite(zt) & (zt > z * (1 - 0.01))  # not occluded by an opening door
        rel = np.abs(zt[seen] - z[seen]) / z[seen]
        assert seen.sum() > 2000
        # mixed pixels on silhouettes disagree; the bulk agrees to 0.2 % (median far below)
        assert np.mean(rel < 2e-3) > 0.9, (t, np.mean(rel < 2e-3))
        assert np.median(rel) < 5e-4
        # wrong poses break it: frame t's points seen through frame t-3's pose
        uv, z = project(pts, cap.K, cap.c2w_cv[t - 3])
        zt, _ = _sample(cap, t, uv)
        seen = np.isfinite(zt) & (zt > z * (1 - 0.01))
        assert np.mean(np.abs(zt[seen] - z[seen]) / z[seen] < 2e-3) < 0.8


@pytest.mark.parametrize("category", ["cabinet", "liftchair"])
def test_gt_masks_move_with_gt_joints(synth_capture, category):
    """Points of part k at frame 0, moved by the GT screw transform, land on part k at frame t."""
    cap = load_transforms(synth_capture(category, **SMALL))
    gt = cap.ground_truth
    d0, lab0 = cap.depth(0), cap.gt_mask(0)
    pts0 = _world_points(cap, 0)
    for p in gt["parts"]:
        k = p["id"]
        P = pts0[(lab0 == k) & (d0 > 0)]
        assert len(P) > 50
        moved_any, checked = False, 0
        for t in (4, 8, 12, 16, 20, 23):
            T = screw_transform(p["axis_direction"], p["axis_point"], p["rotation"][t], p["translation"][t])
            for transform, expect_good in ((T, True), (np.eye(4), False)):
                Q = P @ transform[:3, :3].T + transform[:3, 3]
                uv, z = project(Q, cap.K, cap.c2w_cv[t])
                zt, lab = _sample(cap, t, uv)
                vis = np.isfinite(zt) & (np.abs(zt - z) < 0.01 * z)  # seen, not occluded
                hit = lab[vis] == k
                if expect_good:
                    if vis.sum() >= 100:  # skip views where the part is seen edge-on
                        checked += 1
                        assert hit.mean() > 0.97, (k, t, vis.sum(), hit.mean())
                else:
                    moved = np.linalg.norm(T[:3, :3] @ P.mean(0) + T[:3, 3] - P.mean(0)) > 0.05
                    if moved:  # ignoring the motion must break the agreement
                        moved_any = True
                        assert hit.size < 0.3 * len(P) or hit.mean() < 0.9
        assert moved_any and checked >= 2, (k, checked)  # a door turned away hides its front face


def test_helical_and_cylindrical_ground_truth(synth_capture):
    heli = load_transforms(synth_capture("liftchair", **SMALL)).ground_truth["parts"][0]
    cyl = load_transforms(synth_capture("swivel", **SMALL)).ground_truth["parts"][0]
    assert heli["motion_type"] == cyl["motion_type"] == "RT"
    r, a = np.array(heli["rotation"]), np.array(heli["translation"])
    assert heli["pitch"] > 0 and np.max(np.abs(a - heli["pitch"] * r)) < 1e-9
    assert r[-1] > np.radians(30)
    assert cyl["pitch"] is None
    r, a = np.array(cyl["rotation"]), np.array(cyl["translation"])
    half = len(r) // 3
    assert r[half] > 0.3 * r[-1] and a[half] < 0.05 * a[-1]  # turns first, rises later: not coupled


def test_pose_noise_model(synth_capture):
    noisy = load_transforms(synth_capture("laptop", **SMALL, pose_noise=True))
    true_gl = np.array(noisy.ground_truth["camera_to_world_true"])
    written = noisy.c2w_gl
    assert np.allclose(written[0], true_gl[0])
    dR = np.einsum("nij,nkj->nik", written[:, :3, :3], true_gl[:, :3, :3])
    ang = np.degrees(np.arccos(np.clip((np.trace(dR, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    dt = np.linalg.norm(written[:, :3, 3] - true_gl[:, :3, 3], axis=1)
    assert ang.max() <= 0.5 + 1e-6 and dt.max() <= 0.01 + 1e-9
    assert ang[1:].mean() > 0.02 and dt[1:].mean() > 5e-4


def test_synth_is_deterministic(tmp_path):
    from video2sim.synth import SynthOptions, synthesize

    opts = SynthOptions("faucet", seed=3, frames=4, width=64, height=48, depth="mono")
    a = synthesize(opts, tmp_path / "a", progress=False)
    b = synthesize(opts, tmp_path / "b", progress=False)
    c = synthesize(SynthOptions("faucet", seed=4, frames=4, width=64, height=48, depth="mono"), tmp_path / "c", progress=False)
    for rel in ("images/00003.png", "depth/00003.png", "masks/00003.png", "transforms.json", "ground_truth.json"):
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel
    assert (a / "images/00000.png").read_bytes() != (c / "images/00000.png").read_bytes()
    assert json.loads((a / "ground_truth.json").read_text())["parts"][0]["id"] == 1


@pytest.mark.parametrize("category", ["fridge", "door", "cupboard", "faucet", "laptop", "drawer", "flatdoor",
                                      "liftchair", "swivel", "cabinet"])
def test_every_category_renders_its_parts(tmp_path, category):
    from video2sim.synth import SynthOptions, synthesize

    expected = {"fridge": 3, "cupboard": 4, "drawer": 6, "cabinet": 2}.get(category, 1)
    root = synthesize(SynthOptions(category, frames=6, width=128, height=96, depth="sensor"), tmp_path / category,
                      progress=False)
    cap = load_transforms(root)
    gt = cap.ground_truth
    assert len(gt["parts"]) == expected
    lab = cap.gt_mask(0)
    for p in gt["parts"]:
        assert (lab == p["id"]).sum() >= 10, (category, p["name"])  # every part is visible at frame 0
        assert abs(np.linalg.norm(p["axis_direction"]) - 1) < 1e-9
        assert len(p["rotation"]) == len(p["translation"]) == 6
    d = cap.depth(0)
    assert 0.2 < np.median(d[d > 0]) < 6.0
