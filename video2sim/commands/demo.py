"""`video2sim demo`: the shipped sample capture, end to end as far as the pipeline goes.

Today it inspects the sample: frames, ground-truth parts and joints, and a contact sheet
of frames, part masks and depth. (`run` on the sample takes over once the analysis lands.)"""

from __future__ import annotations

from pathlib import Path

SAMPLE = Path(__file__).resolve().parents[2] / "samples" / "cabinet"


def register(sub) -> None:
    p = sub.add_parser("demo", help="inspect the shipped sample capture (samples/cabinet)")
    p.add_argument("--capture", default=str(SAMPLE), help="capture folder (default: the shipped sample)")
    p.add_argument("--out", default="demo_out", help="where to write the preview")
    p.set_defaults(func=run)


def run(args) -> int:
    import numpy as np

    from video2sim.capture import load_transforms
    from video2sim.preview import contact_sheet

    cap = load_transforms(args.capture)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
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
    return 0
