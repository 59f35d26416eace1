"""`video2sim demo`: the pipeline on the shipped sample capture, as far as it goes today.

1. inspect the sample (frames, ground-truth parts, a contact sheet of frames/masks/depth);
2. `analyze --init-only` and `eval` against the sample's ground truth (the measured state
   of the analysis);
3. `export --from-ground-truth` (URDF, MJCF, USD, SDF) and `check` (MuJoCo replay against the
   video, physics, cross-simulator agreement) — the asset path, independent of the analysis.
(`run` on the sample replaces this once the full analysis lands.)"""

from __future__ import annotations

from pathlib import Path

SAMPLE = Path(__file__).resolve().parents[2] / "samples" / "cabinet"


def register(sub) -> None:
    p = sub.add_parser("demo", help="the pipeline on the shipped sample capture (samples/cabinet)")
    p.add_argument("--capture", default=str(SAMPLE), help="capture folder (default: the shipped sample)")
    p.add_argument("--out", default="demo_out", help="where to write the results")
    p.add_argument("--inspect-only", action="store_true", help="only print the sample and write its contact sheet")
    p.set_defaults(func=run)


def _inspect(cap, out: Path) -> None:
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
    sheet = contact_sheet(cap, out / "sample_preview.png")
    print(f"wrote {sheet} (rows: frames, part masks, depth)")


def run(args) -> int:
    from video2sim.capture import load_transforms
    from video2sim.cli import main

    cap = load_transforms(args.capture)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print("== 1/3 the sample")
    _inspect(cap, out)
    if args.inspect_only:
        return 0
    print("\n== 2/3 analysis (init only) and its score against the ground truth")
    rc = main(["analyze", str(cap.root), "--out", str(out / "analysis"), "--init-only", "--quiet"])
    if rc == 0:
        main(["eval", str(out / "analysis"), str(cap.root)])
    print("\n== 3/3 asset from the ground-truth joints, replayed in MuJoCo against the video")
    rc = main(["export", "--from-ground-truth", str(cap.root), "--out", str(out / "asset"), "--collision", "hull",
               "--force"])
    if rc != 0:
        return rc
    rc = main(["check", str(out / "asset"), "--capture", str(cap.root)])
    print(f"\nresults in {out}/: sample_preview.png, analysis/, asset/ (model.urdf, model.xml, model.usda, "
          f"model.sdf, sim_check.json, replay video)")
    return rc
