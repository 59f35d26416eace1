"""The shipped sample (samples/cabinet: a hinged door and a drawer, 40 frames, sensor depth)
through `video2sim run` with the default analysis and check thresholds, as `video2sim demo`
runs it (one hull per link instead of CoACD, for time): the check must pass."""

from __future__ import annotations

import json
from pathlib import Path

from video2sim.cli import main
from video2sim.metrics import evaluate_scene

SAMPLE = Path(__file__).resolve().parents[1] / "samples" / "cabinet"


def test_shipped_sample_passes_the_sim_check(tmp_path):
    """Exit 0 (check passed: every link's mean replay IoU >= 0.9, the default); measured at
    c641c37: door 0.919, drawer 0.949. The joints against the sample's ground truth: door
    AE <= 2 deg and PE <= 2 cm (measured 1.02 deg, 0.20 cm), drawer AE <= 3 deg (1.80)."""
    out = tmp_path / "run"
    rc = main(["run", str(SAMPLE), "--out", str(out), "--collision", "hull", "--quiet"])
    chk = json.loads((out / "asset" / "sim_check.json").read_text())
    ious = {k: v["iou_mean"] for k, v in chk["replay"]["links"].items() if "iou_mean" in v}
    assert rc == 0 and chk["passed"], (chk["failures"], ious)
    assert len(ious) >= 2 and all(v >= 0.9 for k, v in ious.items() if k != "base"), ious
    parts = {p["name"]: p for p in evaluate_scene(out / "analysis", SAMPLE)["parts"]}
    assert parts["door"]["type_ok"] and parts["door"]["ae_deg"] <= 2.0 and parts["door"]["pe_cm"] <= 2.0, parts
    assert parts["drawer"]["type_ok"] and parts["drawer"]["ae_deg"] <= 3.0, parts
