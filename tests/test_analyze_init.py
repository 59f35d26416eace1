"""`video2sim analyze --init-only` end to end on a small synthetic scene, scored against
ground truth, and its clear errors on bad input."""

import json
import shutil
import subprocess
import sys

import pytest

from video2sim.metrics import evaluate_scene, summarize


def _analyze(capture, out):
    return subprocess.run([sys.executable, "-m", "video2sim.cli", "analyze", str(capture), "--out", str(out),
                           "--init-only", "--quiet"], capture_output=True, text=True)


def test_init_finds_a_slowly_opening_door(synth_capture, tmp_path):
    """Room door (slow opening, uncovers the room behind), sensor depth, given poses.
    Tolerances sit above what this scene measures today (IoU 0.94, AE 0.9 deg, PE 0.5 cm)."""
    cap = synth_capture("door", frames=30, width=160, height=120, depth="sensor", seed=5)
    proc = _analyze(cap, tmp_path / "pred")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((tmp_path / "pred" / "analysis.json").read_text())
    assert doc["units"] == {"length": "m", "angle": "rad"} and len(doc["parts"]) == 1
    assert doc["init"]["parts"] == doc["parts"] and doc["timing"]["total_s"] > 0
    m = summarize([evaluate_scene(tmp_path / "pred", cap)])["Mean"]
    assert m["TA"] == 1.0 and m["FP"] == 0
    assert m["IOU"] >= 0.85
    assert m["AE"] <= 2.0 and m["PE"] <= 2.0
    part = doc["parts"][0]
    gt = json.loads((cap / "ground_truth.json").read_text())["parts"][0]
    assert len(part["rotation"]) == 30
    assert abs(max(part["rotation"]) - max(gt["rotation"])) < 0.1  # opening angle within ~6 deg


def test_init_finds_drawers_that_open_one_after_another(synth_capture, tmp_path):
    """Six drawers of one chest slide the same way, one after another, and most end level with
    each other: RANSAC hypotheses fitted at one frame explain several drawers at once, so only
    the timing over the video tells them apart (segment._consistent_over_time and the broken-
    frame rule). 40 frames, 160x120, sensor depth: today 4 of 6 found (frame-0 IoU 0.70-0.92,
    AE 0.5-3.0 deg, all T, no false part); with the single-frame hypotheses only 2 were found."""
    cap = synth_capture("drawer", frames=40, width=160, height=120, depth="sensor", seed=0)
    proc = _analyze(cap, tmp_path / "pred")
    assert proc.returncode == 0, proc.stderr
    res = evaluate_scene(tmp_path / "pred", cap)
    found = [p for p in res["parts"] if p["pred_id"] is not None and p["iou"] >= 0.5]
    assert len(found) >= 4, [(p["name"], round(p["iou"], 2)) for p in res["parts"]]
    assert all(p["pred_type"] == "T" and p["iou"] >= 0.6 and p["ae_deg"] <= 4.0 for p in found), \
        [(p["name"], p["pred_type"], round(p["iou"], 2), round(p["ae_deg"], 2)) for p in found]
    assert res["false_positives"] <= 1


def test_lift_chair_rise_under_mono_depth_is_typed_by_depth(synth_capture, tmp_path):
    """Lift chair (the seat turns and rises, helical), 60 frames 192x144, mono-like depth. The
    forward tracks die after ~0.9 rad, when the seat has risen ~3 cm of its 7 cm: their R fit
    is within the model-selection margin of RT, and the track rule alone typed the seat R
    (AE 13.6 deg). initialise._type_by_depth completes both motions against depth over the
    whole video, and RT wins. Measured: RT, AE 2.0 deg, PE 1.4 cm, frame-0 IoU 0.89."""
    cap = synth_capture("liftchair", frames=60, width=192, height=144, depth="mono", seed=3)
    proc = _analyze(cap, tmp_path / "pred")
    assert proc.returncode == 0, proc.stderr
    res = evaluate_scene(tmp_path / "pred", cap)
    seat = res["parts"][0]
    assert seat["pred_type"] == "RT", seat
    assert seat["ae_deg"] <= 4.0 and seat["pe_cm"] <= 3.0 and seat["iou"] >= 0.8, seat
    part = json.loads((tmp_path / "pred" / "analysis.json").read_text())["parts"][seat["pred_id"] - 1]
    assert max(part["translation"]) >= 0.05  # true rise 7 cm


def test_static_video_is_a_clear_error(synth_capture, tmp_path):
    """Every frame the same (nothing moves): one line that says no moving part was found."""
    src = synth_capture("cabinet", frames=6, width=96, height=72, depth="sensor")
    cap = tmp_path / "static"
    shutil.copytree(src, cap)
    tf = json.loads((cap / "transforms.json").read_text())
    for fr in tf["frames"]:
        fr.update(file_path=tf["frames"][0]["file_path"], depth_file_path=tf["frames"][0]["depth_file_path"],
                  transform_matrix=tf["frames"][0]["transform_matrix"])
    (cap / "transforms.json").write_text(json.dumps(tf))
    proc = _analyze(cap, tmp_path / "pred")
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "no moving part" in proc.stderr
    assert not (tmp_path / "pred").exists()


@pytest.mark.parametrize("breakage", ["no_poses", "no_depth"])
def test_missing_poses_or_depth_is_a_clear_error(synth_capture, tmp_path, breakage):
    """Without depth: a clear error. Without poses, they are estimated (tests/test_estimated_poses.py);
    this 6-frame cabinet is then too short to find its part, which is a clear one-line error too."""
    src = synth_capture("cabinet", frames=6, width=96, height=72, depth="sensor")
    cap = tmp_path / "cap"
    shutil.copytree(src, cap)
    tf = json.loads((cap / "transforms.json").read_text())
    for fr in tf["frames"]:
        fr.pop("transform_matrix" if breakage == "no_poses" else "depth_file_path")
    (cap / "transforms.json").write_text(json.dumps(tf))
    proc = _analyze(cap, tmp_path / "pred")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().count("\n") == 0
    assert ("no moving part" if breakage == "no_poses" else "depth") in proc.stderr


def test_analyze_reads_a_record3d_export(synth_capture, tmp_path):
    """Any supported input goes through the loaders: a .r3d written from the synthetic door
    (the loader tests' writer) is converted beside --out and analysed like the original."""
    from test_loaders import H, W, _write_r3d

    from video2sim.capture import load_transforms

    src = synth_capture("door", frames=30, width=W, height=H, depth="sensor", seed=5)
    r3d = _write_r3d(load_transforms(src), tmp_path / "door.r3d", nan_block=False)
    proc = _analyze(r3d, tmp_path / "pred")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((tmp_path / "pred" / "analysis.json").read_text())
    assert len(doc["parts"]) == 1 and doc["parts"][0]["motion_type"] == "R"
    assert (tmp_path / ".video2sim_inputs").is_dir() and "record3d-" in doc["capture"]
    # the loader maps ARKit's y-up world back to z-up, so the synthetic ground truth applies
    from video2sim.metrics import axis_angle_deg, line_distance

    gt = json.loads((src / "ground_truth.json").read_text())["parts"][0]
    part = doc["parts"][0]
    assert axis_angle_deg(part["axis_direction"], gt["axis_direction"]) < 3.0
    assert line_distance(part["axis_point"], part["axis_direction"], gt["axis_point"], gt["axis_direction"]) < 0.03
