"""`video2sim analyze CAPTURE --out DIR [--init-only] [--preset fast|paper] [--device cpu|cuda]`
(+ the ablation flags of the paper's Tables 2-3)."""

from __future__ import annotations

import time
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("analyze", help="find the moving parts and their joints in a capture")
    p.add_argument("capture", help="capture folder (transforms.json)")
    p.add_argument("--out", required=True, help="output folder (analysis.json, segmentation/, gaussians.npz)")
    p.add_argument("--init-only", action="store_true", help="stop after the axis initialisation (no 2DGS optimisation)")
    p.add_argument("--preset", choices=("fast", "paper"), default=None,
                   help="optimisation preset (default: fast on CPU, paper on CUDA)")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="where the optimisation runs")
    p.add_argument("--iterations", type=int, help="override the preset's iteration count")
    p.add_argument("--no-axis-init", action="store_true", help="ablation: start every part from a default axis")
    p.add_argument("--no-rend-loss", action="store_true", help="ablation: drop the rendering loss")
    p.add_argument("--no-normal-loss", action="store_true", help="ablation: drop the normal loss")
    p.add_argument("--no-motion-loss", action="store_true", help="ablation: drop the motion loss")
    p.add_argument("--flow-model", help="optional RAFT-style ONNX flow model (default: OpenCV DIS)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def run(args) -> int:
    from video2sim.analyze import InitConfig, run_init, write_analysis
    from video2sim.capture import load_transforms
    from video2sim.errors import UserError

    t0 = time.perf_counter()
    if args.init_only:
        cap = load_transforms(args.capture)
        res = run_init(cap, InitConfig(flow_model=args.flow_model), progress=not args.quiet)
        if not res.parts:
            raise UserError("no moving part found: open the part further, or check depth and poses")
        write_analysis(res, Path(args.out), {"wall_s": time.perf_counter() - t0}, capture=Path(args.capture))
        parts = res.parts
    else:
        from video2sim.optimise.pipeline import analyze_full

        if args.device == "cuda":
            import torch

            if not torch.cuda.is_available():
                raise UserError("--device cuda but torch sees no CUDA device: use --device cpu")
        overrides = {"device": args.device, "use_axis_init": not args.no_axis_init,
                     "use_rend": not args.no_rend_loss, "use_normal": not args.no_normal_loss,
                     "use_motion": not args.no_motion_loss}
        if args.iterations is not None:
            if args.iterations < 1:
                raise UserError("--iterations must be at least 1")
            overrides["iterations"] = args.iterations
        name = args.preset or ("paper" if args.device == "cuda" else "fast")
        _, res = analyze_full(Path(args.capture), Path(args.out), name, not args.quiet,
                              InitConfig(flow_model=args.flow_model), **overrides)
        parts = res.parts
        if not parts:
            print("every part was pruned as not moving (analysis.json lists none)")
    for k, pm in enumerate(parts, start=1):
        print(f"part {k}: {pm.motion_type} axis {pm.direction.round(3).tolist()} through {pm.point.round(3).tolist()}"
              f" pitch {pm.pitch}")
    print(f"wrote {args.out} in {time.perf_counter() - t0:.1f} s")
    return 0
