"""Axis and joint values refined together against depth (icp.refine_screw_joints): a door's
axis tilted by tracks that slide on its plain face is brought back, where refining the axis
with the tilted axis' joint values held is not."""

import json

import numpy as np

from video2sim.capture import load_transforms
from video2sim.geometry import rotation_about
from video2sim.icp import frame_cloud, refine_screw, refine_screw_joints
from video2sim.initialise import mask_points
from video2sim.metrics import axis_angle_deg


def test_tilted_door_axis_and_its_joint_values_are_refined_together(synth_capture):
    """Door, 30 frames 160x120, sensor depth, given poses. Start: the true axis tilted by 6 deg
    (about the horizontal line in the door's plane, as sliding tracks tilt it on the fridge) and
    joint values 12 % too large (what frames searched along a tilted axis give). Measured here:
    refined together AE 6.0 -> 0.31 deg and median joint error 4.2 -> 0.65 deg (23 frames took
    part; residual scale 7.9 mm); the axis alone with the joint values held AE 6.0 -> 3.8 deg."""
    cap_dir = synth_capture("door", frames=30, width=160, height=120, depth="sensor", seed=0)
    cap = load_transforms(cap_dir)
    gt = json.loads((cap_dir / "ground_truth.json").read_text())["parts"][0]
    d_true, q_true = np.array(gt["axis_direction"]), np.array(gt["axis_point"])
    phi_true = np.array(gt["rotation"])
    n = cap.num_frames
    clouds = [frame_cloud(cap.depth(i), cap.K, cap.c2w_cv[i]) for i in range(n)]
    src, src_n = mask_points(clouds[0], cap.c2w_cv[0], cap.gt_mask(0) == gt["id"])

    normal = src_n.mean(0)
    tilt_about = np.cross(d_true, normal)
    d0 = rotation_about(tilt_about / np.linalg.norm(tilt_about), np.radians(6.0)) @ d_true
    phi0 = 1.12 * phi_true
    alpha0 = np.zeros(n)
    assert abs(axis_angle_deg(d0, d_true) - 6.0) < 1e-6

    d1, q1, phi1, _, seen, scale = refine_screw_joints(src, src_n, d0, q_true, "R", phi0, alpha0, clouds, cap.K, cap.c2w_cv)
    d_held, _ = refine_screw(src, src_n, d0, q_true, "R", phi0, alpha0, clouds, cap.K, cap.c2w_cv)

    assert len(seen) >= 15 and 0.0 < scale < 0.015
    assert axis_angle_deg(d1, d_true) < 1.0
    err = np.degrees(np.abs(phi1 - phi_true)[seen])
    assert np.median(err) < 1.5  # from 12 % too large: 4.2 deg
    assert axis_angle_deg(d_held, d_true) > 2.5  # held joint values keep the axis off
