"""`video2sim run INPUT --out DIR`: analysis -> asset -> sim check -> report, resumable
(see video2sim/run.py for the folder layout and the rule for skipping finished stages)."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")


def register(sub) -> None:
    from video2sim.commands.analyze import add_input_options

    p = sub.add_parser("run", help="input -> analysis -> URDF/MJCF/USD/SDF asset -> sim check -> report.html")
    p.add_argument("input", help="a transforms.json capture folder, a Stray Scanner or Polycam folder, a Record3D "
                                 ".r3d, a video file or an image folder")
    p.add_argument("--out", required=True, help="run folder (analysis/, asset/, report.html, run.json, DONE)")
    p.add_argument("--preset", choices=("fast", "paper"), default=None,
                   help="optimisation preset (default: fast on CPU, paper on CUDA)")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="where the optimisation runs")
    p.add_argument("--iterations", type=int, help="override the preset's iteration count")
    p.add_argument("--init-only", action="store_true", help="skip the 2DGS optimisation (faster, less accurate)")
    p.add_argument("--flow-model", help="optional RAFT-style ONNX flow model (default: OpenCV DIS)")
    p.add_argument("--estimate-poses", action="store_true",
                   help="analyze --estimate-poses: estimate the camera poses instead of using the capture's")
    p.add_argument("--no-parallel-slides", action="store_true",
                   help="keep each slide's own direction (analyze --no-parallel-slides)")
    p.add_argument("--no-parallel-hinges", action="store_true",
                   help="start each hinge from its own direction (analyze --no-parallel-hinges)")
    p.add_argument("--formats", default="urdf,mjcf,usd,sdf", help="asset formats to write")
    p.add_argument("--collision", default="coacd", choices=("coacd", "vhacd", "hull"),
                   help="convex decomposition of the collision meshes (hull is fastest)")
    p.add_argument("--iou-min", type=float, help="mean replay IoU per moving link the check demands (default 0.9)")
    p.add_argument("--force", action="store_true", help="recompute every stage, even those up to date")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    add_input_options(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from video2sim.commands.analyze import input_options
    from video2sim.run import RunOptions, run_pipeline

    inputs = input_options(args)
    opts = RunOptions(init_only=args.init_only, preset=args.preset, device=args.device, iterations=args.iterations,
                      flow_model=args.flow_model, estimate_poses=args.estimate_poses,
                      parallel_slides=not args.no_parallel_slides, parallel_hinges=not args.no_parallel_hinges,
                      formats=args.formats,
                      collision=args.collision,
                      iou_min=args.iou_min, input_options=inputs, progress=not args.quiet)
    res = run_pipeline(args.input, args.out, opts, force=args.force)
    if res.check_passed:
        print(f"run finished: sim check passed; report {res.report.resolve()}")
        return 0
    print(f"run finished but the sim check FAILED ({len(res.failures)} failure(s), listed in the report); "
          f"report {res.report.resolve()}")
    return 1
