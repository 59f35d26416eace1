"""`video2sim analyze CAPTURE --out DIR [--init-only]`."""

from __future__ import annotations

import time
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("analyze", help="find the moving parts and their joints in a capture")
    p.add_argument("capture", help="capture folder (transforms.json)")
    p.add_argument("--out", required=True, help="output folder (analysis.json, segmentation/)")
    p.add_argument("--init-only", action="store_true", help="stop after the axis initialisation (no 2DGS optimisation)")
    p.add_argument("--flow-model", help="optional RAFT-style ONNX flow model (default: OpenCV DIS)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def run(args) -> int:
    from video2sim.analyze import InitConfig, run_init, write_analysis
    from video2sim.capture import load_transforms
    from video2sim.errors import UserError

    if not args.init_only:
        raise UserError("the 2DGS optimisation is not available yet: pass --init-only")
    t0 = time.perf_counter()
    cap = load_transforms(args.capture)
    res = run_init(cap, InitConfig(flow_model=args.flow_model), progress=not args.quiet)
    if not res.parts:
        raise UserError("no moving part found: open the part further, or check depth and poses")
    write_analysis(res, Path(args.out), {"wall_s": time.perf_counter() - t0}, capture=Path(args.capture))
    for k, pm in enumerate(res.parts, start=1):
        print(f"part {k}: {pm.motion_type} axis {pm.direction.round(3).tolist()} through {pm.point.round(3).tolist()}"
              f" pitch {pm.pitch}")
    print(f"wrote {args.out} in {time.perf_counter() - t0:.1f} s")
    return 0
