import os
import sys
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ.get("PYTEST_XDIST_WORKER"):  # two workers share the two cores: one thread each (set before numpy/torch load)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("VIDEO2SIM_SPLAT_THREADS", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))


def _synth(root: Path, category: str, **kw) -> Path:
    from video2sim.synth import SynthOptions, synthesize

    opts = SynthOptions(category, **kw)
    name = f"{category}_{kw.get('depth', 'sensor')}_{kw.get('seed', 0)}_{kw.get('frames', 60)}"
    return synthesize(opts, root / name, overwrite=True, progress=False)


@pytest.fixture(scope="session")
def synth_capture(tmp_path_factory):
    """Factory: synth_capture(category, **SynthOptions fields) -> capture folder (cached per session)."""
    root = tmp_path_factory.mktemp("captures")
    cache: dict = {}

    def make(category: str, **kw) -> Path:
        key = (category, tuple(sorted(kw.items())))
        if key not in cache:
            cache[key] = _synth(root, category, **kw)
        return cache[key]

    return make


@pytest.fixture(scope="session")
def door30(synth_capture):
    """The small door capture (30 frames 160x120, sensor depth, seed 0) with its ground-truth
    hinge: namespace(cap, gt, d [3], q [3], phi [N], clouds [N] of icp.frame_cloud)."""
    import json
    from types import SimpleNamespace

    import numpy as np

    from video2sim.capture import load_transforms
    from video2sim.icp import frame_cloud

    cap_dir = synth_capture("door", frames=30, width=160, height=120, depth="sensor", seed=0)
    cap = load_transforms(cap_dir)
    gt = json.loads((cap_dir / "ground_truth.json").read_text())["parts"][0]
    clouds = [frame_cloud(cap.depth(i), cap.K, cap.c2w_cv[i]) for i in range(cap.num_frames)]
    return SimpleNamespace(cap=cap, gt=gt, d=np.array(gt["axis_direction"]), q=np.array(gt["axis_point"]),
                           phi=np.array(gt["rotation"]), clouds=clouds)
