"""`video2sim bench`: the synthetic benchmark suite, end to end."""

from __future__ import annotations

import json
from pathlib import Path


def register(sub) -> None:
    from video2sim.bench import DEFAULT_METHOD

    p = sub.add_parser("bench", help="synthesise the suite, run an analysis on each scene, print Table-1 summaries")
    p.add_argument("--suite", help="suite JSON, or a packaged suite's name: suite (the default, "
                   "video2sim/bench/suite.json) or heldout (seed 2 of every scene, tuned on by nothing)")
    p.add_argument("--out", default="bench_out", help="working folder (captures are cached here)")
    p.add_argument("--method", default=DEFAULT_METHOD,
                   help="analysis command; {capture} and {out} are replaced per scene (default: %(default)s)")
    p.add_argument("--name", default="method", help="label of this method in the tables and under OUT/runs/")
    p.add_argument("--only", help="comma-separated scene ids to run")
    p.add_argument("--synth-only", action="store_true", help="only synthesise the suite and time it")
    p.set_defaults(func=run)


def run(args) -> int:
    from video2sim.bench import SUITE, load_suite, report, run_bench

    specs = load_suite(args.suite or SUITE, args.only.split(",") if args.only else None)
    out = Path(args.out)
    result = run_bench(specs, out, None if args.synth_only else args.method, args.name)
    print(report(result))
    path = out / f"bench_{args.name}.json"
    path.write_text(json.dumps(result, indent=1))
    print(f"wrote {path}")
    return 1 if result["failures"] else 0
