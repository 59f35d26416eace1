"""Evaluation metrics of DESIGN.md "Metrics" (the paper's Sec. 5.2).

Predicted parts are matched to ground-truth parts by Hungarian matching on frame-0 mask
IoU (pairs with IoU 0 are not matches).
- IOU: mean over ground-truth parts of the matched part's frame-0 mask IoU (unmatched: 0).
  ``iou_video`` is the same over all frames (sum of intersections / sum of unions).
- TA: fraction of ground-truth parts whose matched part has the right motion type
  (unmatched: wrong).
- AE: sign-free angle between predicted and true axis directions, degrees, over matched parts.
- PE: distance between the predicted and true axis lines, cm, over matched parts whose true
  type is R or RT.
- FP: predicted parts matched to no ground-truth part.
Aggregates are means over parts (the paper's ablation tables), per category and overall.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

from video2sim.capture import load_transforms, read_label_map
from video2sim.errors import UserError


def axis_angle_deg(d_pred, d_true) -> float:
    """Sign-free angle between two directions, degrees: min(theta, 180 - theta)."""
    a = np.asarray(d_pred, float)
    b = np.asarray(d_true, float)
    c = abs(float(a @ b) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(min(1.0, c)))


def line_distance(p1, d1, p2, d2) -> float:
    """Shortest distance between the lines p1 + s d1 and p2 + t d2 (same unit as the points)."""
    p1, d1, p2, d2 = (np.asarray(x, float) for x in (p1, d1, p2, d2))
    d1 = d1 / np.linalg.norm(d1)
    d2 = d2 / np.linalg.norm(d2)
    w = p2 - p1
    n = np.cross(d1, d2)
    nn = np.linalg.norm(n)
    if nn < 1e-9:  # parallel: distance of p2 from line 1
        return float(np.linalg.norm(np.cross(w, d1)))
    return float(abs(w @ n) / nn)


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 0.0


def match_parts(gt_labels: np.ndarray, pred_labels: np.ndarray, gt_ids: list[int], pred_ids: list[int]):
    """Hungarian matching on IoU. Returns {gt_id: (pred_id, iou)} for pairs with IoU > 0."""
    if not gt_ids or not pred_ids:
        return {}
    M = np.array([[mask_iou(gt_labels == g, pred_labels == p) for p in pred_ids] for g in gt_ids])
    rows, cols = linear_sum_assignment(-M)
    return {gt_ids[r]: (pred_ids[c], float(M[r, c])) for r, c in zip(rows, cols) if M[r, c] > 0}


@dataclass
class PartResult:
    scene: str
    category: str
    gt_id: int
    name: str
    gt_type: str
    pred_id: int | None
    pred_type: str | None
    iou: float
    iou_video: float
    type_ok: bool
    ae_deg: float | None
    pe_cm: float | None


def load_analysis(pred_dir: str | Path) -> dict:
    p = Path(pred_dir) / "analysis.json"
    if not p.exists():
        raise UserError(f"{pred_dir} has no analysis.json: pass the --out folder of `video2sim analyze`")
    return json.loads(p.read_text())


def evaluate_scene(pred_dir: str | Path, capture_dir: str | Path, scene: str | None = None) -> dict:
    """Per-part results and false positives of one prediction against one synthetic capture."""
    cap = load_transforms(capture_dir)
    gt = cap.ground_truth
    if gt is None:
        raise UserError(f"{capture_dir} has no ground_truth.json: eval needs a synthetic capture")
    pred = load_analysis(pred_dir)
    seg_dir = Path(pred_dir) / "segmentation"
    seg = [seg_dir / f"{i:05d}.png" for i in range(cap.num_frames)]
    if not seg[0].exists():
        raise UserError(f"{seg_dir} lacks 00000.png: the prediction must write per-frame label maps")
    pred_parts = {int(p["id"]): p for p in pred.get("parts", [])}
    gt_parts = {int(p["id"]): p for p in gt["parts"]}
    match = match_parts(cap.gt_mask(0), read_label_map(seg[0]), list(gt_parts), list(pred_parts))
    inter = {g: 0 for g in gt_parts}
    union = {g: 0 for g in gt_parts}
    for i in range(cap.num_frames):
        if not seg[i].exists():
            continue
        gl, pl = cap.gt_mask(i), read_label_map(seg[i])
        for g, (p, _) in match.items():
            inter[g] += int(np.logical_and(gl == g, pl == p).sum())
            union[g] += int(np.logical_or(gl == g, pl == p).sum())
    scene = scene or Path(capture_dir).name
    rows = []
    for g, gp in gt_parts.items():
        if g not in match:
            rows.append(PartResult(scene, gt["category"], g, gp["name"], gp["motion_type"], None, None,
                                   0.0, 0.0, False, None, None))
            continue
        pid, iou = match[g]
        pp = pred_parts[pid]
        ae = axis_angle_deg(pp["axis_direction"], gp["axis_direction"])
        pe = None
        if gp["motion_type"] in ("R", "RT") and pp.get("axis_point") is not None:
            pe = 100.0 * line_distance(pp["axis_point"], pp["axis_direction"], gp["axis_point"], gp["axis_direction"])
        rows.append(PartResult(scene, gt["category"], g, gp["name"], gp["motion_type"], pid, pp["motion_type"],
                               iou, inter[g] / union[g] if union[g] else 0.0,
                               pp["motion_type"] == gp["motion_type"], ae, pe))
    fp = len(pred_parts) - len(match)
    return {"scene": scene, "category": gt["category"], "parts": [asdict(r) for r in rows], "false_positives": fp,
            "timing": pred.get("timing", {})}


def evaluate_nothing(capture_dir: str | Path, scene: str | None = None) -> dict:
    """The score of a method that produced no analysis for a scene: every ground-truth part
    missed (IoU 0, wrong type, no axis)."""
    gt = load_transforms(capture_dir).ground_truth
    if gt is None:
        raise UserError(f"{capture_dir} has no ground_truth.json: eval needs a synthetic capture")
    rows = [asdict(PartResult(scene or Path(capture_dir).name, gt["category"], int(p["id"]), p["name"],
                              p["motion_type"], None, None, 0.0, 0.0, False, None, None)) for p in gt["parts"]]
    return {"scene": scene or Path(capture_dir).name, "category": gt["category"], "parts": rows,
            "false_positives": 0, "timing": {}}


def _mean(xs) -> float | None:
    xs = [x for x in xs if x is not None]
    return float(np.mean(xs)) if xs else None


def summarize(scenes: list[dict], group_key: str = "category") -> dict:
    """Per group (category by default) and overall ('Mean'): IOU, TA, AE, PE, FP, part count."""
    groups: dict[str, list[dict]] = {}
    fps: dict[str, int] = {}
    for s in scenes:
        keys = s.get(group_key) if isinstance(s.get(group_key), list) else [s.get(group_key)]
        for k in keys:
            groups.setdefault(k, []).extend(s["parts"])
            fps[k] = fps.get(k, 0) + s["false_positives"]
    out = {}
    all_parts = [p for s in scenes for p in s["parts"]]
    for k, parts in list(groups.items()) + [("Mean", all_parts)]:
        out[k] = {
            "IOU": _mean([p["iou"] for p in parts]),
            "IOU_video": _mean([p["iou_video"] for p in parts]),
            "TA": _mean([float(p["type_ok"]) for p in parts]),
            "AE": _mean([p["ae_deg"] for p in parts]),
            "PE": _mean([p["pe_cm"] for p in parts]),
            "FP": fps.get(k, 0) if k != "Mean" else sum(s["false_positives"] for s in scenes),
            "parts": len(parts),
            "matched": sum(p["pred_id"] is not None for p in parts),
        }
    return out


def format_table(summary: dict, title: str = "") -> str:
    """The paper's Table 1 layout: metrics as rows, categories (with part counts) as columns."""
    cols = [k for k in summary if k != "Mean"] + ["Mean"]
    head = [f"{c}*{summary[c]['parts']}" if c != "Mean" else c for c in cols]
    width = max(9, *(len(h) + 1 for h in head))
    fmt = {"IOU": "{:.3f}", "TA": "{:.3f}", "AE": "{:.3f}", "PE": "{:.3f}", "FP": "{:d}"}
    label = {"IOU": "IOU", "TA": "TA", "AE": "AE(deg)", "PE": "PE(cm)", "FP": "FP"}
    lines = [title] if title else []
    lines.append("Metric".ljust(9) + "".join(h.rjust(width) for h in head))
    for m in ("IOU", "TA", "AE", "PE", "FP"):
        cells = []
        for c in cols:
            v = summary[c][m]
            cells.append(("-" if v is None else fmt[m].format(v)).rjust(width))
        lines.append(label[m].ljust(9) + "".join(cells))
    return "\n".join(lines)
