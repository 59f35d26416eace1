"""`video2sim run`: input -> analysis -> asset -> sim check -> report, resumable.

Layout of ``DIR`` (DESIGN.md "Command line": ``run`` puts the asset in ``DIR/asset/``)::

    DIR/.video2sim_inputs/   converted input (Stray, Record3D, Polycam, video), cached
    DIR/analysis/            analysis.json, segmentation/, losses.json   (stage "analyze")
    DIR/asset/               model.urdf/.xml/.usda/.sdf, meshes/          (stage "export")
    DIR/asset/sim_check.json, replay.mp4                                  (stage "check")
    DIR/report.html          self-contained report                        (stage "report")
    DIR/run.json             per stage: its key, seconds, result
    DIR/DONE                 written last, only when every stage ran and the check passed

Each stage has a *key*: a hash of its own options and of the key of the stage before it
(the first one hashes the input's file names, sizes and modification times, and the
sources of the code, :func:`code_version`). A stage whose
key matches the one recorded in ``run.json`` and whose output exists is not recomputed;
changing an option reruns that stage and everything after it. Stage outputs are written
atomically by the commands themselves, so an interrupted run leaves either the old output
or none, never a half-written one, and no ``DONE``.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import json
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from video2sim.errors import UserError

RUN_VERSION = 1
STAGES = ("analyze", "export", "check", "report")


def _hash(*parts) -> str:
    return hashlib.sha1(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()[:16]


@functools.lru_cache(maxsize=1)
def code_version() -> str:
    """Hash of the sources of the packages that compute the stages (video2sim, exporters,
    sim_checks): after an upgrade, stages computed by the old code are recomputed."""
    h = hashlib.sha1()
    for pkg in ("video2sim", "exporters", "sim_checks"):
        root = Path(importlib.import_module(pkg).__file__).parent
        for f in sorted(root.rglob("*")):
            if f.suffix in (".py", ".cpp", ".h", ".cu", ".json") and "__pycache__" not in f.parts:
                h.update(f"{pkg}/{f.relative_to(root)}".encode())
                h.update(f.read_bytes())
    return h.hexdigest()[:16]


@dataclass
class RunOptions:
    """What `video2sim run` was asked for; each field feeds the key of the stage that uses it."""

    init_only: bool = False
    preset: str | None = None  # fast | paper (default: fast on CPU, paper on CUDA)
    device: str = "cpu"
    iterations: int | None = None
    flow_model: str | None = None
    estimate_poses: bool = False  # analyze --estimate-poses
    parallel_slides: bool = True  # False: analyze --no-parallel-slides
    parallel_hinges: bool = True  # False: analyze --no-parallel-hinges
    formats: str = "urdf,mjcf,usd,sdf"
    collision: str = "coacd"
    iou_min: float | None = None
    input_options: dict = field(default_factory=dict)  # --intrinsics/--fov/--depth-model/... for videos
    progress: bool = True

    def analyze_argv(self, capture: Path, out: Path) -> list[str]:
        argv = ["analyze", str(capture), "--out", str(out), "--device", self.device]
        if self.init_only:
            argv.append("--init-only")
        if self.preset:
            argv += ["--preset", self.preset]
        if self.iterations is not None:
            argv += ["--iterations", str(self.iterations)]
        if self.flow_model:
            argv += ["--flow-model", self.flow_model]
        if self.estimate_poses:
            argv.append("--estimate-poses")
        if not self.parallel_slides:
            argv.append("--no-parallel-slides")
        if not self.parallel_hinges:
            argv.append("--no-parallel-hinges")
        if not self.progress:
            argv.append("--quiet")
        return argv

    def export_argv(self, analysis: Path, capture: Path, out: Path) -> list[str]:
        argv = ["export", str(analysis), "--capture", str(capture), "--out", str(out), "--formats", self.formats,
                "--collision", self.collision, "--force"]
        return argv if self.progress else [*argv, "--quiet"]

    def check_argv(self, asset: Path, capture: Path, analysis: Path) -> list[str]:
        argv = ["check", str(asset), "--capture", str(capture), "--analysis", str(analysis)]
        if self.iou_min is not None:
            argv += ["--iou-min", str(self.iou_min)]
        return argv


def invoke(argv: list[str]) -> int:
    """Run one `video2sim` subcommand in this process; UserError propagates to the caller."""
    from video2sim.cli import build_parser

    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


class RunState:
    """``DIR/run.json``: the recorded key and result of every finished stage."""

    def __init__(self, out: Path):
        self.path = out / "run.json"
        self.doc = {"version": RUN_VERSION, "stages": {}}
        if self.path.exists():
            try:
                doc = json.loads(self.path.read_text())
            except json.JSONDecodeError:
                doc = None  # a torn write: start over, the stage outputs are checked anyway
            if isinstance(doc, dict) and doc.get("version") == RUN_VERSION:
                self.doc = doc

    def fresh(self, name: str, key: str, output: Path) -> bool:
        rec = self.doc["stages"].get(name)
        return bool(rec and rec.get("key") == key and output.exists())

    def record(self, name: str, key: str, **info) -> None:
        self.doc["stages"][name] = {"key": key, **info}
        self.save()

    def forget_from(self, name: str) -> None:
        """A stage (re)starts: its record and those of the stages after it are stale."""
        for later in STAGES[STAGES.index(name):]:
            self.doc["stages"].pop(later, None)
        self.save()

    def save(self) -> None:
        tmp = self.path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(self.doc, indent=1))
        os.replace(tmp, self.path)


@dataclass
class RunResult:
    out: Path
    capture: Path
    ran: list[str]
    skipped: list[str]
    check_passed: bool
    report: Path
    failures: list[str]


def run_pipeline(input_path: str | Path, out: str | Path, opts: RunOptions | None = None, force: bool = False,
                 log: Callable[[str], None] = print) -> RunResult:
    """Every stage for ``input_path`` into ``out``; see the module docstring."""
    from video2sim.loaders import detect_kind, input_fingerprint, open_capture

    opts = opts or RunOptions()
    src = Path(input_path)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out} is a file: pass a folder")
    if out.exists() and any(out.iterdir()) and not (out / "run.json").exists():
        raise UserError(f"--out {out} is a non-empty folder not written by `video2sim run`: choose another --out")
    kind = detect_kind(src)
    out.mkdir(parents=True, exist_ok=True)
    done = out / "DONE"
    done.unlink(missing_ok=True)
    state = RunState(out)
    if force:
        state.doc["stages"] = {}
    state.save()  # marks DIR as a run folder from the start, so an interrupted first run can be rerun
    for stale in [*out.glob(".analysis.*"), *out.glob(".asset.*")]:  # temp folders of a killed stage
        if stale.is_dir():
            shutil.rmtree(stale, ignore_errors=True)
    cap = open_capture(src, work_dir=out / ".video2sim_inputs", **opts.input_options)
    capture = Path(cap.root).resolve()
    analysis, asset, report = out / "analysis", out / "asset", out / "report.html"

    keys = {}
    keys["analyze"] = _hash("analyze", code_version(), input_fingerprint(src, kind, opts.input_options),
                            opts.init_only, opts.preset,
                            opts.device, opts.iterations, opts.flow_model,
                            *(("estimate_poses",) if opts.estimate_poses else ()),
                            *(() if opts.parallel_slides else ("no_parallel_slides",)),
                            *(() if opts.parallel_hinges else ("no_parallel_hinges",)))
    keys["export"] = _hash("export", keys["analyze"], opts.formats, opts.collision)
    keys["check"] = _hash("check", keys["export"], opts.iou_min)
    from video2sim.report import REPORT_VERSION

    keys["report"] = _hash("report", keys["check"], REPORT_VERSION)
    outputs = {"analyze": analysis / "analysis.json", "export": asset / "asset.json",
               "check": asset / "sim_check.json", "report": report}

    def do_analyze():
        rc = invoke(opts.analyze_argv(capture, analysis))
        doc = json.loads((analysis / "analysis.json").read_text())
        if not doc.get("parts"):
            raise UserError("every part was pruned as not moving, so there is no joint to export: open the part "
                            "further in the video, or try --init-only")
        return rc, {"parts": len(doc["parts"])}

    def do_export():
        return invoke(opts.export_argv(analysis, capture, asset)), {}

    def do_check():
        rc = invoke(opts.check_argv(asset, capture, analysis))
        rep = json.loads((asset / "sim_check.json").read_text())
        return 0, {"passed": bool(rep["passed"]), "failures": rep["failures"], "exit": rc}

    def do_report():
        from video2sim.report import write_report

        write_report(out, capture, state.doc)
        return 0, {}

    actions = {"analyze": do_analyze, "export": do_export, "check": do_check, "report": do_report}
    ran, skipped = [], []
    for i, name in enumerate(STAGES, start=1):
        if state.fresh(name, keys[name], outputs[name]):
            log(f"[{i}/{len(STAGES)}] {name}: up to date, kept ({outputs[name].relative_to(out)})")
            skipped.append(name)
            continue
        log(f"[{i}/{len(STAGES)}] {name} ...")
        t0 = time.perf_counter()
        state.forget_from(name)
        rc, info = actions[name]()
        if rc != 0:
            raise UserError(f"stage {name} failed (exit {rc}); fix the message above and rerun: finished stages "
                            "are kept")
        state.record(name, keys[name], seconds=round(time.perf_counter() - t0, 2), **info)
        ran.append(name)
    chk = state.doc["stages"]["check"]
    if chk["passed"]:
        done.write_text(json.dumps({"finished": time.strftime("%Y-%m-%dT%H:%M:%S"), "input": str(src.resolve()),
                                    "keys": keys}, indent=1))
    return RunResult(out, capture, ran, skipped, bool(chk["passed"]), report, list(chk["failures"]))
