"""`video2sim analyze CAPTURE --out DIR [--init-only] [--preset fast|paper] [--device cpu|cuda]`
(+ the ablation flags of the paper's Tables 2-3)."""

from __future__ import annotations

import time
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("analyze", help="find the moving parts and their joints in a capture")
    p.add_argument("capture", help="input: a transforms.json capture folder, a Stray Scanner or Polycam folder, a "
                                   "Record3D .r3d, a video file or an image folder (converted next to --out)")
    p.add_argument("--out", required=True, help="output folder (analysis.json, segmentation/, gaussians.npz)")
    p.add_argument("--init-only", action="store_true", help="stop after the axis initialisation (no 2DGS optimisation)")
    p.add_argument("--preset", choices=("fast", "paper"), default=None,
                   help="optimisation preset (default: fast on CPU, paper on CUDA)")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="where the optimisation runs")
    p.add_argument("--iterations", type=int, help="override the preset's iteration count")
    p.add_argument("--seed", type=int, help="the optimisation's random seed (frame-pair sampling; default 0): "
                                            "bench several to see the run-to-run spread")
    p.add_argument("--no-axis-init", action="store_true", help="ablation: start every part from a default axis")
    p.add_argument("--no-rend-loss", action="store_true", help="ablation: drop the rendering loss")
    p.add_argument("--no-normal-loss", action="store_true", help="ablation: drop the normal loss")
    p.add_argument("--no-motion-loss", action="store_true", help="ablation: drop the motion loss")
    p.add_argument("--no-depth-loss", action="store_true",
                   help="ablation: drop the depth loss (not in the paper; monocular-like depth only: "
                        "OptimConfig.lambda_depth_mono)")
    p.add_argument("--no-parallel-slides", action="store_true",
                   help="keep each slide's own direction (by default slides that agree within 5 deg share their "
                        "mean direction: video2sim/parallel.py)")
    p.add_argument("--no-parallel-hinges", action="store_true",
                   help="start each hinge from its own direction (by default hinges that agree within 5 deg start "
                        "the optimisation from their mean direction: video2sim/parallel.py)")
    p.add_argument("--flow-model", help="optional RAFT-style ONNX flow model (default: OpenCV DIS)")
    p.add_argument("--estimate-poses", action="store_true",
                   help="estimate the camera poses (RGB-D ICP, moving parts masked out after segmentation) instead "
                        "of using the capture's; anchored at the capture's frame-0 pose, so the axes stay in its "
                        "world frame (captures without poses are always estimated, world = frame 0's camera, z up)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    add_input_options(p)
    p.set_defaults(func=run)


INPUT_OPTIONS = ("intrinsics", "fov", "depth_model", "depth_kind", "max_frames")


def add_input_options(p) -> None:
    """The options of inputs that must be converted (videos, image folders); `run` shares them."""
    g = p.add_argument_group("video / image-folder inputs (see video2sim/loaders/video.py)")
    g.add_argument("--intrinsics", help="fx,fy,cx,cy in pixels (pixel centres at +0.5)")
    g.add_argument("--fov", type=float, help="horizontal field of view in degrees, instead of --intrinsics")
    g.add_argument("--depth-model", help="ONNX depth model (Depth-Anything-V2 style) for inputs without depth")
    g.add_argument("--depth-kind", choices=("disparity", "metric"), help="what the depth model outputs")
    g.add_argument("--max-frames", type=int, help="use at most this many frames of a converted input")


def input_options(args) -> dict:
    return {k: getattr(args, k) for k in INPUT_OPTIONS if getattr(args, k) is not None}


def _open_input(args):
    """Any supported input -> a Capture (converted inputs are cached beside --out)."""
    from video2sim.loaders import open_capture

    opts = input_options(args)
    work = Path(args.out).resolve().parent / ".video2sim_inputs"
    return open_capture(args.capture, work_dir=work, **opts)


def run(args) -> int:
    from dataclasses import replace

    from video2sim.analyze import InitConfig, analyze_init_only, write_analysis
    from video2sim.errors import UserError

    t0 = time.perf_counter()
    cap = _open_input(args)
    init_cfg = InitConfig(flow_model=args.flow_model, estimate_poses=args.estimate_poses)
    init_cfg = replace(init_cfg, parallel=replace(init_cfg.parallel, enabled=not args.no_parallel_slides,
                                                   hinges=not args.no_parallel_hinges))
    if args.init_only:
        res = analyze_init_only(cap, init_cfg, progress=not args.quiet)
        write_analysis(res, Path(args.out), {"wall_s": time.perf_counter() - t0}, capture=cap.root)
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
        if args.no_depth_loss:
            overrides.update(lambda_depth=0.0, lambda_depth_mono=None)
        if args.iterations is not None:
            if args.iterations < 1:
                raise UserError("--iterations must be at least 1")
            overrides["iterations"] = args.iterations
        if args.seed is not None:
            overrides["seed"] = args.seed
        name = args.preset or ("paper" if args.device == "cuda" else "fast")
        _, res = analyze_full(cap.root, Path(args.out), name, not args.quiet,
                              init_cfg, **overrides)
        parts = res.parts
        if not parts:
            print("every part was pruned as not moving (analysis.json lists none)")
    for k, pm in enumerate(parts, start=1):
        print(f"part {k}: {pm.motion_type} axis {pm.direction.round(3).tolist()} through {pm.point.round(3).tolist()}"
              f" pitch {pm.pitch}")
    print(f"wrote {args.out} in {time.perf_counter() - t0:.1f} s")
    return 0
