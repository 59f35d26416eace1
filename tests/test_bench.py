"""`video2sim bench` end to end on a tiny suite with the oracle fixture."""

import json
import subprocess
import sys

import pytest

from video2sim.bench import load_suite


def test_shipped_suite_covers_categories_and_hard_cases():
    specs = load_suite()
    assert len(specs) >= 15
    cats = {s["category"] for s in specs}
    assert {"fridge", "door", "cupboard", "faucet", "laptop", "drawer", "flatdoor", "liftchair", "swivel"} <= cats
    tags = {t for s in specs for t in s["tags"]}
    assert {"slow-opening", "dark-low-texture", "small-handle", "part-covered-background", "mono-drift"} <= tags
    assert {s["depth"] for s in specs} == {"sensor", "mono"}
    assert len({s["id"] for s in specs}) == len(specs)


def test_heldout_suite_is_the_main_suites_scenes_at_an_untuned_seed():
    main = load_suite()
    held = load_suite("heldout")
    standard = {(s["category"], s["depth"]): s["seed"] for s in main if not (s["pose_noise"] or s["slow"])}
    assert {(s["category"], s["depth"]) for s in held} == set(standard)  # every standard scene, once
    assert len(held) == len(standard) == 18
    for s in held:
        assert s["seed"] != standard[(s["category"], s["depth"])], s["id"]
        assert s["frames"] == 60 and s["size"] == "256x192" and not s["pose_noise"] and not s["slow"]
    assert not {s["id"] for s in held} & {s["id"] for s in main}  # cached captures never collide
    with pytest.raises(Exception, match="heldout"):
        load_suite("no_such_suite")


@pytest.fixture
def tiny_suite(tmp_path):
    suite = {"defaults": {"frames": 6, "size": "96x72", "pose_noise": False, "slow": False},
             "scenes": [{"id": "cab", "category": "cabinet", "seed": 0, "depth": "sensor", "tags": ["multi-part"]},
                        {"id": "chair", "category": "liftchair", "seed": 1, "depth": "mono", "tags": ["mono-drift"]}]}
    p = tmp_path / "suite.json"
    p.write_text(json.dumps(suite))
    return p


def _bench(tmp_path, suite, method, name):
    cmd = [sys.executable, "-m", "video2sim.cli", "bench", "--suite", str(suite), "--out", str(tmp_path / "b"),
           "--method", method, "--name", name]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    return proc, json.loads((tmp_path / "b" / f"bench_{name}.json").read_text())


def test_bench_runs_end_to_end_on_ground_truth(tmp_path, tiny_suite):
    oracle = f"{sys.executable} tests/oracle_predictor.py {{capture}} {{out}}"
    proc, res = _bench(tmp_path, tiny_suite, oracle, "oracle")
    assert proc.returncode == 0, proc.stderr
    assert "cabinet*2" in proc.stdout and "liftchair*1" in proc.stdout
    assert len(res["scenes"]) == 2 and all(t > 0 for t in res["synth_s"].values())
    for s in res["scenes"]:
        for p in s["parts"]:
            assert p["iou"] == pytest.approx(1.0) and p["ae_deg"] == pytest.approx(0.0, abs=1e-6)
    # second run: the captures are cached, a known error is measured
    proc, res = _bench(tmp_path, tiny_suite, oracle + " --tilt-deg 2", "tilted")
    assert proc.returncode == 0
    assert all(t == 0 for t in res["synth_s"].values())
    aes = [p["ae_deg"] for s in res["scenes"] for p in s["parts"]]
    assert aes == pytest.approx([2.0, 2.0, 2.0], abs=1e-6)


def test_bench_reports_a_failing_method(tmp_path, tiny_suite):
    proc, res = _bench(tmp_path, tiny_suite, f"{sys.executable} -c 'import sys; sys.exit(3)'", "broken")
    assert proc.returncode == 1
    assert len(res["failures"]) == 2 and res["failures"][0]["returncode"] == 3
    # a failed scene counts as finding nothing, it does not vanish from the means
    assert len(res["scenes"]) == 2 and all(p["iou"] == 0.0 and not p["type_ok"] for s in res["scenes"] for p in s["parts"])
    assert "FAILED" in proc.stdout


def test_run_method_measures_the_commands_peak_memory(tmp_path):
    """run_method's peak resident memory is the command's own (its VmHWM, not the rusage that
    counts this test process's memory at the fork): a command that fills 200 MiB and holds it
    reports 200-260 MiB (the interpreter adds ~10-30), a bare interpreter under 60."""
    from video2sim.bench import run_method

    fill = f"{sys.executable} -c \"import time; b = b'x' * (200 * 2 ** 20); time.sleep(0.5); print(len(b))\""
    rc, dt, log, peak = run_method(fill, tmp_path / "cap", tmp_path / "out")
    assert rc == 0 and "209715200" in log and 200 <= peak <= 260, (rc, log, peak)
    rc, _, _, small = run_method(f"{sys.executable} -c 'import time; time.sleep(0.5)'", tmp_path / "cap",
                                 tmp_path / "out")
    assert rc == 0 and small < 60, small
