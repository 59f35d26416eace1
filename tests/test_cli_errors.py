"""Bad input gives one clear line naming the fix; a failed synth leaves no folder."""

import json
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from video2sim.capture import load_transforms, write_depth_png
from video2sim.errors import UserError


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "video2sim.cli", *args], capture_output=True, text=True)


def test_synth_refuses_to_overwrite_and_names_the_fix(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "keep.txt").write_text("mine")
    proc = _cli("synth", "--category", "laptop", "--out", str(tmp_path / "x"), "--frames", "2", "--size", "64x48")
    assert proc.returncode == 2
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and "--force" in err[0]
    assert (tmp_path / "x" / "keep.txt").read_text() == "mine"


def test_bad_size_is_one_line(tmp_path):
    proc = _cli("synth", "--category", "laptop", "--out", str(tmp_path / "y"), "--size", "big")
    assert proc.returncode == 2 and "WxH" in proc.stderr and "Traceback" not in proc.stderr


def test_failed_synth_leaves_no_output(tmp_path, monkeypatch):
    from video2sim.synth import SynthOptions, render, synthesize

    def boom(*a, **k):
        raise RuntimeError("renderer died")

    monkeypatch.setattr(render, "_render_capture", boom)
    with pytest.raises(RuntimeError):
        synthesize(SynthOptions("laptop", frames=2, width=64, height=48), tmp_path / "cap", progress=False)
    assert list(tmp_path.iterdir()) == []


def test_capture_reader_errors(tmp_path):
    with pytest.raises(UserError, match="transforms.json"):
        load_transforms(tmp_path)  # empty folder
    (tmp_path / "transforms.json").write_text(json.dumps({"fl_x": 100, "frames": []}))
    with pytest.raises(UserError, match="intrinsics"):
        load_transforms(tmp_path)


def test_depth_scale_and_size_checks(tmp_path):
    img = np.zeros((48, 64, 3), np.uint8)
    Image.fromarray(img).save(tmp_path / "f.png")
    write_depth_png(tmp_path / "d.png", np.full((48, 64), 1.234), scale=0.0001)
    write_depth_png(tmp_path / "bad.png", np.full((40, 64), 1.0))
    meta = {"fl_x": 50, "fl_y": 50, "cx": 32, "cy": 24, "w": 64, "h": 48, "depth_unit_scale_factor": 0.0001,
            "frames": [{"file_path": "f.png", "depth_file_path": "d.png"},
                       {"file_path": "f.png", "depth_file_path": "bad.png"}]}
    (tmp_path / "transforms.json").write_text(json.dumps(meta))
    cap = load_transforms(tmp_path)
    assert cap.depth(0) == pytest.approx(np.full((48, 64), 1.234), abs=1e-4)
    assert cap.c2w_gl is None
    with pytest.raises(UserError, match="resample depth"):
        cap.depth(1)
