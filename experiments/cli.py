"""The `trajpred` command line: each subcommand module registers its parser and a plain function."""

from __future__ import annotations

import argparse
import importlib
import sys
import zipfile
from pathlib import Path

from experiments.argcheck import check_args
from experiments.io import nearest_existing, remove_empty_dirs
from sim.render import GLContextError, check_mujoco_gl

# Each module defines `register(subparsers)`, adding a subparser whose `func(args) -> int` does the work
# by calling a plain, testable function of that module.
COMMAND_MODULES: list[str] = [
    "experiments.drive",
    "experiments.scenario_args",  # `scenarios`
    "experiments.teleop",
    "experiments.collect",
    "experiments.bench",
    "experiments.soak",  # adds `bench soak`
    "experiments.fit_weights",
    "experiments.real",
    "experiments.train",
    "experiments.reproduce",
]


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line (the usage is one `--help` away); subparsers inherit it."""

    def error(self, message: str) -> None:
        """Print `<prog>: error: <message>` and exit with status 2."""
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser with every registered subcommand."""
    parser = OneLineParser(prog="trajpred", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


# Errors a user's input, paths or files raise: one line each, never a traceback. Anything else is a bug
# and keeps its traceback. (UnicodeDecodeError, JSONDecodeError and TOMLDecodeError are ValueErrors; an
# OSError is a path the user gave: missing, a folder, no permission, a full disk.)
USER_ERRORS: tuple[type[BaseException], ...] = (ValueError, KeyError, OSError, zipfile.BadZipFile)
# The environment's errors (no GL context for rendering: a missing system package or display), also one line: what
# is missing is named in the message; they are not bugs of trajpred.
ENV_ERRORS: tuple[type[BaseException], ...] = (GLContextError,)


def _one_line(command: str, exc: BaseException) -> str:
    """`exc` as one line, without a repeated command prefix (KeyError's quotes dropped)."""
    msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else str(exc)
    if isinstance(exc, OSError) and exc.filename is not None and str(exc.filename) not in msg:
        msg = f"{exc.filename}: {msg}"
    lines = [ln.strip() for ln in str(msg).splitlines() if ln.strip()]
    msg = (lines[0] + (" [...]" if len(lines) > 1 else "")) if lines else type(exc).__name__
    return msg[len(command) + 2 :] if msg.startswith(f"{command}: ") else msg


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script.

    Arguments are checked (ranges, paths) before the command runs; a user error prints one line and
    returns 2, Ctrl-C prints one line and returns 130 (finished files are kept, half-written ones never
    appear: every writer is atomic). An `--out` folder this run created is removed again when the run
    fails or is interrupted while it is still empty.
    """
    command, out, stop = "", None, None
    try:
        try:
            check_mujoco_gl()  # before any import of mujoco, which fails on a bad value with a traceback
            args = build_parser().parse_args(argv)
        except SystemExit as exc:  # usage errors (one line, status 2) and --help (status 0)
            return exc.code if isinstance(exc.code, int) else 2
        command = args.command
        out = getattr(args, "out", None)
        stop = nearest_existing(Path(out)) if out is not None and not Path(out).exists() else None
        check_args(args)
        rc = int(args.func(args) or 0)
    except KeyboardInterrupt:
        _drop_if_empty(out, stop)
        kept = f"kept what finished in {out}" if out is not None and Path(out).exists() else "nothing written"
        print(f"trajpred{' ' + command if command else ''}: interrupted; {kept}", file=sys.stderr)
        return 130
    except USER_ERRORS + ENV_ERRORS as exc:
        _drop_if_empty(out, stop)
        print(f"trajpred{' ' + command if command else ''}: error: {_one_line(command, exc)}", file=sys.stderr)
        return 2
    except BaseException:  # a bug: its traceback, but no empty --out
        _drop_if_empty(out, stop)
        raise
    if rc != 0:
        _drop_if_empty(out, stop)
    return rc


def _drop_if_empty(out: str | None, stop: Path | None) -> None:
    """Remove an `--out` folder (and the parents) this run created, up to `stop`, when nothing is in them."""
    if out is not None and stop is not None:
        try:
            remove_empty_dirs(Path(out), stop)
        except OSError:
            pass


if __name__ == "__main__":
    sys.exit(main())
