"""Metrics of DESIGN.md on hand-computed cases, and `video2sim eval` end to end."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from video2sim.metrics import axis_angle_deg, line_distance, mask_iou, match_parts, summarize

ORACLE = [sys.executable, "tests/oracle_predictor.py"]


def test_axis_angle_is_sign_free():
    assert axis_angle_deg([0, 0, 1], [0, 0, -1]) == pytest.approx(0.0, abs=1e-9)  # a flipped axis scores 0
    assert axis_angle_deg([1, 0, 0], [0, 1, 0]) == pytest.approx(90.0)
    assert axis_angle_deg([1, 1, 0], [1, 0, 0]) == pytest.approx(45.0)
    assert axis_angle_deg([-1, -1, 0], [1, 0, 0]) == pytest.approx(45.0)  # min(135, 45)
    assert axis_angle_deg([2, 0, 0], [math.cos(0.1), math.sin(0.1), 0]) == pytest.approx(math.degrees(0.1))


def test_line_distance_skew_parallel_intersecting():
    # x axis and the line through (0, 0, 2) along y: skew, 2 apart
    assert line_distance([0, 0, 0], [1, 0, 0], [0, 0, 2], [0, 1, 0]) == pytest.approx(2.0)
    # same, with points moved along their lines and directions flipped / scaled
    assert line_distance([5, 0, 0], [-3, 0, 0], [0, 7, 2], [0, 0.5, 0]) == pytest.approx(2.0)
    # parallel lines 3-4-5 apart
    assert line_distance([0, 0, 0], [0, 0, 1], [3, 4, 10], [0, 0, -1]) == pytest.approx(5.0)
    # intersecting lines
    assert line_distance([1, 1, 1], [1, 0, 0], [1, 1, 1], [0, 1, 1]) == pytest.approx(0.0, abs=1e-12)
    # skew, general: d1 = x, d2 = (0,1,1)/sqrt2 through (0,0,1): n = (0,-1,1)/sqrt2 -> 1/sqrt2
    assert line_distance([0, 0, 0], [1, 0, 0], [0, 0, 1], [0, 1, 1]) == pytest.approx(1 / math.sqrt(2))


def test_iou_and_hungarian_matching():
    gt = np.zeros((10, 10), int)
    gt[:, :5] = 1  # 50 px
    gt[:5, 5:] = 2  # 25 px
    pred = np.zeros((10, 10), int)
    pred[:, :4] = 7  # inside part 1: IoU 40/50
    pred[:5, 4:] = 3  # covers part 2 (25 px) plus 5 px of part 1: IoU 25/30
    assert mask_iou(gt == 1, pred == 7) == pytest.approx(0.8)
    m = match_parts(gt, pred, [1, 2], [3, 7])
    assert m == {1: (7, pytest.approx(0.8)), 2: (3, pytest.approx(25 / 30))}
    # a prediction overlapping nothing is not a match
    assert match_parts(gt, np.full((10, 10), 0), [1, 2], [9]) == {}


def test_summary_means_over_parts_and_counts_false_positives():
    def part(iou, ok, ae, pe):
        return {"iou": iou, "iou_video": iou, "type_ok": ok, "ae_deg": ae, "pe_cm": pe, "pred_id": 1 if iou else None}

    scenes = [
        {"category": "a", "false_positives": 1, "parts": [part(1.0, True, 2.0, 1.0), part(0.5, False, 4.0, None)]},
        {"category": "b", "false_positives": 0, "parts": [part(0.0, False, None, None)]},
    ]
    s = summarize(scenes)
    assert s["a"]["IOU"] == pytest.approx(0.75) and s["a"]["TA"] == pytest.approx(0.5)
    assert s["a"]["AE"] == pytest.approx(3.0) and s["a"]["PE"] == pytest.approx(1.0) and s["a"]["FP"] == 1
    assert s["b"]["AE"] is None and s["b"]["IOU"] == 0.0
    assert s["Mean"]["IOU"] == pytest.approx(0.5) and s["Mean"]["TA"] == pytest.approx(1 / 3)
    assert s["Mean"]["FP"] == 1 and s["Mean"]["parts"] == 3 and s["Mean"]["matched"] == 2


@pytest.fixture(scope="module")
def cabinet(synth_capture):
    return synth_capture("cabinet", frames=8, width=96, height=72, depth="sensor")


def _eval(tmp_path, cabinet, *oracle_args):
    pred = tmp_path / "pred"
    subprocess.run([*ORACLE, str(cabinet), str(pred), *oracle_args], check=True)
    out = subprocess.run([sys.executable, "-m", "video2sim.cli", "eval", str(pred), str(cabinet)],
                         check=True, capture_output=True, text=True)
    assert "IOU" in out.stdout and "AE(deg)" in out.stdout
    return json.loads((pred / "eval.json").read_text())


def test_eval_of_ground_truth_is_perfect(tmp_path, cabinet):
    res = _eval(tmp_path, cabinet)["summary"]["Mean"]
    assert res["IOU"] == pytest.approx(1.0) and res["TA"] == 1.0
    assert res["AE"] == pytest.approx(0.0, abs=1e-6) and res["PE"] == pytest.approx(0.0, abs=1e-6)
    assert res["FP"] == 0


def test_eval_measures_known_errors(tmp_path, cabinet):
    """Axes tilted by 3 deg and shifted 2 cm sideways: AE = 3, PE = 2 (the door; R only)."""
    res = _eval(tmp_path, cabinet, "--tilt-deg", "3", "--shift-cm", "2")["summary"]["Mean"]
    assert res["AE"] == pytest.approx(3.0, abs=1e-6)
    assert res["PE"] == pytest.approx(2.0, abs=1e-4)


def test_eval_counts_missed_and_false_parts(tmp_path, cabinet):
    res = _eval(tmp_path, cabinet, "--drop-part", "2", "--extra-part")["summary"]["Mean"]
    assert res["IOU"] == pytest.approx(0.5)  # 2 parts, one found perfectly, one missed
    assert res["TA"] == pytest.approx(0.5) and res["FP"] == 1 and res["matched"] == 1
