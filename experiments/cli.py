"""The `trajpred` command line: each subcommand module registers its parser and a plain function."""

from __future__ import annotations

import argparse
import importlib
import sys

# Each module defines `register(subparsers)`, adding a subparser whose `func(args) -> int` does the work
# by calling a plain, testable function of that module.
COMMAND_MODULES: list[str] = [
    "experiments.drive",
    "experiments.collect",
    "experiments.bench",
    "experiments.real",
    "experiments.train",
    "experiments.reproduce",
]


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser with every registered subcommand."""
    parser = argparse.ArgumentParser(prog="trajpred", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, KeyError, FileNotFoundError) as exc:
        print(f"trajpred {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
