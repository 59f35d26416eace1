"""Scene initialisation: a part frame 0 barely shows (a lid closed edge-on) takes its
Gaussians from the frame that shows it most, moved back to its frame-0 pose; half-resolution
depth stays at the pixel centres; back-facing surfels are culled."""

from __future__ import annotations

import numpy as np
import torch

from video2sim.geometry import backproject, look_at, rotation_about
from video2sim.optimise.config import OptimConfig
from video2sim.optimise.gaussians import Frame, block_depth, init_scene
from video2sim.optimise.motion import facing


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


def test_back_facing_surfels_are_culled():
    """motion.facing: a surfel whose normal points at the camera is drawn (1), the same surfel
    turned by 180 deg, or seen from behind, is not (0); 89 deg from the camera still faces it."""
    means = torch.zeros(3, 3)
    quats = torch.tensor([[1.0, 0, 0, 0], [0.0, 1.0, 0, 0], [np.cos(np.radians(44.5)), np.sin(np.radians(44.5)), 0, 0]])
    # normals R e_z: +z, -z, and +z turned 89 deg about x
    view = torch.linalg.inv(torch.tensor(look_at(np.array([0.0, 0.0, 2.0]), [0.0, 0.0, 0.0], up=(0.0, 1.0, 0.0)),
                                         dtype=torch.float32))
    np.testing.assert_array_equal(facing(means, quats, view).numpy(), [1.0, 0.0, 1.0])
    view_back = torch.linalg.inv(torch.tensor(look_at(np.array([0.0, 0.0, -2.0]), [0.0, 0.0, 0.0], up=(0.0, 1.0, 0.0)),
                                              dtype=torch.float32))
    np.testing.assert_array_equal(facing(means, quats, view_back).numpy(), [0.0, 1.0, 0.0])


def test_block_depth_sits_at_the_new_pixel_centre():
    """Half-resolution depth is the 2x2 block mean, which lies at the new pixel's centre
    (exact for depth linear in the pixel coordinates; taking one old pixel is off by a quarter
    of a new pixel, 5 mm here); a block across a depth edge or with a hole takes its old pixel
    nearest the new centre."""
    from video2sim.geometry import pixel_grid

    u, v = pixel_grid(8, 12)
    depth = 2.0 + 0.01 * u + 0.004 * v  # [8, 12]
    half = block_depth(depth, 2)  # [4, 6]
    uc, vc = pixel_grid(4, 6)
    exact = 2.0 + 0.01 * (2 * uc) + 0.004 * (2 * vc)  # old coordinates of the new centres
    np.testing.assert_allclose(half, exact, atol=1e-12)
    assert np.abs(depth[1::2, 1::2] - exact).max() > 4e-3  # the single-pixel sample is off
    depth[0, 0] = 0.0
    depth[5, 7] = 3.0
    half = block_depth(depth, 2)
    assert half[0, 0] == depth[1, 1] and half[2, 3] == depth[5, 7] == 3.0
    np.testing.assert_allclose(np.delete(half.ravel(), [0, 15]), np.delete(exact.ravel(), [0, 15]), atol=1e-12)
