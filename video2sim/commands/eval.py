"""`video2sim eval PRED_DIR CAPTURE`: the paper's metrics for one prediction."""

from __future__ import annotations

import json
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("eval", help="score an analysis against a synthetic capture's ground truth")
    p.add_argument("pred", help="analysis folder (analysis.json + segmentation/)")
    p.add_argument("capture", help="synthetic capture folder (with ground_truth.json)")
    p.add_argument("--json", help="where to write the results (default PRED/eval.json)")
    p.set_defaults(func=run)


def run(args) -> int:
    from video2sim.metrics import evaluate_scene, format_table, summarize

    res = evaluate_scene(args.pred, args.capture)
    summary = summarize([res])
    for p in res["parts"]:
        ae = "-" if p["ae_deg"] is None else f"{p['ae_deg']:.3f}"
        pe = "-" if p["pe_cm"] is None else f"{p['pe_cm']:.3f}"
        print(f"part {p['gt_id']} {p['name']:<10} {p['gt_type']:>2} -> pred {p['pred_id']} {p['pred_type']}: "
              f"IoU {p['iou']:.3f}  AE {ae} deg  PE {pe} cm")
    print(format_table(summary))
    out = Path(args.json) if args.json else Path(args.pred) / "eval.json"
    out.write_text(json.dumps({"scene": res, "summary": summary}, indent=1))
    print(f"wrote {out}")
    return 0
