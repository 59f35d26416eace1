"""video2sim check: replay IoU / depth against ground truth, perturbed assets fail and
name the link, physics and cross-simulator numbers, CLI exit codes and user errors."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

from sim_check_helpers import gt_mesh_model, swap_type, tilt_axis, write_asset
from sim_checks import CheckConfig, run_check
from video2sim.cli import main as cli_main
from video2sim.errors import UserError
from video2sim.synth import CATEGORIES

ROOT = Path(__file__).resolve().parents[1]
SMALL = dict(frames=20, width=128, height=96)


def _cfg(video=False, **kw) -> CheckConfig:
    c = CheckConfig()
    c.replay.video = video
    for k, v in kw.items():
        setattr(c, k, v)
    return c


@pytest.fixture(scope="module")
def cabinet(synth_capture):
    return synth_capture("cabinet", **SMALL)


@pytest.fixture(scope="module")
def liftchair(synth_capture):
    return synth_capture("liftchair", **SMALL)


@pytest.fixture(scope="module")
def cabinet_asset(cabinet, tmp_path_factory):
    return write_asset(gt_mesh_model(cabinet), tmp_path_factory.mktemp("cab") / "asset")


@pytest.fixture(scope="module")
def tilted_asset(cabinet, tmp_path_factory):
    m = gt_mesh_model(cabinet)
    tilt_axis(m, "door_hinge", 10.0)
    return write_asset(m, tmp_path_factory.mktemp("tilt") / "asset")


def test_replay_ground_truth_cabinet(cabinet, cabinet_asset):
    """R + T parts with ground-truth meshes: per-link mean IoU >= 0.98, median depth error
    <= 5 mm (sensor-noise depth), cross-sim poses <= 1e-6 m / 1e-4 deg, physics passes;
    sim_check.json and the side-by-side video are written."""
    rep = run_check(cabinet_asset, cabinet, cfg=_cfg(video=True))
    assert rep["passed"], rep["failures"]
    links = rep["replay"]["links"]
    assert {n for n, s in links.items() if s["role"] == "part"} == {"door", "drawer"}
    for name in ("door", "drawer"):
        s = links[name]
        assert s["iou_mean"] >= 0.98 and s["iou_min"] >= 0.9, (name, s["iou_mean"], s["iou_min"])
        assert s["frames_compared"] == 20
        assert s["depth_median_err_m"] <= 0.005, (name, s["depth_median_err_m"])
    assert links["base"]["depth_median_err_m"] <= 0.005
    # joint values replayed are the ground truth ones (frame 0 = joint zero)
    gt = json.loads((cabinet / "ground_truth.json").read_text())
    door = next(p for p in gt["parts"] if p["name"] == "door")
    np.testing.assert_allclose([q["door_hinge"] for q in rep["replay"]["joint_values"]], door["rotation"], atol=1e-6)
    for sim, r in rep["cross_sim"]["simulators"].items():
        assert r["max_pos_err_m"] <= 1e-6 and r["max_rot_err_deg"] <= 1e-4, (sim, r)
        assert not r["missing_links"]
    assert rep["physics"]["passed"] and not rep["physics"]["noise"]["warnings"]
    on_disk = json.loads(Path(rep["sim_check_json"]).read_text())
    assert on_disk["passed"] and on_disk["thresholds"]["replay"]["iou_mean_min"] == 0.9
    video = Path(rep["video"])
    assert video.exists() and video.stat().st_size > 1000
    import imageio.v3 as iio

    frame = iio.imread(video, index=0)
    assert frame.shape[:2] == (96, 3 * 128)  # video | render | overlay


def test_replay_helical_liftchair(liftchair, tmp_path):
    """RT helical part: the kinematic replay sets the slide from the MJCF coupling; the
    physics check measures slide/hinge = pitch under the soft equality (1 %), PyBullet's
    gear constraint gives the pitch (1 %)."""
    asset = write_asset(gt_mesh_model(liftchair), tmp_path / "asset")
    rep = run_check(asset, liftchair, cfg=_cfg())
    assert rep["passed"], rep["failures"]
    assert rep["replay"]["links"]["seat"]["iou_mean"] >= 0.98
    gt = json.loads((liftchair / "ground_truth.json").read_text())
    pitch = gt["parts"][0]["pitch"]
    (h,) = rep["physics"]["helical"]
    assert h["pitch_model"] == pytest.approx(pitch, rel=1e-9)
    assert h["pitch_measured"] == pytest.approx(pitch, rel=0.01)
    assert h["max_residual_m"] <= 2e-4
    (g,) = rep["cross_sim"]["simulators"]["pybullet"]["gear"]
    assert g["ratio"] == pytest.approx(pitch, rel=0.01)
    np.testing.assert_allclose([q["seat_slide"] for q in rep["replay"]["joint_values"]],
                               gt["parts"][0]["translation"], atol=1e-6)


def test_tilted_axis_fails_and_names_link(cabinet, tilted_asset):
    """Door hinge axis tilted by 10 deg: the door's replay IoU drops below 0.9 and the
    failure names link door; the untouched drawer still matches."""
    rep = run_check(tilted_asset, cabinet, cfg=_cfg(run_physics=False, run_cross_sim=False))
    assert not rep["passed"]
    links = rep["replay"]["links"]
    assert links["door"]["iou_mean"] < 0.9
    assert links["drawer"]["iou_mean"] >= 0.98
    assert any(f.startswith("link door:") for f in rep["failures"]), rep["failures"]
    assert not any("drawer" in f for f in rep["failures"]), rep["failures"]


def test_depth_bar_follows_the_captures_own_spread(cabinet, cabinet_asset, synth_capture, tmp_path):
    """Monocular-like depth disagrees with itself across views by a few per cent and the true
    asset cannot agree with it better: each link's depth bar is the larger of
    depth_median_max_m and depth_spread x the link's median capture depth (both recorded in
    sim_check.json). With the fixed bar at 5 mm the ground-truth cabinet fails on mono depth
    (its median errors are ~1-1.6 cm) and passes with the spread's bar; a 10 deg tilted hinge
    still fails there. Sensor depth (spread < 1 %) keeps the fixed 2 cm bar."""
    from sim_checks.replay import capture_depth_spread
    from video2sim.capture import load_transforms

    mono = synth_capture("cabinet", depth="mono", **SMALL)
    m = gt_mesh_model(mono)
    asset = write_asset(m, tmp_path / "asset")
    cfg = _cfg(run_physics=False, run_cross_sim=False)
    cfg.replay.depth_median_max_m = 0.005
    rep = run_check(asset, mono, cfg=cfg)
    spread = rep["replay"]["depth_spread"]
    assert spread == pytest.approx(capture_depth_spread(load_transforms(mono)), rel=1e-9)
    assert spread > 0.01  # mono-like
    links = rep["replay"]["links"]
    for name, s in links.items():
        assert s["depth_max_m"] == pytest.approx(max(0.005, spread * s["depth_median_m"]), rel=1e-9), name
    assert min(s["depth_median_err_m"] for s in links.values()) > 0.005
    assert rep["passed"], rep["failures"]
    cfg.replay.depth_spread_factor = 0.0  # the fixed bar alone
    rep0 = run_check(asset, mono, cfg=cfg)
    assert len(rep0["failures"]) == len(links) and all("median depth error" in f for f in rep0["failures"])
    cfg.replay.depth_spread_factor = 1.0
    tilt_axis(m, "door_hinge", 10.0)
    rep_t = run_check(write_asset(m, tmp_path / "tilted"), mono, cfg=cfg)
    assert any(f.startswith("link door:") and "IoU" in f for f in rep_t["failures"]), rep_t["failures"]
    sensor = run_check(cabinet_asset, cabinet, cfg=_cfg(run_physics=False, run_cross_sim=False))["replay"]
    assert sensor["depth_spread"] < 0.01
    assert all(s["depth_max_m"] == 0.02 for s in sensor["links"].values())


def test_swapped_type_fails_and_names_link(cabinet, tmp_path):
    """Drawer slide exported as a hinge: the drawer does not follow the video; the
    failures name link drawer and not the door."""
    m = gt_mesh_model(cabinet)
    swap_type(m, "drawer_slide")
    asset = write_asset(m, tmp_path / "asset")
    rep = run_check(asset, cabinet, cfg=_cfg(run_cross_sim=False))
    assert not rep["passed"]
    assert rep["replay"]["links"]["drawer"]["iou_mean"] < 0.9
    assert any(f.startswith("link drawer:") for f in rep["failures"]), rep["failures"]
    assert not any("door" in f for f in rep["failures"]), rep["failures"]


def test_physics_fails_without_limits(cabinet_asset, tmp_path):
    """A joint whose limit was dropped from the MJCF is driven past it: the physics
    check fails naming that joint and link."""
    from sim_checks.config import PhysicsConfig
    from sim_checks.observations import load_asset
    from sim_checks.physics import physics_checks

    asset = tmp_path / "asset"
    shutil.copytree(cabinet_asset, asset)
    xml = (asset / "model.xml").read_text()
    assert 'name="door_hinge" type="hinge"' in xml
    (asset / "model.xml").write_text(xml.replace('name="door_hinge" type="hinge"',
                                                 'name="door_hinge" type="hinge" limited="false"'))
    rep = physics_checks(load_asset(asset), PhysicsConfig())
    assert not rep["passed"]
    assert any("joint door_hinge (link door)" in f and "overshot" in f for f in rep["failures"]), rep["failures"]


def test_cli_exit_codes(cabinet, cabinet_asset, tilted_asset, capsys):
    assert cli_main(["check", str(cabinet_asset), "--capture", str(cabinet), "--no-video"]) == 0
    out = capsys.readouterr()
    assert "check passed" in out.out and "door" in out.out
    assert cli_main(["check", str(tilted_asset), "--capture", str(cabinet), "--no-video",
                     "--skip-physics", "--skip-cross-sim"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err and all(line.startswith("FAIL ") for line in err)
    assert any("link door" in line for line in err)


def test_user_errors(cabinet, cabinet_asset, tmp_path, capsys):
    bare = tmp_path / "bare"
    shutil.copytree(cabinet_asset, bare)
    (bare / "asset.json").unlink()
    with pytest.raises(UserError, match="asset.json"):
        run_check(bare, cabinet)
    nogt = tmp_path / "nogt"
    shutil.copytree(cabinet, nogt)
    (nogt / "ground_truth.json").unlink()
    with pytest.raises(UserError, match="--analysis"):
        run_check(cabinet_asset, nogt)
    assert cli_main(["check", str(tmp_path / "missing"), "--capture", str(cabinet)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "error:" in err[0]


@pytest.mark.slow
def test_exported_sample_passes(tmp_path):
    """The shipped 40-frame 256x192 sample exported from ground truth with the real
    meshing path (`video2sim export --from-ground-truth`, hull collision): the check
    passes with every moving link's mean replay IoU >= 0.9."""
    env = dict(os.environ, MUJOCO_GL="egl")
    asset = tmp_path / "asset"
    r = subprocess.run([sys.executable, "-m", "video2sim.cli", "export", "--from-ground-truth",
                        str(ROOT / "samples" / "cabinet"), "--out", str(asset), "--collision", "hull"],
                       capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([sys.executable, "-m", "video2sim.cli", "check", str(asset), "--capture",
                        str(ROOT / "samples" / "cabinet"), "--no-video"],
                       capture_output=True, text=True, env=env, timeout=300)
    rep = json.loads((asset / "sim_check.json").read_text())
    assert r.returncode == 0, r.stdout + r.stderr
    for name, s in rep["replay"]["links"].items():
        if s["role"] == "part":
            assert s["iou_mean"] >= 0.9, (name, s["iou_mean"])


@pytest.mark.parametrize("category", sorted(CATEGORIES))
def test_every_category_ground_truth_passes(category, synth_capture, tmp_path):
    """Issue 7's first acceptance item on every synthetic category: the asset exported
    from ground truth (true meshes and joints, `export --from-ground-truth --true-meshes`)
    passes the whole check (replay, physics under noise, cross-simulator poses) with every
    moving link's mean replay IoU >= 0.95 (threshold 0.9; the same renderer drew the masks,
    so only the mesh files' float rounding and collision hulls differ)."""
    cap = synth_capture(category, frames=20, width=160, height=120)
    asset = tmp_path / "asset"
    assert cli_main(["export", "--from-ground-truth", str(cap), "--true-meshes", "--out", str(asset),
                     "--collision", "hull", "--formats", "urdf,mjcf,usd", "--quiet"]) == 0
    assert json.loads((asset / "asset.json").read_text())["source"]["meshes"] == "true"
    rep = run_check(asset, cap, cfg=_cfg())
    assert rep["passed"], rep["failures"]
    gt = json.loads((cap / "ground_truth.json").read_text())
    parts = {n: s for n, s in rep["replay"]["links"].items() if s["role"] == "part"}
    assert len(parts) == len(gt["parts"])
    for name, s in parts.items():
        assert s["iou_mean"] >= 0.95, (category, name, s["iou_mean"])


def test_true_meshes_needs_ground_truth(tmp_path, capsys):
    """--true-meshes with an analysis folder is a one-line user error naming the fix."""
    assert cli_main(["export", str(tmp_path), "--true-meshes", "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--from-ground-truth" in err[0]


def test_true_meshes_missing_file(synth_capture, tmp_path, capsys):
    """A capture whose part mesh file is gone: one-line error naming the file and the fix."""
    cap = tmp_path / "cap"
    shutil.copytree(synth_capture("cabinet", **SMALL), cap)
    (cap / "gt_meshes" / "part_1.obj").unlink()
    assert cli_main(["export", "--from-ground-truth", str(cap), "--true-meshes", "--out", str(tmp_path / "a"),
                     "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "part_1.obj" in err[0] and "--true-meshes" in err[0], err
    assert not (tmp_path / "a").exists()


def test_tolerant_iou_forgives_one_pixel_on_slivers_only():
    """A 3-px-wide sliver (a door seen edge-on) shifted by 1 px: plain IoU 0.5, with the
    1-px boundary tolerance 1.0; shifted by 3 px they share nothing (0 either way); a
    render 1 px short of a wide mask on each side keeps a tolerant IoU of 1, one 2 px short
    on each side is 1 px per side beyond the tolerance (30 / 32)."""
    from sim_checks.replay import tolerant_iou

    def bar(x0, w, h=60):
        m = np.zeros((80, 80), bool)
        m[10:10 + h, x0:x0 + w] = True
        return m

    g = bar(20, 3)
    assert abs(tolerant_iou(bar(21, 3), g, 0) - 0.5) < 1e-9
    assert tolerant_iou(bar(21, 3), g, 1) == 1.0
    assert tolerant_iou(bar(23, 3), g, 1) == 0.0
    wide = bar(20, 34)
    assert tolerant_iou(bar(21, 32), wide, 1) == 1.0
    assert abs(tolerant_iou(bar(22, 30), wide, 1) - 30 / 32) < 1e-9
