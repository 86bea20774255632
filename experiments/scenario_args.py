"""Scenarios from the command line: a preset name or a scenario TOML file, a drive script put on the player,
and `trajpred scenarios` (the presets and the shipped example files, one line each)."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENARIO_DIR = ROOT / "sim" / "scenarios"  # shipped scenario files
DRIVES_DIR = ROOT / "assets" / "drives"  # shipped drive scripts


def is_scenario_file(name: str | None) -> bool:
    """Whether a scenario argument names a file (ends in .toml, or contains a path separator)."""
    return name is not None and (name.endswith(".toml") or "/" in name or "\\" in name)


def resolve_scenario(scenario_name: str | None, town_seed: int | None, seed: int):
    """The Scenario to drive: a scenario TOML file, a preset by name, or `random_town` with `town_seed` when no
    name is given.

    `random_town`'s seed is its town seed, so `--town-seed N` means `random_town` with seed N. A file's
    paths (its `[player] script`) are relative to the file; `--seed` other than 0 replaces the file's seed.
    """
    from sim.scenario import get_scenario, load_scenario

    if is_scenario_file(scenario_name):
        if town_seed is not None:
            raise ValueError(f"--town-seed = {town_seed}; a scenario file ({scenario_name}) names its own map")
        path = Path(scenario_name)
        if not path.is_file():
            raise ValueError(f"scenario file {scenario_name}: no such file; expected a scenario TOML file "
                             f"(see `trajpred scenarios`)")
        sc = load_scenario(path)
        return replace(sc, seed=seed) if seed else sc
    name = scenario_name or "random_town"
    if town_seed is not None:
        if name != "random_town":
            raise ValueError(f"--town-seed = {town_seed}; only random_town (or no scenario name) takes a town seed")
        if seed not in (0, town_seed):
            raise ValueError(f"--seed = {seed} and --town-seed = {town_seed}; random_town's seed is its town seed")
        seed = town_seed
    return get_scenario(name, seed=seed)


def load_script(path: str | Path):
    """A drive script file (timeline or wheel recording, `sim.script_spec`); errors name the file and field."""
    from sim.scenario import _read_text
    from sim.script_spec import parse_drive_script

    p = Path(path)
    if not p.is_file():
        raise ValueError(f"--script {path}: no such file; expected a drive script TOML file (see `trajpred scenarios`)")
    return parse_drive_script(_read_text(p), str(p))


def with_script(scenario, script):
    """`scenario` with a parsed drive script on its player: a recording replaces the driver; a timeline gives
    the scripted human its events (and the script's route and personality where it names them)."""
    pl = scenario.player
    if script.recording is not None:
        player = replace(pl, recording=script.recording, events=())
    else:
        player = replace(pl, events=script.events, recording=None, route=script.route or pl.route,
                         personality=script.personality or pl.personality)
    return replace(scenario, player=player)


def _short(lines: list[str], width: int = 100) -> str:
    """The first paragraph of `lines` as one line, cut to `width` characters."""
    words: list[str] = []
    for ln in lines:
        if not ln.strip():
            break
        words += ln.split()
    text = " ".join(words)
    return text if len(text) <= width else text[: width - 3].rstrip() + "..."


def _first_comment(path: Path) -> str:
    lines = path.read_text(encoding="utf-8").splitlines()
    comments = [ln.lstrip("#").strip() for ln in lines[: next((i for i, ln in enumerate(lines) if not ln.startswith("#")), len(lines))]]
    return _short(comments)


def scenario_lines() -> list[str]:
    """One line per preset (name: description), shipped scenario file and shipped drive script."""
    from sim.scenario import PRESETS

    lines = []
    for name, fn in sorted(PRESETS.items()):
        lines.append(f"preset  {name:<40} {_short((fn.__doc__ or '').strip().splitlines())}")
    for p in sorted(SCENARIO_DIR.glob("*.toml")):
        lines.append(f"file    {p.relative_to(ROOT).as_posix():<40} {_first_comment(p)}")
    for p in sorted(DRIVES_DIR.glob("*.toml")):
        kind = "recording" if "[recording]" in p.read_text(encoding="utf-8") else "timeline"
        lines.append(f"script  {p.relative_to(ROOT).as_posix():<40} ({kind}) {_first_comment(p)}")
    return lines


def _cmd(args: argparse.Namespace) -> int:
    print("\n".join(scenario_lines()))
    print("run: trajpred drive NAME|FILE.toml --out DIR [--script SCRIPT.toml]; trajpred teleop [NAME|FILE.toml]")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add the `scenarios` subcommand."""
    p = sub.add_parser("scenarios", help="list the scenario presets, the shipped scenario files and drive scripts")
    p.set_defaults(func=_cmd)
