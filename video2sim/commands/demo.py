"""`video2sim demo`: `video2sim run` on the shipped sample capture (samples/cabinet: a
cabinet with a hinged door and a drawer, 40 frames 256x192, sensor-like depth): inspect the
sample, then analysis (fast preset, CPU) -> URDF/MJCF/USD/SDF asset -> sim check ->
report.html, and print where the report is. Resumable like `run`: a second call reuses the
finished stages."""

from __future__ import annotations

from pathlib import Path

SAMPLE = Path(__file__).resolve().parents[2] / "samples" / "cabinet"


def register(sub) -> None:
    p = sub.add_parser("demo", help="the pipeline on the shipped sample capture (samples/cabinet)")
    p.add_argument("--capture", default=str(SAMPLE), help="capture folder (default: the shipped sample)")
    p.add_argument("--out", default="demo_out", help="where to write the results")
    p.add_argument("--inspect-only", action="store_true", help="only print the sample and write its contact sheet")
    p.add_argument("--collision", default="coacd", choices=("coacd", "vhacd", "hull"),
                   help="convex decomposition of the collision meshes")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def _inspect(cap, out: Path | None) -> None:
    """Print the sample; with ``out``, also write its contact sheet there."""
    import numpy as np

    from video2sim.preview import contact_sheet

    print(f"capture {cap.root}: {cap.num_frames} frames {cap.width}x{cap.height}, "
          f"fx {cap.K[0, 0]:.1f}, poses {'yes' if cap.c2w_gl is not None else 'no'}")
    d0 = cap.depth(0)
    print(f"depth frame 0: {np.count_nonzero(d0)} valid pixels, {d0[d0 > 0].min():.2f}-{d0.max():.2f} m")
    gt = cap.ground_truth
    if gt:
        print(f"ground truth ({gt['category']}, depth={gt['depth_mode']}):")
        for p in gt["parts"]:
            rng = (f"{np.degrees(max(p['rotation'], key=abs)):.1f} deg" if p["motion_type"] != "T"
                   else f"{100 * max(p['translation'], key=abs):.1f} cm")
            print(f"  part {p['id']} {p['name']:<8} {p['motion_type']:<2} axis {np.round(p['axis_direction'], 3).tolist()} "
                  f"through {np.round(p['axis_point'], 3).tolist()}, moves {rng}, "
                  f"{int((cap.gt_mask(0) == p['id']).sum())} px at frame 0")
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        sheet = contact_sheet(cap, out / "sample_preview.png")
        print(f"wrote {sheet} (rows: frames, part masks, depth)")


def run(args) -> int:
    from video2sim.capture import load_transforms
    from video2sim.run import RunOptions, run_pipeline

    cap = load_transforms(args.capture)
    out = Path(args.out)
    print("== the sample")
    _inspect(cap, out if args.inspect_only else None)
    if args.inspect_only:
        return 0
    print(f"\n== video2sim run {cap.root} --out {out}")
    res = run_pipeline(cap.root, out, RunOptions(collision=args.collision, progress=not args.quiet))
    verdict = "passed" if res.check_passed else "FAILED: " + "; ".join(res.failures)
    print(f"\nsim check {verdict}")
    print(f"report: {res.report.resolve()}  (open it in a browser; the asset is in {out / 'asset'})")
    return 0 if res.check_passed else 1
