"""`video2sim` console command. Each subcommand lives in `video2sim/commands/<name>.py`
and exposes `register(subparsers)`, which adds its parser and sets `func(args) -> int`."""

from __future__ import annotations

import argparse
import importlib
import sys

from video2sim.errors import UserError

# Subcommands in the order `--help` lists them (DESIGN.md "Command line").
COMMANDS = ("synth", "analyze", "export", "check", "run", "eval", "bench", "demo")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="video2sim",
        description="Monocular video of articulated objects -> URDF / MJCF / USD assets.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"video2sim.commands.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"video2sim {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
