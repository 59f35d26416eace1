"""`video2sim bench`: synthesise the scene suite, run an analysis command on each scene,
score it (video2sim.metrics) and print Table-1-style summaries with timings."""

from __future__ import annotations

import json
import shlex
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

from tqdm import tqdm

from video2sim.errors import UserError
from video2sim.metrics import evaluate_nothing, evaluate_scene, format_table, summarize

SUITE = Path(__file__).with_name("suite.json")
DEFAULT_METHOD = "video2sim analyze {capture} --out {out}"


def suite_path(name: str | Path) -> Path:
    """A suite file, or the name of one packaged beside suite.json ("suite", "heldout")."""
    path = Path(name)
    if path.exists() or path.parent != Path(".") or path.suffix:
        return path
    packaged = SUITE.with_name(f"{path.name}.json")
    return packaged if packaged.exists() else path


def load_suite(path: str | Path = SUITE, only: list[str] | None = None) -> list[dict]:
    path = suite_path(path)
    if not path.exists():
        raise UserError(f"suite file {path} not found: pass --suite FILE or a packaged suite's name "
                        "(suite, heldout; see video2sim/bench/)")
    suite = json.loads(path.read_text())
    specs = [{**suite.get("defaults", {}), **s} for s in suite["scenes"]]
    if only:
        unknown = set(only) - {s["id"] for s in specs}
        if unknown:
            raise UserError(f"--only names unknown scenes {sorted(unknown)}: see the ids in {path}")
        specs = [s for s in specs if s["id"] in only]
    return specs


def ensure_capture(spec: dict, root: Path) -> tuple[Path, float]:
    """Synthesise the scene unless an identical one is cached. Returns (folder, seconds spent)."""
    from video2sim.commands.synth import parse_size
    from video2sim.synth import SynthOptions, synthesize

    out = root / spec["id"]
    stamp = out / "bench_spec.json"
    if stamp.exists() and json.loads(stamp.read_text()) == spec:
        return out, 0.0
    w, h = parse_size(spec["size"])
    opts = SynthOptions(spec["category"], spec["seed"], spec["frames"], w, h, spec["depth"],
                        spec.get("pose_noise", False), spec.get("slow", False), tuple(spec.get("mono_off", ())))
    t0 = time.perf_counter()
    synthesize(opts, out, overwrite=True, progress=False)
    stamp.write_text(json.dumps(spec))
    return out, time.perf_counter() - t0


def _vm_hwm_mib(pid: int) -> float | None:
    """Peak resident set (VmHWM) of a running process in MiB, or None once it has exited."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0  # kB
    except (OSError, ValueError, IndexError):
        return None
    return None


def run_method(template: str, capture: Path, out: Path, poll_s: float = 0.1) -> tuple[int, float, str, float | None]:
    """Run the analysis command for one scene; returns (exit code, seconds, output tail, the
    command's peak resident memory in MiB or None where /proc cannot tell). The peak is the
    command's own VmHWM, polled every ``poll_s`` while it runs (the rusage of a child counts
    the parent's memory at the fork, here a Python process with torch loaded)."""
    if out.exists():
        shutil.rmtree(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cmd = [a.format(capture=str(capture), out=str(out)) for a in shlex.split(template)]
    t0 = time.perf_counter()
    peak = None
    with tempfile.TemporaryFile("w+") as log:
        try:
            proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, text=True)
        except FileNotFoundError:
            raise UserError(f"--method command {cmd[0]!r} not found: give a command on PATH") from None
        while proc.poll() is None:
            hwm = _vm_hwm_mib(proc.pid)
            if hwm is not None:
                peak = hwm if peak is None else max(peak, hwm)
            time.sleep(poll_s)
        dt = time.perf_counter() - t0
        log.seek(0)
        tail = log.read()[-2000:]
    return proc.returncode, dt, tail, peak


def run_bench(specs: list[dict], out_root: Path, method: str | None, name: str = "method") -> dict:
    """Synthesise (cached) and, unless ``method`` is None, analyse and score every scene."""
    caps = out_root / "captures"
    caps.mkdir(parents=True, exist_ok=True)
    scenes, failures, synth_s = [], [], {}
    for spec in tqdm(specs, desc="bench", unit="scene"):
        cap, ts = ensure_capture(spec, caps)
        synth_s[spec["id"]] = ts
        if method is None:
            continue
        pred = out_root / "runs" / name / spec["id"]
        rc, dt, log, peak_mib = run_method(method, cap, pred)
        if rc != 0:  # scored as finding nothing, and listed as a failure
            failures.append({"scene": spec["id"], "returncode": rc, "log_tail": log})
            tqdm.write(f"{spec['id']}: method failed (exit {rc}): {log.strip().splitlines()[-1] if log.strip() else ''}")
            res = evaluate_nothing(cap, scene=spec["id"])
        else:
            res = evaluate_scene(pred, cap, scene=spec["id"])
        res.update(depth=spec["depth"], tags=spec.get("tags", []), method_s=dt, method_peak_mib=peak_mib, synth_s=ts,
                   failed=rc != 0)
        scenes.append(res)
    return {"method": method, "name": name, "scenes": scenes, "failures": failures, "synth_s": synth_s}


def report(result: dict) -> str:
    lines = []
    synth = result["synth_s"]
    fresh = [t for t in synth.values() if t > 0]
    lines.append(f"synthesised {len(fresh)} of {len(synth)} scenes in {sum(fresh):.1f} s"
                 + (f" ({sum(fresh) / len(fresh):.2f} s per scene)" if fresh else " (all cached)"))
    scenes = result["scenes"]
    if result["method"] is None:
        return "\n".join(lines)
    for s in scenes:
        m = summarize([s])["Mean"]
        ae = "-" if m["AE"] is None else f"{m['AE']:.3f}"
        pe = "-" if m["PE"] is None else f"{m['PE']:.3f}"
        lines.append(f"{s['scene']:<30} IOU {m['IOU']:.3f} TA {m['TA']:.2f} AE {ae:>7} PE {pe:>7} FP {m['FP']}"
                     f"  analysis {s['method_s']:.1f} s" + (f" {s['method_peak_mib']:.0f} MiB" if s.get("method_peak_mib") else "")
                     + ("  (FAILED)" if s.get("failed") else ""))
    if scenes:
        for depth in ("exact", "sensor", "mono"):
            sub = [s for s in scenes if s["depth"] == depth]
            if sub:
                lines.append("")
                lines.append(format_table(summarize(sub), f"{result['name']} — {depth} depth ({len(sub)} scenes)"))
        lines.append("")
        lines.append(format_table(summarize(scenes, group_key="tags"), f"{result['name']} — by hard case (tag)"))
        t = [s["method_s"] for s in scenes]
        lines.append(f"\nanalysis time: mean {sum(t) / len(t):.1f} s, max {max(t):.1f} s per scene")
        mem = [s["method_peak_mib"] for s in scenes if s.get("method_peak_mib")]
        if mem:
            lines.append(f"peak memory: max {max(mem):.0f} MiB per scene (the analysis command's resident set)")
    if result["failures"]:
        lines.append(f"FAILED on {len(result['failures'])} scenes: {', '.join(f['scene'] for f in result['failures'])}")
    return "\n".join(lines)
