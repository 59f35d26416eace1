"""Scene initialisation: a part frame 0 barely shows (a lid closed edge-on) takes its
Gaussians from the frame that shows it most, moved back to its frame-0 pose."""

from __future__ import annotations

import numpy as np

from video2sim.geometry import backproject, look_at, rotation_about
from video2sim.optimise.config import OptimConfig
from video2sim.optimise.gaussians import Frame, init_scene


def _frame(depth, labels, K, c2w):
    h, w = depth.shape
    n = np.zeros((h, w, 3))
    n[..., 2] = -1.0  # facing the camera
    return Frame(np.full((h, w, 3), 0.5), depth, labels, K, c2w, n)


def test_part_unseen_at_frame_0_is_taken_from_its_best_frame_and_moved_back():
    """Frame 0 shows no pixel of part 1, frame 1 shows 12x12 of them after the part turned
    0.5 rad: the part gets those 144 Gaussians, placed by the inverse motion within 1e-6 m;
    without the init's motion it gets none."""
    h, w = 24, 32
    K = np.array([[30.0, 0, w / 2], [0, 30.0, h / 2], [0, 0, 1]])
    c2w = look_at(np.array([0.0, -2.0, 0.0]), [0.0, 0.0, 0.0])
    depth = np.full((h, w), 2.0)
    lab0 = np.zeros((h, w), np.int64)
    lab1 = lab0.copy()
    lab1[6:18, 10:22] = 1
    T = np.stack([np.eye(4)] * 2)
    T[1, :3, :3] = rotation_about(np.array([0.0, 0.0, 1.0]), 0.5)
    T[1, :3, 3] = [0.1, 0.0, 0.05]
    frames = [_frame(depth, lab0, K, c2w), _frame(depth, lab1, K, c2w)]
    cfg = OptimConfig(add_later_frames=False)
    scene, stats = init_scene(frames, 1, cfg, part_transforms={1: T})
    got = scene.means.detach().numpy()[scene.part.numpy() == 1]
    assert stats["part_later"] == 144 and len(got) == 144
    P1 = backproject(depth, K, c2w)[lab1 == 1]  # where frame 1 sees them
    inv = np.linalg.inv(T[1])
    np.testing.assert_allclose(np.sort(got, axis=0), np.sort(P1 @ inv[:3, :3].T + inv[:3, 3], axis=0), atol=1e-6)
    scene0, stats0 = init_scene(frames, 1, cfg)
    assert int((scene0.part == 1).sum()) == 0 and stats0["part_later"] == 0
