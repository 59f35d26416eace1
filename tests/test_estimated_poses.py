"""The analysis on camera poses it estimates itself (InitConfig.estimate_poses, `analyze
--estimate-poses`): frame-to-model ICP without masks, the analysis, then ICP again with the
found moving part masked out and the analysis again. Scored against the synthetic ground truth."""

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from video2sim.analyze import InitConfig, run_init
from video2sim.capture import load_transforms
from video2sim.errors import UserError
from video2sim.geometry import GL_TO_CV
from video2sim.metrics import axis_angle_deg, evaluate_scene, line_distance, summarize
from video2sim.poses import DEFAULT_C2W0, analysed_capture, pose_errors

DOOR = dict(frames=24, width=128, height=96, depth="sensor", seed=5)


def _true_c2w(cap_dir) -> np.ndarray:
    gt = json.loads((cap_dir / "ground_truth.json").read_text())
    return np.asarray(gt["camera_to_world_true"]) @ GL_TO_CV  # [N, 4, 4] OpenCV axes


def _without_poses(src, dst):
    shutil.copytree(src, dst)
    tf = json.loads((dst / "transforms.json").read_text())
    for fr in tf["frames"]:
        fr.pop("transform_matrix")
    (dst / "transforms.json").write_text(json.dumps(tf))
    return dst


def test_estimated_poses_through_the_cli(synth_capture, tmp_path):
    """Room door, 24 frames at 128x96, sensor depth. Measured today: round 1 (no masks) worst
    frame 0.20 deg / 1.96 cm, round 2 (door masked) 0.06 deg / 0.50 cm; IoU 0.96, AE 4.2 deg,
    PE 1.2 cm (the given poses: IoU 0.95, AE 4.2 deg, PE 1.5 cm at this small size)."""
    cap = synth_capture("door", **DOOR)
    out = tmp_path / "pred"
    proc = subprocess.run([sys.executable, "-m", "video2sim.cli", "analyze", str(cap), "--out", str(out),
                           "--init-only", "--estimate-poses", "--quiet"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((out / "analysis.json").read_text())
    poses = doc["poses"]
    assert poses["source"] == "estimated" and poses["method"] == "icp" and poses["rounds"] == 2
    assert [h["masked"] for h in poses["history"]] == [False, True]
    assert doc["timing"]["poses_s"] > 0 and doc["timing"]["total_s"] >= doc["timing"]["poses_s"]
    est = np.asarray(poses["transform_matrix"]) @ GL_TO_CV
    true = _true_c2w(cap)
    # anchored at the capture's frame-0 pose: the same world frame as the ground truth
    np.testing.assert_allclose(est[0], load_transforms(cap).c2w_cv[0], atol=1e-9)
    rot, tr = pose_errors(est, true)
    assert rot.max() <= 0.3 and tr.max() <= 0.015, (rot.max(), tr.max())
    m = summarize([evaluate_scene(out, cap)])["Mean"]
    assert m["TA"] == 1.0 and m["FP"] == 0 and m["IOU"] >= 0.85, m
    assert m["AE"] <= 6.0 and m["PE"] <= 3.0, m
    # export / check / report mesh and replay on the poses the analysis used
    np.testing.assert_allclose(analysed_capture(load_transforms(cap), out).c2w_cv, est, atol=1e-12)
    short = tmp_path / "short"
    short.mkdir()
    three = {**poses, "transform_matrix": poses["transform_matrix"][:3]}
    (short / "analysis.json").write_text(json.dumps({**doc, "poses": three}))
    with pytest.raises(UserError, match="pass the capture that was analysed"):
        analysed_capture(load_transforms(cap), short)


def test_capture_without_poses_is_estimated(synth_capture, tmp_path):
    """No transform_matrix at all: the poses are estimated (one round here, to keep it short) in
    a world that is frame 0's camera turned z up; mapped into the ground truth's world, the axis
    agrees. Measured today: 0.20 deg / 1.96 cm worst frame, AE 4.9 deg, PE 3.7 cm."""
    src = synth_capture("door", **DOOR)
    cap = load_transforms(_without_poses(src, tmp_path / "cap"))
    res = run_init(cap, InitConfig(pose_rounds=1), progress=False)
    assert res.poses["source"] == "estimated" and res.poses["rounds"] == 1
    np.testing.assert_allclose(res.c2w_cv[0], DEFAULT_C2W0)
    true = _true_c2w(src)
    rot, tr = pose_errors(res.c2w_cv, true)
    assert rot.max() <= 0.5 and tr.max() <= 0.03, (rot.max(), tr.max())
    assert len(res.parts) == 1 and res.parts[0].motion_type == "R"
    to_true = true[0] @ np.linalg.inv(res.c2w_cv[0])  # estimated world -> ground-truth world
    d = to_true[:3, :3] @ res.parts[0].direction
    p = to_true[:3, :3] @ res.parts[0].point + to_true[:3, 3]
    gt = json.loads((src / "ground_truth.json").read_text())["parts"][0]
    assert axis_angle_deg(d, gt["axis_direction"]) <= 7.0
    assert line_distance(p, d, gt["axis_point"], gt["axis_direction"]) <= 0.05


def test_bad_pose_settings_are_clear_errors(synth_capture, tmp_path):
    cap = load_transforms(synth_capture("door", **DOOR))
    with pytest.raises(UserError, match="at least once"):
        run_init(cap, InitConfig(estimate_poses=True, pose_rounds=0), progress=False)
    with pytest.raises(UserError, match="choose icp, pnp or auto"):
        run_init(cap, InitConfig(estimate_poses=True, pose_method="slam"), progress=False)
    # no poses and no depth: nothing to estimate them from
    nodepth = _without_poses(synth_capture("door", **DOOR), tmp_path / "cap")
    tf = json.loads((nodepth / "transforms.json").read_text())
    for fr in tf["frames"]:
        fr.pop("depth_file_path")
    (nodepth / "transforms.json").write_text(json.dumps(tf))
    proc = subprocess.run([sys.executable, "-m", "video2sim.cli", "analyze", str(nodepth), "--out",
                           str(tmp_path / "pred"), "--init-only", "--quiet"], capture_output=True, text=True)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().count("\n") == 0 and "depth" in proc.stderr
