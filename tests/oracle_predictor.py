"""Test fixture, never a method: writes the ground truth of a synthetic capture as an
analysis (optionally with a known error), to prove eval/bench plumbing end to end.

    python tests/oracle_predictor.py CAPTURE OUT [--tilt-deg A] [--shift-cm S] [--drop-part K] [--extra-part]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from video2sim.geometry import rotation_about


def perpendicular(d: np.ndarray) -> np.ndarray:
    a = np.array([1.0, 0, 0]) if abs(d[0]) < 0.9 else np.array([0, 1.0, 0])
    p = np.cross(d, a)
    return p / np.linalg.norm(p)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("capture")
    ap.add_argument("out")
    ap.add_argument("--tilt-deg", type=float, default=0.0, help="tilt every axis by this angle")
    ap.add_argument("--shift-cm", type=float, default=0.0, help="move every axis sideways by this distance")
    ap.add_argument("--drop-part", type=int, default=0, help="leave out this ground-truth part id")
    ap.add_argument("--extra-part", action="store_true", help="add a false part (a patch of static pixels)")
    a = ap.parse_args(argv)
    cap, out = Path(a.capture), Path(a.out)
    gt = json.loads((cap / "ground_truth.json").read_text())
    out.mkdir(parents=True, exist_ok=True)
    parts = []
    for p in gt["parts"]:
        if p["id"] == a.drop_part:
            continue
        d = np.array(p["axis_direction"])
        perp = perpendicular(d)
        d2 = rotation_about(perp, np.radians(a.tilt_deg)) @ d
        q2 = np.array(p["axis_point"]) + perp * a.shift_cm / 100.0  # perp is normal to d and d2
        parts.append({**{k: p[k] for k in ("id", "motion_type", "rotation", "translation", "pitch")},
                      "axis_direction": d2.tolist(), "axis_point": q2.tolist()})
    (out / "segmentation").mkdir(exist_ok=True)
    from PIL import Image

    for m in sorted((cap / "masks").glob("*.png")):
        lab = np.asarray(Image.open(m)).astype(np.uint8).copy()
        if a.drop_part:
            lab[lab == a.drop_part] = 0
        if a.extra_part:
            lab[:8, :8] = 200
        Image.fromarray(lab).save(out / "segmentation" / m.name)
    if a.extra_part:
        parts.append({"id": 200, "motion_type": "T", "axis_direction": [1, 0, 0], "axis_point": [0, 0, 0],
                      "rotation": [], "translation": [], "pitch": None})
    (out / "analysis.json").write_text(json.dumps({"version": 1, "frame": "world", "parts": parts,
                                                   "timing": {"total_s": 0.0}}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
