"""Pose estimation on synthetic captures (sensor depth, ground-truth part masks as ignore masks),
errors against camera_to_world_true relative to frame 0."""

from __future__ import annotations

import numpy as np
import pytest

from video2sim.capture import load_transforms
from video2sim.errors import UserError
from video2sim.geometry import GL_TO_CV
from video2sim.poses import (
    DEFAULT_C2W0, estimate_capture_poses, estimate_poses_rgb, estimate_poses_rgbd, pose_errors, rotation_angle_deg,
)


def _load(synth_capture, category):
    cap = load_transforms(synth_capture(category, seed=0, frames=20, width=128, height=96, depth="sensor"))
    gt = np.asarray(cap.ground_truth["camera_to_world_true"]) @ GL_TO_CV
    images = [cap.image(i) for i in range(cap.num_frames)]
    depths = [cap.depth(i) for i in range(cap.num_frames)]
    masks = [cap.gt_mask(i) > 0 for i in range(cap.num_frames)]
    return cap, gt, images, depths, masks


@pytest.mark.parametrize("category", ["cabinet", "laptop"])
def test_rgbd_icp_reaches_target(synth_capture, category):
    # measured (benchmarks/poses.py): cabinet 0.07 deg / 1.8 mm, laptop 0.08 deg / 0.9 mm worst frame
    cap, gt, images, depths, masks = _load(synth_capture, category)
    res = estimate_poses_rgbd(images, depths, cap.K, masks, c2w0=gt[0])
    rot, tr = pose_errors(res.c2w_cv, gt)
    assert rot.max() <= 0.3 and tr.max() <= 0.01, (rot.max(), tr.max())
    np.testing.assert_allclose(res.c2w_cv[0], gt[0])
    assert res.keyframes[0] == 0 and len(res.keyframes) >= 2


def test_rgb_sift_pnp_against_keyframe_depth(synth_capture):
    # RGB only; depth is read on the keyframes only. Measured 0.51 deg / 15 mm worst frame (weaker than ICP)
    cap, gt, images, depths, masks = _load(synth_capture, "cabinet")
    kf_only = [d if i % 3 == 0 else None for i, d in enumerate(depths)]
    res = estimate_poses_rgb(images, cap.K, kf_only, masks, c2w0=gt[0], keyframe_every=3)
    rot, tr = pose_errors(res.c2w_cv, gt)
    assert rot.max() <= 1.0 and tr.max() <= 0.03, (rot.max(), tr.max())
    assert res.keyframes == [0, 3, 6, 9, 12, 15, 18]


def test_default_world_and_gauge_free_errors(synth_capture):
    cap, gt, images, depths, masks = _load(synth_capture, "cabinet")
    n = 6
    res = estimate_poses_rgbd(images[:n], depths[:n], cap.K, masks[:n])
    np.testing.assert_allclose(res.c2w_cv[0], DEFAULT_C2W0)
    rot, tr = pose_errors(res.c2w_cv, gt[:n])  # different world frames: errors are relative to frame 0
    assert rot.max() <= 0.3 and tr.max() <= 0.01
    assert abs(rotation_angle_deg(np.linalg.inv(gt[0])[:3, :3] @ gt[n - 1][:3, :3])
               - rotation_angle_deg(np.linalg.inv(res.c2w_cv[0])[:3, :3] @ res.c2w_cv[n - 1][:3, :3])) < 0.3


def test_capture_level_entry_point(synth_capture):
    cap, gt, *_ = _load(synth_capture, "cabinet")
    masks = [cap.gt_mask(i) > 0 for i in range(cap.num_frames)]
    res = estimate_capture_poses(cap, masks, c2w0=gt[0])  # auto: every frame has depth -> ICP
    rot, tr = pose_errors(res.c2w_cv, gt)
    assert rot.max() <= 0.3 and tr.max() <= 0.01
    np.testing.assert_allclose(res.c2w_gl, res.c2w_cv @ GL_TO_CV)
    with pytest.raises(UserError, match="unknown pose method"):
        estimate_capture_poses(cap, method="slam")


def test_bad_inputs(synth_capture, tmp_path):
    cap, gt, images, depths, masks = _load(synth_capture, "cabinet")
    with pytest.raises(UserError, match="one depth map per frame"):
        estimate_poses_rgb(images[:3], cap.K, depths[:2])
    with pytest.raises(UserError, match="one mask per frame"):
        estimate_poses_rgbd(images[:3], depths[:3], cap.K, masks[:2])
    everything = [np.ones_like(m) for m in masks[:3]]
    with pytest.raises(UserError, match="fewer than 50 valid depth points"):
        estimate_poses_rgbd(images[:3], depths[:3], cap.K, everything)
    with pytest.raises(UserError, match=r"\[3, 3\]"):
        estimate_poses_rgbd(images[:3], depths[:3], np.eye(4))
    blank = [np.zeros_like(im) for im in images[:3]]
    with pytest.raises(UserError, match="SIFT features"):
        estimate_poses_rgb(blank, cap.K, depths[:3])
