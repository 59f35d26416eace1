"""`video2sim export` end to end on the shipped synthetic cabinet (ground-truth path,
meshes fused from its sensor depth), and its failure behaviour."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from test_export import read_mujoco, read_pybullet, read_usd, step_menagerie_style
from video2sim.articulation import load_ground_truth_parts
from video2sim.cli import main

SAMPLE = Path(__file__).resolve().parents[1] / "samples" / "cabinet"


@pytest.fixture(scope="module")
def asset_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "asset"
    assert main(["export", "--from-ground-truth", str(SAMPLE), "--out", str(out), "--collision", "hull"]) == 0
    return out


def test_cli_writes_the_asset_layout(asset_dir):
    names = {p.name for p in asset_dir.iterdir()}
    assert {"model.urdf", "model.xml", "model.usda", "model.sdf", "meshes", "asset.json"} <= names
    summary = json.loads((asset_dir / "asset.json").read_text())
    parts, gt = load_ground_truth_parts(SAMPLE)
    for lk in summary["links"]:
        assert (asset_dir / "meshes" / f"{lk['name']}.obj").exists()
        assert len(list((asset_dir / "meshes" / "collision").glob(f"{lk['name']}_*.stl"))) == lk["collision_pieces"] >= 1
    assert len(summary["joints"]) == len(parts)
    assert not list(asset_dir.parent.glob(".*partial"))  # the temporary folder is gone


@pytest.mark.parametrize("fmt,reader", [("model.xml", read_mujoco), ("model.urdf", read_mujoco),
                                        ("model.urdf", read_pybullet), ("model.usda", read_usd)])
def test_cli_joints_equal_ground_truth(asset_dir, fmt, reader):
    """Each joint read back from the files lies on the true axis: same direction and the
    origin on the true axis line (1e-6), limits cover the observed range."""
    parts, gt = load_ground_truth_parts(SAMPLE)
    got = reader(asset_dir / fmt)
    for p in parts:
        name = [n for n in got if n.startswith(p.name)]
        assert name, (p.name, list(got))
        o, a, (lo, hi) = got[name[0]][:3]
        np.testing.assert_allclose(a, p.direction, atol=1e-6)
        if p.point is not None and p.motion_type != "T":
            r = np.cross(o - p.point, p.direction)
            assert np.linalg.norm(r) < 1e-6
        vals = p.rotation if p.motion_type == "R" else p.translation
        assert lo <= vals.min() and vals.max() <= hi


def test_cli_mjcf_steps_menagerie_style(asset_dir):
    m, _ = step_menagerie_style(asset_dir / "model.xml", seconds=1.0, seed=3)
    assert m.nu == 2


def test_failed_export_leaves_no_folder(tmp_path, monkeypatch):
    import exporters.usd

    def boom(*a, **k):
        raise RuntimeError("simulated USD failure")

    monkeypatch.setattr(exporters.usd, "export", boom)
    out = tmp_path / "asset"
    with pytest.raises(RuntimeError, match="simulated"):
        main(["export", "--from-ground-truth", str(SAMPLE), "--out", str(out), "--collision", "hull",
              "--voxel-size", "0.02"])
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("argv,needle", [
    (["export", "--out", "X"], "exactly one"),
    (["export", "--from-ground-truth", "/no/such/capture", "--out", "X"], "not a folder"),
    (["export", "--from-ground-truth", str(SAMPLE), "--out", "X", "--formats", "urdf,obj"], "unknown"),
    (["export", "--from-ground-truth", str(SAMPLE), "--out", "X", "--density", "-1"], "out of range"),
])
def test_bad_input_is_one_line_user_error(tmp_path, capsys, argv, needle):
    argv = [str(tmp_path / "X") if a == "X" else a for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1
    assert not (tmp_path / "X").exists()


def test_existing_output_needs_force(asset_dir, capsys):
    assert main(["export", "--from-ground-truth", str(SAMPLE), "--out", str(asset_dir)]) == 2
    assert "--force" in capsys.readouterr().err


def test_cli_from_analysis(tmp_path):
    """The analysis path: an analysis.json (here written from the ground truth) with its
    segmentation/ label maps exports joints on the analysed axes."""
    import shutil

    parts, gt = load_ground_truth_parts(SAMPLE)
    adir = tmp_path / "analysis"
    adir.mkdir()
    a = {"version": 1, "frame": "world", "units": {"length": "m", "angle": "rad"}, "capture": str(SAMPLE),
         "parts": [{k: q[k] for k in ("id", "motion_type", "axis_direction", "axis_point", "rotation",
                                      "translation", "pitch")} for q in gt["parts"]]}
    (adir / "analysis.json").write_text(json.dumps(a))
    shutil.copytree(SAMPLE / "masks", adir / "segmentation")
    out = tmp_path / "asset"
    assert main(["export", str(adir), "--out", str(out), "--collision", "hull", "--voxel-size", "0.01",
                 "--formats", "mjcf,urdf"]) == 0
    assert not (out / "model.usda").exists() and (out / "model.urdf").exists()
    got = read_mujoco(out / "model.xml")
    for p in parts:
        o, ax, _ = got[f"part{p.id}_{'slide' if p.motion_type == 'T' else 'hinge'}"]  # analysis parts are unnamed
        np.testing.assert_allclose(ax, p.direction, atol=1e-6)
