"""Silhouette carving (video2sim/carving.py): a thin door-like slab in front of a wall,
seen by a sensor that drops the depth of grazing surfaces; the carved hull gives those
mask pixels their true depth, and the fused link then covers its silhouettes."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from test_meshing import render_depth
from video2sim import carving
from video2sim.geometry import backproject, look_at
from video2sim.meshing import LinkView, MeshingConfig, mesh_distance, mesh_from_views
from video2sim.synth.degrade import sensor_depth

W, H = 128, 96
K = np.array([[110.0, 0, W / 2], [0, 110.0, H / 2], [0, 0, 1]])


@pytest.fixture(scope="module")
def slab_views():
    """[views], [true slab depth per view], the slab: a 60x4x90 cm slab at the origin, a wall 0.5 m
    behind it, 24 cameras on an arc from -85 to +85 degrees at 2.2 m (the end ones see the
    slab nearly edge-on)."""
    slab = trimesh.creation.box(extents=(0.6, 0.04, 0.9))
    wall = trimesh.creation.box(extents=(4.0, 0.05, 3.0))
    wall.apply_translation([0, 0.5, 0])
    scene = trimesh.util.concatenate([slab, wall])
    rng = np.random.default_rng(0)
    views, truth = [], []
    for a in np.radians(np.linspace(-85, 85, 24)):
        eye = np.array([2.2 * np.sin(a), -2.2 * np.cos(a), 0.3])
        c2w = look_at(eye, [0, 0, 0])
        z_all = render_depth(scene, K, c2w, W, H)
        z_slab = render_depth(slab, K, c2w, W, H)
        mask = (z_slab > 0) & (np.abs(z_slab - z_all) < 1e-4)
        d = sensor_depth(z_all, rng)  # noise + dropped depth edges
        views.append(LinkView(np.where(mask, d, 0).astype(np.float32), K, c2w, None, mask, d))
        truth.append(z_slab)
    return views, truth, slab


def _silhouette_iou(mesh: trimesh.Trimesh, views) -> np.ndarray:
    out = []
    for v in views:
        r = render_depth(mesh, v.K, v.c2w_cv, W, H) > 0
        out.append((r & v.mask).sum() / max((r | v.mask).sum(), 1))
    return np.array(out)


def test_carving_fills_the_unmeasured_pixels_with_their_depth(slab_views):
    """The sensor drops >= 15 % of the slab's mask pixels (its 4 cm edges, the faces near
    edge-on); >= 85 % of them get a depth, and >= 90 % of those points lie within 1.5 cm
    of the slab's surface (a distance, not a depth error: along a grazing ray a voxel's
    offset from the surface is a much longer depth error); measured pixels keep their
    depth."""
    views, truth, slab = slab_views
    missing = sum(int((v.mask & (v.depth <= 0)).sum()) for v in views)
    total = sum(int(v.mask.sum()) for v in views)
    assert missing >= 0.15 * total, (missing, total)
    filled, stats = carving.fill_views(views, 0.01)
    assert stats["filled_px"] >= 0.85 * missing, (stats, missing)
    errs = []
    for v, f, z in zip(views, filled, truth):
        new = v.mask & (v.depth <= 0) & (f.depth > 0)
        errs.append(mesh_distance(slab, backproject(f.depth, v.K, v.c2w_cv)[new]))
        kept = v.depth > 0
        np.testing.assert_array_equal(f.depth[kept], v.depth[kept])
    errs = np.concatenate(errs)
    assert np.mean(errs < 0.015) >= 0.9, np.percentile(errs, [50, 90, 99])


def test_carved_link_covers_its_silhouettes(slab_views):
    """Fused from the measured depth alone, the slab misses its edge-on silhouettes; with
    the carved depth, mean silhouette IoU over the views >= 0.92 and the worst view's
    >= 0.8, each better than without carving by at least 0.03 / 0.15."""
    views, _, _ = slab_views
    cfg = MeshingConfig(voxel_size=0.01, trunc_voxels=3.0)
    plain = _silhouette_iou(mesh_from_views(views, cfg), views)
    filled, _ = carving.fill_views(views, cfg.voxel_size)
    carved = _silhouette_iou(mesh_from_views(filled, cfg), views)
    assert carved.mean() >= 0.92 and carved.min() >= 0.8, (carved.round(3), plain.round(3))
    assert carved.mean() >= plain.mean() + 0.03 and carved.min() >= plain.min() + 0.15, (carved, plain)


def test_spread_order_visits_every_view_once():
    for n in (1, 2, 7, 60):
        order = carving._spread(n)
        assert sorted(order.tolist()) == list(range(n))
    assert carving._spread(8).tolist()[:3] == [0, 4, 2]


@pytest.fixture(scope="module")
def lever_views():
    """[views]: a faucet-lever-like part (a 1.8x11x1.4 cm bar on a hub 3.2 cm across and
    1.6 cm tall) on a post, seen at 0.6 m with 3.3 mm pixels by 20 cameras on a 140 degree
    arc in front of it (the hub's back is never seen), sensor depth."""
    w, h = 128, 96
    k = np.array([[180.0, 0, w / 2], [0, 180.0, h / 2], [0, 0, 1]])
    bar = trimesh.creation.box(extents=(0.018, 0.11, 0.014))
    bar.apply_translation([0, -0.05, 0])
    lever = trimesh.util.concatenate([bar, trimesh.creation.cylinder(radius=0.016, height=0.016)])
    post = trimesh.creation.box(extents=(0.03, 0.03, 0.3))
    post.apply_translation([0, 0, -0.158])
    scene = trimesh.util.concatenate([lever, post])
    rng = np.random.default_rng(0)
    views = []
    for a in np.radians(np.linspace(-70, 70, 20)):
        c2w = look_at(np.array([0.6 * np.sin(a), -0.48 * np.cos(a), 0.35]), [0, -0.03, 0])
        z_all = render_depth(scene, k, c2w, w, h)
        z_lever = render_depth(lever, k, c2w, w, h)
        mask = (z_lever > 0) & (np.abs(z_lever - z_all) < 1e-4)
        d = sensor_depth(z_all, rng)
        views.append(LinkView(np.where(mask, d, 0).astype(np.float32), k, c2w, None, mask, d))
    return views


def test_silhouette_free_space_fills_out_a_small_parts_silhouettes(lever_views):
    """Fused (3 mm voxels, carved) from the masked depth alone, the lever stops short of its
    rims where its sides were never measured (mean silhouette IoU 0.80, worst view 0.59);
    with the silhouettes' free space fused too the mean is >= 0.83 and the worst view
    >= 0.75 (measured 0.847, 0.789), better by >= 0.03 and >= 0.15."""
    w, h = 128, 96
    filled, _ = carving.fill_views(lever_views, 0.003)
    iou = {}
    for fs in (False, True):
        m = mesh_from_views(filled, MeshingConfig(voxel_size=0.003, free_space=fs), trunc=0.02)
        r = [render_depth(m, v.K, v.c2w_cv, w, h) > 0 for v in lever_views]
        iou[fs] = np.array([(a & v.mask).sum() / (a | v.mask).sum() for a, v in zip(r, lever_views)])
    assert iou[True].mean() >= 0.83 and iou[True].min() >= 0.75, (iou[True].round(3), iou[False].round(3))
    assert iou[True].mean() >= iou[False].mean() + 0.03 and iou[True].min() >= iou[False].min() + 0.15, iou


def test_one_view_that_missed_the_link_does_not_carve_it(lever_views):
    """A label map that missed the link in one frame but a pixel (a lid seen edge-on) is a
    silhouette that puts nearly every voxel outside the link. Taken alone as free space it
    carves the lever away (mean silhouette IoU over the other views under 0.5); with
    free_space_min_views 2 (the default) that one view lowers the mean by under 0.02."""
    from dataclasses import replace

    w, h = 128, 96
    bad = list(lever_views)
    one = np.zeros_like(bad[10].mask)  # the label kept 1 pixel of the link, as laptop_mono_s1's frame 16 did
    ys, xs = np.nonzero(bad[10].mask)
    one[ys[0], xs[0]] = True
    wall = np.full_like(bad[10].depth, 1.5)  # a wall 1.5 m away behind the lever in that view
    bad[10] = replace(bad[10], depth=np.zeros_like(bad[10].depth), mask=one, scene_depth=wall)
    others = [v for i, v in enumerate(lever_views) if i != 10]

    def mean_iou(views, min_views):
        filled, _ = carving.fill_views(views, 0.003)
        m = mesh_from_views(filled, MeshingConfig(voxel_size=0.003, free_space_min_views=min_views), trunc=0.02)
        r = [render_depth(m, v.K, v.c2w_cv, w, h) > 0 for v in others]
        return float(np.mean([(a & v.mask).sum() / max((a | v.mask).sum(), 1) for a, v in zip(r, others)]))

    good, bad2, bad1 = mean_iou(lever_views, 2), mean_iou(bad, 2), mean_iou(bad, 1)
    assert good >= 0.83, good
    assert bad2 >= good - 0.02, (good, bad2)
    assert bad1 < 0.5, (good, bad1)
