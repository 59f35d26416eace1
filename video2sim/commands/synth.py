"""`video2sim synth`: render a procedural articulated scene as a capture with ground truth."""

from __future__ import annotations

import time

from video2sim.errors import UserError


def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise UserError(f"--size {text!r} is not WxH: write e.g. --size 256x192") from None
    return w, h


def register(sub) -> None:
    from video2sim.synth import CATEGORIES
    from video2sim.synth.degrade import DEPTH_MODES

    p = sub.add_parser("synth", help="render a synthetic articulated scene (capture + ground truth)")
    p.add_argument("--category", required=True, choices=sorted(CATEGORIES), metavar="C",
                   help=f"one of: {' '.join(CATEGORIES)}")
    p.add_argument("--out", required=True, help="capture folder to write")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--size", default="256x192", help="WxH (default 256x192)")
    p.add_argument("--depth", default="sensor", choices=DEPTH_MODES,
                   help="exact | sensor (RGB-D noise) | mono (monocular-estimate errors); see video2sim/synth/degrade.py")
    p.add_argument("--pose-noise", action="store_true", help="perturb the written camera poses like estimated ones")
    p.add_argument("--slow", action="store_true", help="open the parts less than half as far (slow opening)")
    p.add_argument("--mono-off", default="", metavar="STEPS",
                   help="with --depth mono: comma-separated steps of its error model to leave out "
                        "(blur, waves, drift, noise; see video2sim/synth/degrade.py)")
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    p.set_defaults(func=run)


def run(args) -> int:
    from video2sim.synth import SynthOptions, synthesize

    w, h = parse_size(args.size)
    off = tuple(x.strip() for x in args.mono_off.split(",") if x.strip())
    opts = SynthOptions(args.category, args.seed, args.frames, w, h, args.depth, args.pose_noise, args.slow, off)
    without = f" without {'+'.join(off)}" if off else ""
    t0 = time.perf_counter()
    out = synthesize(opts, args.out, overwrite=args.force)
    print(f"wrote {out} ({args.frames} frames, {w}x{h}, depth={args.depth}{without}) in {time.perf_counter() - t0:.1f} s")
    return 0
