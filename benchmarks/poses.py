"""Pose-estimation benchmark: mean / max camera pose error per category on synthetic captures.

For each category a capture is synthesised (sensor depth, 128x96 by default), poses are estimated
with the capture's ground-truth part masks as the ignore masks, and compared with
``camera_to_world_true`` relative to frame 0 (video2sim.poses.pose_errors).

    python benchmarks/poses.py                       # all categories, ICP and PnP, 20 frames
    python benchmarks/poses.py --categories cabinet drawer --methods icp --frames 30 --size 256x192

Keep the default run under ~3 minutes on two cores.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from video2sim.capture import load_transforms
from video2sim.geometry import GL_TO_CV
from video2sim.poses import estimate_poses_rgb, estimate_poses_rgbd, pose_errors
from video2sim.synth import CATEGORIES, SynthOptions, synthesize


def run(categories, methods, frames, size, seed, depth, work: Path) -> list[dict]:
    w, h = size
    rows = []
    for cat in categories:
        t0 = time.time()
        cap = load_transforms(synthesize(SynthOptions(cat, seed=seed, frames=frames, width=w, height=h, depth=depth),
                                         work / cat, overwrite=True, progress=False))
        synth_s = time.time() - t0
        gt = np.asarray(cap.ground_truth["camera_to_world_true"]) @ GL_TO_CV
        images = [cap.image(i) for i in range(cap.num_frames)]
        depths = [cap.depth(i) for i in range(cap.num_frames)]
        masks = [cap.gt_mask(i) > 0 for i in range(cap.num_frames)]
        for m in methods:
            t0 = time.time()
            if m == "icp":
                res = estimate_poses_rgbd(images, depths, cap.K, masks, gt[0])
            else:
                res = estimate_poses_rgb(images, cap.K, depths, masks, gt[0])
            rot, tr = pose_errors(res.c2w_cv, gt)
            rows.append({"category": cat, "method": m, "frames": frames, "size": f"{w}x{h}",
                         "rot_mean_deg": float(rot[1:].mean()), "rot_max_deg": float(rot.max()),
                         "trans_mean_mm": float(tr[1:].mean() * 1000), "trans_max_mm": float(tr.max() * 1000),
                         "keyframes": len(res.keyframes), "seconds": time.time() - t0, "synth_s": synth_s})
            r = rows[-1]
            print(f"{cat:11s} {m:4s} rot mean {r['rot_mean_deg']:.3f} max {r['rot_max_deg']:.3f} deg | "
                  f"trans mean {r['trans_mean_mm']:.2f} max {r['trans_max_mm']:.2f} mm | "
                  f"{r['keyframes']} kf | {r['seconds']:.1f} s", flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--categories", nargs="+", default=list(CATEGORIES))
    ap.add_argument("--methods", nargs="+", default=["icp", "pnp"], choices=["icp", "pnp"])
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--size", default="128x96")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--depth", default="sensor", choices=["exact", "sensor"])
    ap.add_argument("--json", type=Path, help="also write the rows as JSON here")
    a = ap.parse_args()
    w, h = (int(v) for v in a.size.lower().split("x"))
    t0 = time.time()
    with tempfile.TemporaryDirectory(prefix="v2s_posebench_") as tmp:
        rows = run(a.categories, a.methods, a.frames, (w, h), a.seed, a.depth, Path(tmp))
    for m in a.methods:
        sel = [r for r in rows if r["method"] == m]
        print(f"ALL         {m:4s} rot mean {np.mean([r['rot_mean_deg'] for r in sel]):.3f} "
              f"max {max(r['rot_max_deg'] for r in sel):.3f} deg | trans mean "
              f"{np.mean([r['trans_mean_mm'] for r in sel]):.2f} max {max(r['trans_max_mm'] for r in sel):.2f} mm")
    print(f"total {time.time() - t0:.0f} s")
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
