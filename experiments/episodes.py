"""Validated reads of collected episode files and comparison of their recorded collection configuration.

A truncated, corrupt or foreign `episode_*.npz` is a one-line ValueError naming the file (never a
BadZipFile or zlib traceback); nothing is unpickled.
"""

from __future__ import annotations

import json
import math
import zipfile
import zlib
from pathlib import Path

import numpy as np

# What numpy's npz reader raises on a damaged file: a cut zip, a bad deflate stream, a short array.
_READ_ERRORS = (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error)
CONFIG_FILE = "collect.json"  # the collection's configuration, written by `trajpred collect`


def read_episode_file(path: str | Path) -> tuple[dict[str, np.ndarray], dict]:
    """Load and check one episode file; returns (arrays, meta dict).

    Raises:
        ValueError: naming the file: unreadable (truncated, not an npz), a missing array, inconsistent
            lengths or a bad meta.
    """
    from sim.recording import validate_episode

    p = Path(path)
    try:
        with np.load(p, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except _READ_ERRORS as exc:
        first = str(exc).splitlines()[0] if str(exc) else ""
        raise ValueError(f"{p}: not a readable episode file ({type(exc).__name__}: {first})") from None
    try:
        meta = json.loads(str(arrays.get("meta", "{}")))
    except ValueError as exc:
        raise ValueError(f"{p}: not a valid episode file: its meta is not JSON ({exc})") from None
    try:
        validate_episode(arrays)
        if np.asarray(arrays["light_phases"]).ndim != 2:
            raise ValueError(f"array 'light_phases' has shape {arrays['light_phases'].shape}; expected (T, L)")
    except ValueError as exc:
        raise ValueError(f"{p}: not a valid episode file: {exc}") from None
    return arrays, meta


def first_difference(recorded: object, requested: object, where: str = "") -> tuple[str, object, object] | None:
    """The first (field path, recorded, requested) where two JSON-like values differ, or None when they match.

    Floats compare with a relative tolerance of 1e-9 (derived geometry may differ in the last bit across CPUs).
    """
    if isinstance(recorded, dict) and isinstance(requested, dict):
        for k in sorted(set(recorded) | set(requested)):
            sub = f"{where}.{k}" if where else str(k)
            if k not in recorded or k not in requested:
                return sub, recorded.get(k), requested.get(k)
            diff = first_difference(recorded[k], requested[k], sub)
            if diff:
                return diff
        return None
    if isinstance(recorded, (list, tuple)) and isinstance(requested, (list, tuple)):
        if len(recorded) != len(requested):
            return f"{where} (length)", len(recorded), len(requested)
        for i, (a, b) in enumerate(zip(recorded, requested)):
            diff = first_difference(a, b, f"{where}[{i}]")
            if diff:
                return diff
        return None
    num = (int, float)
    if isinstance(recorded, num) and isinstance(requested, num) and not isinstance(recorded, bool):
        return None if math.isclose(recorded, requested, rel_tol=1e-9, abs_tol=1e-12) else (where, recorded, requested)
    return None if recorded == requested else (where, recorded, requested)


def check_episode_folder(folder: str | Path, flag: str = "--data") -> int:
    """Check every `episode_*.npz` of a training folder before training; returns how many there are.

    Each file must load and validate, and when the folder has a `collect.json`, each file's recorded
    collection seed and length must match it (a folder mixing two collections is refused).

    Raises:
        ValueError: naming `flag`, the folder or the bad file and what is wrong.
    """
    d = Path(folder)
    if not d.is_dir():
        raise ValueError(f"{flag} {d}: {'is a file' if d.exists() else 'no such folder'}; expected a folder of "
                         "episode_*.npz files (trajpred collect --out)")
    paths = sorted(d.glob("episode_*.npz"))
    if not paths:
        raise ValueError(f"{flag} {d}: no episode_*.npz files; expected a folder written by trajpred collect")
    config = read_config(d)
    for p in paths:
        _, meta = read_episode_file(p)
        rec = meta.get("collect")
        if config is not None and isinstance(rec, dict):
            for key in ("seed", "seconds"):
                if first_difference(rec.get(key), config.get(key)):
                    raise ValueError(f"{flag} {d}: {p.name} was collected with {key} = {rec.get(key)!r} but "
                                     f"{CONFIG_FILE} says {config.get(key)!r}; expected one collection per folder")
    return len(paths)


def read_config(folder: str | Path) -> dict | None:
    """The folder's recorded collection configuration (`collect.json`, else a legacy `summary.json`), or None."""
    for name in (CONFIG_FILE, "summary.json"):
        p = Path(folder) / name
        if p.is_file():
            try:
                data = json.loads(p.read_text(encoding="utf-8"))
            except (OSError, ValueError) as exc:
                raise ValueError(f"{p}: not readable JSON ({exc}); delete it or use a new folder") from None
            if not isinstance(data, dict):
                raise ValueError(f"{p}: holds a {type(data).__name__}; expected a JSON object")
            return data
    return None
