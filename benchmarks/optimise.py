"""Optimisation benchmark from ground-truth initial states: true masks as segmentation,
true axes perturbed by --perturb degrees and --offset metres, zero joint values, true-motion
tracks. Prints axis error before/after per part, types, pitch, time per iteration and the
evidence of the type decision (the fraction of the part's loss that its rotation, its
translation and its whole motion explain at iter_judge; a component needs >= explain_min).

    python benchmarks/optimise.py CAPTURE [CAPTURE ...] [--preset fast] [--iterations N]
        [--perturb 10] [--offset 0.02] [--joint-init init|zero] [--joint-param absolute|increments]
        [--joint-scale 0.9] [--no-rend-loss --no-normal-loss --no-motion-loss]

The initial joint values (used by --joint-init init, the default) are the true ones x
--joint-scale; J0 / J is the mean per-frame joint error before / after (deg for R and RT
parts, cm for T parts).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np


def main() -> None:
    from video2sim.capture import load_transforms
    from video2sim.metrics import axis_angle_deg, line_distance
    from video2sim.optimise import optimise, preset
    from video2sim.optimise.gaussians import load_frames
    from video2sim.optimise.testing import gt_state

    ap = argparse.ArgumentParser()
    ap.add_argument("captures", nargs="+")
    ap.add_argument("--preset", default="fast")
    ap.add_argument("--iterations", type=int)
    ap.add_argument("--perturb", type=float, default=10.0)
    ap.add_argument("--offset", type=float, default=0.02)
    for flag in ("rend", "normal", "motion"):
        ap.add_argument(f"--no-{flag}-loss", action="store_true")
    ap.add_argument("--no-later-frames", action="store_true")
    ap.add_argument("--joint-init", choices=("init", "zero"))
    ap.add_argument("--joint-param", choices=("absolute", "increments"))
    ap.add_argument("--joint-scale", type=float, default=0.9)
    a = ap.parse_args()
    kw = {"use_rend": not a.no_rend_loss, "use_normal": not a.no_normal_loss, "use_motion": not a.no_motion_loss,
          "add_later_frames": not a.no_later_frames}
    kw.update({k: v for k, v in (("joint_init", a.joint_init), ("joint_param", a.joint_param)) if v})
    if a.iterations:
        kw["iterations"] = a.iterations
    cfg = preset(a.preset, **kw)
    print(f"{'scene':<28}{'part':>5} {'type':>8} {'AE0':>6} {'AE':>6} {'PE0':>6} {'PE':>6} {'J0':>6} {'J':>6} "
          "pitch(gt)        s/iter  expl R / T / motion")

    def joint_err(pm, g):  # mean per-frame error of the main joint: deg (R, RT) or cm (T)
        s = np.sign(np.dot(pm.direction, g["axis_direction"]))
        if g["motion_type"] == "T":
            return 100 * float(np.abs(s * np.asarray(pm.alpha) - np.asarray(g["translation"])).mean())
        return float(np.degrees(np.abs(s * np.asarray(pm.phi) - np.asarray(g["rotation"])).mean()))

    for path in a.captures:
        cap = load_transforms(path)
        parts, labels, tracks, gt = gt_state(cap, a.perturb, a.offset)
        for pm in parts:
            pm.phi, pm.alpha = pm.phi * a.joint_scale, pm.alpha * a.joint_scale
        t0 = time.perf_counter()
        res = optimise(load_frames(cap, labels, cfg.downscale), parts, tracks, cfg, progress=False)
        dt = time.perf_counter() - t0
        gtp = {p["id"]: p for p in gt}
        for k, g in gtp.items():
            p0 = parts[k - 1]
            ae0 = axis_angle_deg(p0.direction, g["axis_direction"])
            pe0 = 100 * line_distance(p0.point, p0.direction, g["axis_point"], g["axis_direction"])
            ev = res.stats.get("judge", {}).get(str(k), {})
            expl = " / ".join(f"{ev[x]:.2f}" for x in ("R", "T", "motion")) if ev else "-"
            j0 = joint_err(p0, g) if cfg.joint_init == "init" else joint_err(replace(p0, phi=0 * p0.phi, alpha=0 * p0.alpha), g)
            if k not in res.kept:
                print(f"{cap.root.name:<28}{k:>5} {g['motion_type'] + '->-':>8} {ae0:6.2f}  pruned  {expl}")
                continue
            pm = res.parts[res.kept.index(k)]
            ae = axis_angle_deg(pm.direction, g["axis_direction"])
            pe = 100 * line_distance(pm.point, pm.direction, g["axis_point"], g["axis_direction"])
            pe_s = f"{pe0:6.2f} {pe:6.2f}" if g["motion_type"] != "T" else f"{'-':>6} {'-':>6}"
            pitch = f"{pm.pitch:.4f}({g['pitch']:.4f})" if g.get("pitch") and pm.pitch else str(pm.pitch)
            print(f"{cap.root.name:<28}{k:>5} {g['motion_type'] + '->' + pm.motion_type:>8} {ae0:6.2f} {ae:6.2f} "
                  f"{pe_s} {j0:6.2f} {joint_err(pm, g):6.2f} {pitch:<16} {res.timing['iter_s']:.3f}   {expl}")
        print(f"  {cap.root.name}: {dt:.1f} s, {({k: v for k, v in res.stats.items() if k != 'judge'})}")


if __name__ == "__main__":
    main()
