"""The small-part path (video2sim/small_parts.py): a faucet lever (a hub of r = 1.6 cm and an
11 cm handle, about 120-180 px at 256x192) that the main track path does not find, found from
see-through evidence and fine-resolution tracks; and its one-axis fit on exact tracks."""

import json
import subprocess
import sys

import numpy as np

from video2sim.metrics import axis_angle_deg, evaluate_scene
from video2sim.small_parts import TrackSet, fit_joint, see_through_counts


def test_fit_joint_recovers_a_turn_from_both_ends():
    """Tracks of a turning lever seeded at frame 0 (dying after 60 % of the video) and at the
    last frame (followed back to 40 %), 0.3 mm noise: one axis and the joint values of every frame
    (within 1.5 deg and 1 deg)."""
    rng = np.random.default_rng(0)
    n = 20
    d, q = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.2, 1.0])
    phi = np.radians(35.0) * np.clip(np.linspace(-0.2, 1.2, n), 0, 1)
    from video2sim.small_parts import _rotate

    # [30, 3] at joint value 0: a handle 1 cm wide, 3-11 cm from the axis, and a hub 3 cm across (along a
    # thin handle alone the axis may tilt towards it almost unseen: the hub's sideways extent fixes it)
    X_canon = q + np.concatenate([np.stack([rng.uniform(-0.005, 0.005, 20), rng.uniform(-0.11, -0.03, 20),
                                            rng.uniform(-0.004, 0.004, 20)], 1),
                                  np.stack([rng.uniform(-0.016, 0.016, 10), rng.uniform(-0.016, 0.016, 10),
                                            np.full(10, 0.008)], 1)])
    c2w = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
    sets = []
    for ref, alive in ((0, np.arange(n) <= 12), (n - 1, np.arange(n) >= 8)):
        X = _rotate(X_canon, d, q, phi) + rng.normal(0, 0.0003, (30, n, 3))  # [30, N, 3]
        X[:, ~alive] = np.nan
        sets.append(TrackSet(ref, X[:, ref], X, np.zeros((30, 2)), X[:, ref], np.full(3, 0.0003)))
    d_fit, q_fit, x, _ = fit_joint(sets, "R", c2w)
    assert axis_angle_deg(d_fit, d) < 1.5
    assert np.abs(np.abs(x) - phi).max() < np.radians(1.0)


def test_see_through_counts_flag_a_moved_point_only():
    """A plane 1 m in front of a camera at rest: nothing is seen through; a patch that left it
    (later frames see the wall 1 m further back there) is seen through in every later frame."""
    K = np.array([[50.0, 0, 16], [0, 50.0, 12], [0, 0, 1]])
    c2w = np.broadcast_to(np.eye(4), (4, 4, 4)).copy()
    d0 = np.ones((24, 32), np.float32)
    later = d0.copy()
    later[8:14, 10:18] = 2.0
    counts = see_through_counts(0, [d0, later, later, later], K, c2w, range(4), 0.015, 0.02)
    assert counts[10:12, 12:16].min() == 3 and counts[:4].max() == 0 and counts[:, :6].max() == 0


def _lever_init_only(cap, tmp_path):
    """`analyze --init-only` on a faucet capture -> (evaluate_scene's result, analysis.json, the
    true lever, its row of the evaluation), the lever found as R."""
    out = tmp_path / "pred"
    proc = subprocess.run([sys.executable, "-m", "video2sim.cli", "analyze", str(cap), "--out", str(out),
                           "--init-only", "--quiet"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    res = evaluate_scene(out, cap)
    lever = res["parts"][0]
    assert lever["pred_id"] is not None, "the lever was not found"
    assert lever["pred_type"] == "R"
    doc = json.loads((out / "analysis.json").read_text())
    gt = json.loads((cap / "ground_truth.json").read_text())["parts"][0]
    return res, doc, gt, lever


def test_small_faucet_lever_is_found(synth_capture, tmp_path):
    """Faucet, sensor depth, given poses, 30 frames at 256x192: the lever lifts by 30-40 deg
    between 15 % and 85 % of the video. Before small_parts.py no part was found; today R, AE
    2.4 deg, PE 0.1 cm, frame-0 IoU 0.49, opening 36.0 of 37.2 deg, no false part."""
    cap = synth_capture("faucet", frames=30, width=256, height=192, depth="sensor", seed=0)
    res, doc, gt, lever = _lever_init_only(cap, tmp_path)
    assert lever["ae_deg"] <= 4.0 and lever["pe_cm"] <= 2.0, lever
    assert lever["iou"] >= 0.3, lever
    assert res["false_positives"] == 0
    part = next(p for p in doc["parts"] if p["id"] == lever["pred_id"])
    assert abs(max(part["rotation"]) - max(gt["rotation"])) < np.radians(5.0)


def test_mono_faucet_lever_is_found_by_its_pixels(synth_capture, tmp_path):
    """faucet_mono_s1 (the bench scene: monocular-like depth, 60 frames at 256x192): the lever's
    monocular 3D points are as far off as it moves, and the 3D fit explains its tracks 1.6x better
    than no motion (the bar is 3): it was missed. Fitted to its tracks' pixels (pixel_turn.py) it is
    found with --init-only: R, AE 5.8 deg (the bar here 8: its direction is weakly fixed by its
    pixels, see README), opening 38.3 deg (within 5 of the true 37.2), the only turning part (the
    init's one false part is a 2206-px slide of the main path, which the optimisation drops)."""
    cap = synth_capture("faucet", frames=60, width=256, height=192, depth="mono", seed=1)
    res, doc, gt, lever = _lever_init_only(cap, tmp_path)
    assert lever["ae_deg"] <= 8.0, lever
    assert [p["motion_type"] for p in doc["parts"]].count("R") == 1
    part = next(p for p in doc["parts"] if p["id"] == lever["pred_id"])
    assert abs(np.abs(part["rotation"]).max() - max(gt["rotation"])) < np.radians(5.0)
