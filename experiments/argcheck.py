"""Checks of parsed command-line arguments before any work: numeric ranges and paths, each naming its flag.

`experiments.cli.main` calls `check_args` for every command, so a bad flag value or an unusable path is a
one-line error before a simulation, a collection or a training starts, and before `--out` is created.
Arguments are found by their destination name, so a command module needs no code of its own for them.
"""

from __future__ import annotations

import argparse
import math

from experiments.io import check_input_file, check_output_dir, check_output_file

_SEED_MAX = 2**32 - 1
# dest -> (low, high, whether an int is required, what is expected); bounds inclusive unless noted in `open`.
RANGES: dict[str, tuple[float, float, bool, str]] = {
    "seed": (0, _SEED_MAX, True, f"an int in [0, {_SEED_MAX}]"),
    "town_seed": (0, _SEED_MAX, True, f"an int in [0, {_SEED_MAX}]"),
    "town_seed0": (0, _SEED_MAX, True, f"an int in [0, {_SEED_MAX}]"),
    "episodes": (1, 100_000, True, "an int in [1, 100000]"),
    "workers": (1, 256, True, "an int in [1, 256]"),
    "seeds": (0, 10_000, True, "an int in [0, 10000]"),
    "validation": (0, 1000, True, "an int in [0, 1000]"),
    "validation_seed0": (0, _SEED_MAX, True, f"an int in [0, {_SEED_MAX}]"),
    "seconds": (0.1, 3600.0, False, "a duration in [0.1, 3600] [s]"),
    "minutes": (0.01, 60.0, False, "a duration in [0.01, 60] [min]"),
    "cars": (2, 42, True, "an int in [2, 42]"),
    "width": (16, 4096, True, "an int in [16, 4096] [px]"),
    "height": (16, 4096, True, "an int in [16, 4096] [px]"),
    "epochs": (1, 100_000, True, "an int in [1, 100000]"),
    "obs_frames": (2, 1000, True, "an int in [2, 1000] [frames]"),
    "stride": (1, 1000, True, "an int in [1, 1000] [frames]"),
    "batch_size": (1, 1_000_000, True, "an int in [1, 1000000]"),
    "hidden": (1, 4096, True, "an int in [1, 4096]"),
    "layers": (1, 16, True, "an int in [1, 16]"),
    "modes": (0, 16, True, "an int in [0, 16]"),
    "patience": (0, 100_000, True, "an int in [0, 100000]"),
    "threads": (1, 256, True, "an int in [1, 256]"),
    "lr": (1e-12, 10.0, False, "a learning rate in (0, 10]"),
    "dropout": (0.0, 0.99, False, "a probability in [0, 0.99]"),
    "weight_decay": (0.0, 10.0, False, "a number in [0, 10]"),
    "val_fraction": (0.01, 0.99, False, "a fraction in [0.01, 0.99]"),
}
FILE_OUT_COMMANDS = ("train",)  # their --out is a file (a checkpoint); every other --out is a folder
INPUT_FILES = ("commonroad", "policy_net", "rnn", "files", "start")  # dests naming files to read


def flag(dest: str) -> str:
    """The command-line spelling of an argument destination."""
    return "--" + dest.replace("_", "-") if dest != "files" else "FILES"


def check_ranges(args: argparse.Namespace) -> None:
    """ValueError naming the flag for a value outside its physical or sensible range (NaN and inf included)."""
    for dest, (lo, hi, integral, expected) in RANGES.items():
        v = getattr(args, dest, None)
        if v is None or isinstance(v, bool):
            continue
        if not isinstance(v, (int, float)):
            continue
        ok = math.isfinite(v) and lo <= v <= hi and (not integral or float(v).is_integer())
        if not ok:
            raise ValueError(f"{flag(dest)} = {v!r}; expected {expected}")


def check_paths(args: argparse.Namespace) -> None:
    """ValueError naming the flag for an input that cannot be read or an output that cannot be written."""
    for dest in INPUT_FILES:
        v = getattr(args, dest, None)
        for p in (v if isinstance(v, list) else [v] if v is not None else []):
            check_input_file(p, flag(dest))
    if getattr(args, "data", None) is not None:
        from experiments.episodes import check_episode_folder

        check_episode_folder(args.data, "--data")
    if getattr(args, "report", None) is not None:
        check_output_file(args.report, "--report")
    out = getattr(args, "out", None)
    if out is not None:
        (check_output_file if args.command in FILE_OUT_COMMANDS else check_output_dir)(out, "--out")


def check_args(args: argparse.Namespace) -> None:
    """All checks of this module, ranges first (cheap), then paths."""
    check_ranges(args)
    check_paths(args)
