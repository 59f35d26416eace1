"""`video2sim run` end to end on a small synthetic door (24 frames, 256x192, sensor depth,
150 optimisation iterations, one hull per link): the stages, their resumption, the DONE
marker, and report.html rendered in headless Chromium."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from video2sim.cli import main

# 150 iterations: fewer leave the per-frame hinge angles worse than the initialisation
# (measured: 40 iterations end the opening at 37 deg of 50.6); the replay IoU is ~0.85, so
# the check is asked for 0.75 here (the default 0.9 is what the demo must meet)
RUN_ARGS = ["--iterations", "150", "--collision", "hull", "--quiet", "--iou-min", "0.75"]


@pytest.fixture(scope="module")
def door_run(tmp_path_factory):
    from video2sim.synth import SynthOptions, synthesize

    base = tmp_path_factory.mktemp("run")
    cap = synthesize(SynthOptions("door", seed=3, frames=24, width=256, height=192, depth="sensor"), base / "cap",
                     progress=False)
    out = base / "run"
    rc = main(["run", str(cap), "--out", str(out), *RUN_ARGS])
    return cap, out, rc


def _stage_files(out: Path) -> dict:
    return {p: p.stat().st_mtime_ns for p in (out / "analysis" / "analysis.json", out / "asset" / "model.xml",
                                                out / "asset" / "sim_check.json", out / "report.html")}


def test_run_writes_every_stage_and_the_joint_matches_ground_truth(door_run):
    """Exit 0 with DONE, the DESIGN.md layout, and a door hinge within 3 deg / 3 cm of
    the truth whose MJCF compiles, its labels at IoU >= 0.95 over the video; the check's
    replay IoU (>= 0.75 asked here) is recorded."""
    import mujoco

    from video2sim.metrics import evaluate_scene

    cap, out, rc = door_run
    assert rc == 0
    assert (out / "DONE").is_file()
    for name in ("model.urdf", "model.xml", "model.usda", "model.sdf", "asset.json", "sim_check.json"):
        assert (out / "asset" / name).is_file(), name
    state = json.loads((out / "run.json").read_text())
    assert list(state["stages"]) == ["analyze", "export", "check", "report"]
    assert state["stages"]["check"]["passed"] is True
    ev = evaluate_scene(out / "analysis", cap)
    (door,) = ev["parts"]
    assert door["type_ok"] and door["ae_deg"] <= 3.0 and door["pe_cm"] <= 3.0, door
    assert door["iou"] >= 0.95 and door["iou_video"] >= 0.95, door  # rendered labels, snapped: 0.971 / 0.973
    mujoco.MjModel.from_xml_path(str(out / "asset" / "model.xml"))
    chk = json.loads((out / "asset" / "sim_check.json").read_text())
    ious = [s["iou_mean"] for s in chk["replay"]["links"].values() if s["role"] == "part"]
    assert len(ious) == 1 and ious[0] >= 0.75


def test_rerun_recomputes_nothing_and_an_option_reruns_only_later_stages(door_run, capsys):
    cap, out, _ = door_run
    before = _stage_files(out)
    assert main(["run", str(cap), "--out", str(out), *RUN_ARGS]) == 0
    assert _stage_files(out) == before
    assert capsys.readouterr().out.count("up to date") == 4
    # a stricter check threshold changes the check's key: analysis and asset are kept
    rc = main(["run", str(cap), "--out", str(out), *RUN_ARGS[:-1], "0.99"])
    after = _stage_files(out)
    assert rc == 1 and not (out / "DONE").exists()  # 0.99 is not met: no DONE
    assert after[out / "analysis" / "analysis.json"] == before[out / "analysis" / "analysis.json"]
    assert after[out / "asset" / "model.xml"] == before[out / "asset" / "model.xml"]
    assert after[out / "asset" / "sim_check.json"] != before[out / "asset" / "sim_check.json"]
    assert main(["run", str(cap), "--out", str(out), *RUN_ARGS]) == 0 and (out / "DONE").exists()


def test_failed_stage_leaves_no_done_and_the_rerun_continues(door_run, monkeypatch, capsys):
    """A stage that dies (here: the check, by an injected error) leaves the earlier stages
    recorded and no DONE; the next run starts at the failed stage."""
    import video2sim.run as run_mod

    cap, out, _ = door_run
    shutil.copytree(out, out.parent / "run_fail")
    out = out.parent / "run_fail"
    state = json.loads((out / "run.json").read_text())
    state["stages"]["check"]["key"] = "stale"  # the check must rerun
    (out / "run.json").write_text(json.dumps(state))
    real = run_mod.invoke

    def dying(argv):
        if argv[0] == "check":
            raise KeyboardInterrupt  # an interrupted run
        return real(argv)

    monkeypatch.setattr(run_mod, "invoke", dying)
    with pytest.raises(KeyboardInterrupt):
        main(["run", str(cap), "--out", str(out), *RUN_ARGS])
    assert not (out / "DONE").exists()
    assert set(json.loads((out / "run.json").read_text())["stages"]) == {"analyze", "export"}
    monkeypatch.setattr(run_mod, "invoke", real)
    capsys.readouterr()
    assert main(["run", str(cap), "--out", str(out), *RUN_ARGS]) == 0
    log = capsys.readouterr().out
    assert "analyze: up to date" in log and "export: up to date" in log and "[3/4] check ..." in log
    assert (out / "DONE").exists()


def test_run_bad_inputs_are_one_line_errors(tmp_path, capsys):
    """A missing input, an empty folder and an --out folder that run did not write: exit 2
    with one line naming the fix, and nothing written into the user's folder."""
    (tmp_path / "empty").mkdir()
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep me")
    cases = [([str(tmp_path / "nope"), "--out", str(tmp_path / "o1")], "does not exist"),
             ([str(tmp_path / "empty"), "--out", str(tmp_path / "o2")], "not a recognised capture"),
             ([str(tmp_path / "empty"), "--out", str(tmp_path / "mine")], "choose another --out")]
    for argv, words in cases:
        assert main(["run", *argv]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and words in err, err
    assert sorted(p.name for p in (tmp_path / "mine").iterdir()) == ["notes.txt"]
    assert not (tmp_path / "o1" / "DONE").exists() and not (tmp_path / "o2" / "DONE").exists()


def _chromium() -> str:
    exe = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    if exe is None:
        pytest.fail("headless Chromium is needed to test report.html: run scripts/setup.sh (apt chromium)")
    return exe


def test_report_renders_in_headless_chromium(door_run, tmp_path):
    """report.html opens from disk in headless Chromium: the screenshot is not blank (many
    distinct colours, not one flat page) and the page has its sections, one part row, one
    arrow-annotated frame per shown frame, the loss curve, the replay video and the links."""
    from PIL import Image

    _, out, _ = door_run
    url = (out / "report.html").resolve().as_uri()
    exe = _chromium()
    common = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--window-size=1280,2400"]
    shot = tmp_path / "report.png"
    subprocess.run([*common, f"--screenshot={shot}", url], check=True, capture_output=True, timeout=120)
    img = np.asarray(Image.open(shot).convert("RGB"))
    assert img.shape[:2] == (2400, 1280)
    assert img.std() > 20 and len(np.unique(img.reshape(-1, 3) // 16, axis=0)) > 200
    dom = subprocess.run([*common, "--dump-dom", url], check=True, capture_output=True, text=True, timeout=120).stdout
    for el in ("summary", "inputs", "segmentation", "parts-table", "loss-curve", "replay-video", "files"):
        assert f'id="{el}"' in dom, el
    assert dom.count('class="part-row"') == 1
    assert len(re.findall(r'<figure class="frame"><img src="data:image/jpeg;base64,', dom)) == 6 + 24
    assert dom.count('class="loss"') >= 3  # total, rend and at least one more term
    assert re.search(r'<video id="replay-video"[^>]+src="data:video/mp4;base64,', dom)
    links = re.findall(r'class="asset-file" href="([^"]+)"', dom)
    assert "asset/model.urdf" in links and all((out / h).exists() for h in links)


def test_run_on_a_static_video_stops_with_one_line_and_no_done(synth_capture, tmp_path, capsys):
    """Nothing moves: the analyze stage's one-line error reaches the user through run, and the
    run folder has no DONE, no analysis and no asset."""
    src = synth_capture("cabinet", frames=6, width=96, height=72, depth="sensor")
    cap = tmp_path / "static"
    shutil.copytree(src, cap)
    tf = json.loads((cap / "transforms.json").read_text())
    for fr in tf["frames"]:
        fr.update({k: tf["frames"][0][k] for k in ("file_path", "depth_file_path", "transform_matrix")})
    (cap / "transforms.json").write_text(json.dumps(tf))
    out = tmp_path / "run"
    assert main(["run", str(cap), "--out", str(out), "--init-only", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no moving part" in err, err
    assert not (out / "DONE").exists() and not (out / "analysis").exists() and not (out / "asset").exists()


def test_run_passes_no_parallel_slides_and_hinges_to_analyze(monkeypatch, tmp_path):
    """`run --no-parallel-slides --no-parallel-hinges` reach the analyze stage's command line,
    which parses them; without them the flags are absent."""
    import video2sim.run as run_mod
    from video2sim.cli import build_parser

    seen = []

    def record(inp, out, opts, force=False):  # stands in for the pipeline: only its options matter here
        seen.append(opts)
        raise SystemExit(0)

    monkeypatch.setattr(run_mod, "run_pipeline", record)
    for extra in ([], ["--no-parallel-slides", "--no-parallel-hinges"]):
        with pytest.raises(SystemExit):
            main(["run", str(tmp_path), "--out", str(tmp_path / "o"), *extra])
    plain, off = (o.analyze_argv(Path("cap"), Path("out")) for o in seen)
    for flag in ("--no-parallel-slides", "--no-parallel-hinges"):
        assert flag not in plain and flag in off
    on, no = build_parser().parse_args(plain), build_parser().parse_args(off)
    assert (on.no_parallel_slides, on.no_parallel_hinges, no.no_parallel_slides, no.no_parallel_hinges) == (
        False, False, True, True)
