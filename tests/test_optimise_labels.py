"""Label maps rendered from the scene (video2sim.optimise.labels) on a tiny synthetic cabinet
(hinged door + drawer): the scene is built from the ground-truth frame-0 masks at half
resolution without training, posed with the true motions, and labelled at the capture
resolution; the fallback labels given in are deliberately wrong."""

from __future__ import annotations

import numpy as np
import torch

from video2sim.capture import load_transforms
from video2sim.optimise import preset
from video2sim.optimise.gaussians import init_scene, load_frames
from video2sim.optimise.labels import capture_labels, labels_from_render, pose_scene
from video2sim.optimise.testing import gt_state

TINY = {"frames": 16, "width": 128, "height": 96, "depth": "exact"}


def _iou(pred, gt, k):
    inter = sum(int(((p == k) & (g == k)).sum()) for p, g in zip(pred, gt))
    union = sum(int(((p == k) | (g == k)).sum()) for p, g in zip(pred, gt))
    return inter / union, [((p == k) & (g == k)).sum() / max(1, ((p == k) | (g == k)).sum()) for p, g in zip(pred, gt)]


def test_rendered_labels_match_ground_truth_despite_wrong_fallback(synth_capture):
    """Every frame's labels vs the true masks: IoU >= 0.9 per part over the sequence and
    >= 0.75 in every frame (the scene has half-resolution surfels and frame-0 geometry only,
    so part borders are off by a pixel or so), although the fallback maps drop the door
    after frame 0 and label a floor patch as the drawer (IoU < 0.1 / < 0.8)."""
    cap = load_transforms(synth_capture("cabinet", **TINY))
    parts, labels, _, _ = gt_state(cap)
    n = cap.num_frames
    gt = [cap.gt_mask(i) for i in range(n)]
    torch.manual_seed(0)
    scene, _ = init_scene(load_frames(cap, labels, 2), len(parts), preset("fast", later_frame_step=5))
    wrong = [lab.copy() for lab in labels]
    for i, lab in enumerate(wrong):
        if i > 0:
            lab[lab == 1] = 0
        lab[80:96, 0:40][lab[80:96, 0:40] == 0] = 2
    assert _iou(wrong, gt, 1)[0] < 0.1 and _iou(wrong, gt, 2)[0] < 0.8
    out, stats = capture_labels(cap, scene, parts, wrong)
    assert len(out) == n and all(o.shape == (cap.height, cap.width) for o in out)
    for k in (1, 2):
        total, per_frame = _iou(out, gt, k)
        assert total >= 0.9, (k, total)
        assert min(per_frame) >= 0.75, (k, np.round(per_frame, 2))
    assert stats["fallback"] < 0.005 * n * cap.width * cap.height, stats  # the floor patch: up to 0.05


def test_pose_scene_moves_only_the_part():
    means = torch.tensor([[1.0, 0, 0], [1.0, 0, 0]])
    quats = torch.tensor([[1.0, 0, 0, 0], [1.0, 0, 0, 0]])
    T = np.eye(4)
    T[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]  # 90 deg about z
    T[:3, 3] = [0, 0, 0.5]
    mu, qu = pose_scene(means, quats, torch.tensor([0, 1]), {1: T})
    assert torch.allclose(mu, torch.tensor([[1.0, 0, 0], [0, 1, 0.5]]), atol=1e-6)
    assert torch.allclose(qu[0], quats[0]) and torch.allclose(qu[1].abs(), torch.tensor([0.5 ** 0.5, 0, 0, 0.5 ** 0.5]))


def test_rule_front_behind_fallback():
    """One 1x4 image, labels 0..2: (a) part 1 in front at the observed depth; (b) part 1 in
    front but the observation is 0.5 m further, where static surfels are: static; (c) no
    render coverage: the fallback label where the observed point is near that part, else 0; (d) seen at 50 deg incidence (from behind), 4 cm off along
    the ray, 2.6 cm along the normal (tolerance 3 cm): still part 1."""
    W = np.zeros((3, 1, 4), np.float32)
    D = np.zeros((3, 1, 4), np.float32)
    W[1, 0, :] = [0.9, 0.7, 0.0, 0.9]
    W[0, 0, :] = [0.1, 0.3, 0.0, 0.1]
    D[1, 0, :] = [1.0, 1.0, 0.0, 1.04]
    D[0, 0, :] = [2.0, 1.5, 0.0, 2.0]
    N = np.zeros((1, 4, 3), np.float32)
    N[..., 2] = 1.0
    N[0, 3] = [np.sin(np.radians(50)), 0, np.cos(np.radians(50))]
    K = np.array([[100.0, 0, 2.0], [0, 100.0, 0.5], [0, 0, 1]])
    depth = np.array([[1.0, 1.5, 1.2, 1.0]], np.float32)
    fb = np.array([[0, 0, 2, 0]])
    near = lambda ys, xs, ks: np.ones(len(ys), bool)
    lab, stats = labels_from_render(W, D, N, K, depth, fb, abs_tol=0.02, rel_tol=0.01, near=near)
    assert lab.tolist() == [[1, 0, 2, 1]]
    assert stats["front"] == 2 and stats["behind"] == 1 and stats["fallback"] == 1
    far = lambda ys, xs, ks: np.zeros(len(ys), bool)
    assert labels_from_render(W, D, N, K, depth, fb, abs_tol=0.02, rel_tol=0.01, near=far)[0].tolist() == [[1, 0, 0, 1]]
