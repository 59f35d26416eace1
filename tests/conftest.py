import os
import sys
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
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
