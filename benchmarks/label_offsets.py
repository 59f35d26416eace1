"""Frame-0 label offsets against the ground truth, per part, from a bench run.

    python benchmarks/label_offsets.py RUNS CAPTURES [--max-shift 3] [--step 0.5]

RUNS is a bench run folder (``OUT/runs/NAME``: one analysis folder per scene), CAPTURES the
bench's capture cache (``OUT/captures``). For every matched part (Hungarian matching on
frame-0 IoU, as ``video2sim eval`` does) it prints the IoU and the sub-pixel image shift of the
predicted label (bilinear, within +-max-shift px) that would raise it most, with the IoU then.
A rim lost evenly all round (a snap band too narrow, a render too soft) shows no shift; a label
shifted off its part does. Session 29 (standard mono suite, fast, seed 0): cupboard and door
labels 0.0 px; drawer_mono_s1's bottom drawers -1.5 / -3.0 px in y (IoU 0.870 -> 0.935 and
0.687 -> 0.794 if shifted), the same in the init-only labels: the label test there, not the
optimiser, put them low.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from video2sim.capture import read_label_map
from video2sim.metrics import mask_iou, match_parts


def best_shift(gt: np.ndarray, pred: np.ndarray, max_shift: float, step: float) -> tuple[float, float, float]:
    """(IoU, dx, dy) of the shift of bool mask pred [H, W] that overlaps bool gt [H, W] best."""
    P = pred.astype(np.float32)
    h, w = gt.shape
    best = (mask_iou(gt, pred), 0.0, 0.0)
    for dy in np.arange(-max_shift, max_shift + 1e-9, step):
        for dx in np.arange(-max_shift, max_shift + 1e-9, step):
            moved = cv2.warpAffine(P, np.float32([[1, 0, dx], [0, 1, dy]]), (w, h), flags=cv2.INTER_LINEAR) > 0.5
            iou = mask_iou(gt, moved)
            if iou > best[0] + 1e-9:
                best = (iou, float(dx), float(dy))
    return best


def _part_ids(labels: np.ndarray) -> list[int]:
    return [int(k) for k in np.unique(labels) if k > 0]


def scene_offsets(run: Path, capture: Path, max_shift: float, step: float) -> list[dict]:
    gt = read_label_map(capture / "masks" / "00000.png")
    pred = read_label_map(run / "segmentation" / "00000.png")
    out = []
    for g, (p, iou) in match_parts(gt, pred, _part_ids(gt), _part_ids(pred)).items():  # as `video2sim eval` matches them
        shifted, dx, dy = best_shift(gt == g, pred == p, max_shift, step)
        out.append({"gt": g, "pred": p, "iou": iou, "dx": dx, "dy": dy, "iou_shifted": shifted})
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path)
    ap.add_argument("captures", type=Path)
    ap.add_argument("--max-shift", type=float, default=3.0, help="px")
    ap.add_argument("--step", type=float, default=0.5, help="px")
    args = ap.parse_args()
    if not args.runs.is_dir() or not args.captures.is_dir():
        raise SystemExit("label_offsets: RUNS and CAPTURES must be folders (a bench's OUT/runs/NAME and OUT/captures)")
    for run in sorted(p for p in args.runs.iterdir() if (p / "segmentation" / "00000.png").exists()):
        capture = args.captures / run.name
        if not (capture / "masks").is_dir():
            print(f"{run.name}: no capture with masks at {capture}, skipped")
            continue
        for o in scene_offsets(run, capture, args.max_shift, args.step):
            print(f"{run.name:28s} gt {o['gt']} pred {o['pred']}: IoU {o['iou']:.3f}, shifted dx {o['dx']:+.1f} "
                  f"dy {o['dy']:+.1f} px -> {o['iou_shifted']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
