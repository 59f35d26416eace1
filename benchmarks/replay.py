"""Replay timing (issue acceptance: 60 frames at 256x192 in <= 20 s).

    python benchmarks/replay.py [--category cabinet] [--frames 60] [--size 256x192] [--renderer auto]
                                [--mesh gt|fused] [--keep DIR]

Synthesises a capture, exports an asset from its ground truth (``--mesh gt``: the
ground-truth meshes, fast; ``fused``: `video2sim export --from-ground-truth --collision
hull`, the real meshing path), then times the kinematic replay (model load, joint
setting, depth + segmentation + colour render per frame, mask/depth comparison, video
frames) and prints it with the per-link IoU.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--category", default="cabinet")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--size", default="256x192")
    ap.add_argument("--renderer", default="auto", choices=("auto", "gl", "raycast"))
    ap.add_argument("--mesh", default="gt", choices=("gt", "fused"))
    ap.add_argument("--keep", help="folder to keep the capture and asset in")
    a = ap.parse_args()
    from sim_check_helpers import gt_mesh_model, write_asset
    from sim_checks.config import ReplayConfig
    from sim_checks.observations import check_mapping, load_asset, load_observations
    from sim_checks.replay import replay
    from video2sim.synth import SynthOptions, synthesize

    W, H = (int(v) for v in a.size.lower().split("x"))
    root = Path(a.keep) if a.keep else Path(tempfile.mkdtemp(prefix="v2s_replay_bench."))
    cap = synthesize(SynthOptions(a.category, frames=a.frames, width=W, height=H), root / "capture",
                     overwrite=True, progress=False)
    asset = root / "asset"
    if a.mesh == "gt":
        write_asset(gt_mesh_model(cap), asset)
    else:
        subprocess.run([sys.executable, "-m", "video2sim.cli", "export", "--from-ground-truth", str(cap), "--out",
                        str(asset), "--collision", "hull", "--force"], check=True)
    info, obs = load_asset(asset), load_observations(cap)
    check_mapping(info, obs)
    t0 = time.perf_counter()
    rep = replay(info, obs, ReplayConfig(renderer=a.renderer), want_video=True)
    wall = time.perf_counter() - t0
    ious = ", ".join(f"{n} {s['iou_mean']:.3f}" for n, s in rep["links"].items() if s.get("iou_mean") is not None)
    print(f"replay {a.category} {a.frames} frames {W}x{H} ({a.mesh} meshes, {rep['backend']}): {wall:.2f} s "
          f"(render {rep['timing']['render_s']:.2f} s, {1e3 * rep['timing']['render_s'] / a.frames:.1f} ms/frame "
          f"for depth+segmentation+colour); IoU {ious}; budget 20 s: {'OK' if wall <= 20 else 'OVER'}")
    return 0 if wall <= 20 else 1


if __name__ == "__main__":
    sys.exit(main())
