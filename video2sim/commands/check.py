"""`video2sim check ASSET_DIR --capture CAPTURE [--analysis ANALYSIS_DIR]`: replay the
exported joints in MuJoCo against the video, physics sanity, cross-simulator agreement
(DESIGN.md "Simulation check"). Writes ASSET_DIR/sim_check.json and replay.mp4; exits 1
with one line per failure when a check fails (2 on bad input)."""

from __future__ import annotations

import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")


def register(sub) -> None:
    p = sub.add_parser("check", help="replay the asset's joints in MuJoCo against the video; cross-simulator checks")
    p.add_argument("asset", help="asset folder written by `video2sim export`")
    p.add_argument("--capture", required=True, help="the capture the asset was made from")
    p.add_argument("--analysis", help="analysis folder (joint values + segmentation); default: ground_truth.json")
    p.add_argument("--out", help="sim_check.json path (default ASSET_DIR/sim_check.json)")
    p.add_argument("--video", help="replay video path (default next to sim_check.json, replay.mp4)")
    p.add_argument("--no-video", action="store_true", help="skip the replay video")
    p.add_argument("--renderer", default="auto", choices=("auto", "gl", "raycast"),
                   help="MuJoCo OpenGL renderer (MUJOCO_GL=egl) or mj_multiRay ray casting; auto falls back")
    p.add_argument("--iou-min", type=float, default=None, help="mean replay IoU per moving link (default 0.9)")
    p.add_argument("--skip-physics", action="store_true", help="skip the physics sanity checks")
    p.add_argument("--skip-cross-sim", action="store_true", help="skip PyBullet / yourdfpy / USD agreement")
    p.set_defaults(func=run)


def run(args) -> int:
    from sim_checks import CheckConfig, run_check
    from video2sim.errors import UserError

    cfg = CheckConfig()
    cfg.replay.renderer = args.renderer
    cfg.replay.video = not args.no_video
    cfg.run_physics = not args.skip_physics
    cfg.run_cross_sim = not args.skip_cross_sim
    if args.iou_min is not None:
        if not 0 < args.iou_min <= 1:
            raise UserError(f"--iou-min {args.iou_min} is not in (0, 1]: pass e.g. 0.9")
        cfg.replay.iou_mean_min = args.iou_min
    rep = run_check(args.asset, args.capture, args.analysis, cfg, out_json=args.out, video_path=args.video)
    links = rep["replay"]["links"]
    ious = ", ".join(f"{n} {s['iou_mean']:.3f}" for n, s in links.items() if s.get("iou_mean") is not None)
    status = "passed" if rep["passed"] else "FAILED"
    print(f"check {status}: replay IoU {ious or 'n/a'} ({rep['replay']['frames']} frames, "
          f"{rep['replay']['backend']}, {rep['timing']['replay_s']:.1f} s); wrote {rep['sim_check_json']}")
    for line in rep["failures"]:
        print(f"FAIL {line}", file=sys.stderr)
    return 0 if rep["passed"] else 1
