"""The per-episode cache of `trajpred reproduce`: an `EpisodeLog` as one `.npz` of arrays plus a JSON header.

Nothing here is ever unpickled: the file is read with `np.load(allow_pickle=False)`, the header is JSON,
and every entry is validated (format version, case, config key, array shapes and lengths) before use.
An entry that fails (corrupt, empty, foreign, another version) is ignored with a one-line warning and
the episode is recomputed. Files of the old pickle cache (`<case>.pkl`) are never opened.

Layout of `<out>/cache/<key>/<case>.npz`: `header` (uint8 JSON: format, key, case, elapsed_s, method
names, the `media` tree with its arrays referenced by name), and columns
`pred_method/frame/agent/len (N,)`, `pred_points (sum len, 2)`; `track_agent/frame (M,)`, `track_values (M, 6)`;
`timings (K, 5)`; `warn_frame/agent (W,)`, `warn_dist (W,)`; `seen_agent/frame (S,)`; `light_frame (F,)`,
`light_phase (F, L)`; `m<i>` the media arrays.
"""

from __future__ import annotations

import json
import sys
import zipfile
from pathlib import Path

import numpy as np

from experiments.io import atomic_savez
from predictor.evaluation import EpisodeLog
from sim.types import LightPhase

FORMAT = "trajpred.episode_log/1"
N_TIMINGS = 5  # network, cost map, optimization, interpreter, total [ms]


class CacheError(ValueError):
    """A cache entry that cannot be used (the message says why)."""


def cache_path(out_dir: Path, key: str, case: str) -> Path:
    """Where the cached log of `case` under config `key` lives."""
    return Path(out_dir) / "cache" / key / f"{case}.npz"


# ------------------------------------------------------------------------------------ media tree
def _enc(x, arrays: dict):
    """JSON-able form of a nested value; arrays and bytes go into `arrays` and are referenced by name."""
    if isinstance(x, np.ndarray):
        name = f"m{len(arrays)}"
        arrays[name] = x
        return {"__array__": name}
    if isinstance(x, bytes):
        name = f"m{len(arrays)}"
        arrays[name] = np.frombuffer(x, dtype=np.uint8)
        return {"__bytes__": name}
    if isinstance(x, dict):
        return {"__dict__": [[_enc(k, arrays), _enc(v, arrays)] for k, v in x.items()]}
    if isinstance(x, tuple):
        return {"__tuple__": [_enc(v, arrays) for v in x]}
    if isinstance(x, list):
        return [_enc(v, arrays) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x)
    if x is None or isinstance(x, str):
        return x
    raise TypeError(f"episode cache: cannot store a {type(x).__name__} in the media tree")


def _dec(x, arrays):
    if isinstance(x, list):
        return [_dec(v, arrays) for v in x]
    if isinstance(x, dict):
        (tag, v), = x.items()
        if tag == "__array__":
            return arrays[v]
        if tag == "__bytes__":
            return arrays[v].tobytes()
        if tag == "__dict__":
            return {_dec(k, arrays): _dec(val, arrays) for k, val in v}
        if tag == "__tuple__":
            return tuple(_dec(e, arrays) for e in v)
        raise CacheError(f"unknown media tag {tag!r}")
    return x


# ------------------------------------------------------------------------------------ save / load
def save_log(path: Path, log: EpisodeLog, key: str) -> None:
    """Write `log` to `path` atomically (see the module docstring)."""
    methods = sorted({m for m, *_ in log.preds})
    index = {m: i for i, m in enumerate(methods)}
    pts = [np.asarray(p, dtype=np.float64).reshape(-1, 2) for *_, p in log.preds]
    track_rows = [(aid, f, v) for aid, tr in log.tracks.items() for f, v in tr.items()]
    seen = [(aid, f) for aid, fs in log.observed.items() for f in sorted(fs)]
    light_frames = list(log.lights)
    n_lights = len(log.lights[light_frames[0]]) if light_frames else 0
    media_arrays: dict = {}
    header = {"format": FORMAT, "key": key, "case": log.case, "elapsed_s": float(log.elapsed_s), "methods": methods,
              "media": _enc(log.media, media_arrays)}
    arrays = {
        "header": np.frombuffer(json.dumps(header).encode("utf-8"), dtype=np.uint8),
        "pred_method": np.array([index[m] for m, *_ in log.preds], dtype=np.int64),
        "pred_frame": np.array([f for _, f, _, _ in log.preds], dtype=np.int64),
        "pred_agent": np.array([a for _, _, a, _ in log.preds], dtype=np.int64),
        "pred_len": np.array([len(p) for p in pts], dtype=np.int64),
        "pred_points": np.concatenate(pts) if pts else np.zeros((0, 2)),
        "track_agent": np.array([r[0] for r in track_rows], dtype=np.int64),
        "track_frame": np.array([r[1] for r in track_rows], dtype=np.int64),
        "track_values": np.array([r[2] for r in track_rows], dtype=np.float64).reshape(-1, 6),
        "timings": np.array(log.timings, dtype=np.float64).reshape(-1, N_TIMINGS),
        "warn_frame": np.array([w[0] for w in log.warnings], dtype=np.int64),
        "warn_agent": np.array([w[1] for w in log.warnings], dtype=np.int64),
        "warn_dist": np.array([w[2] for w in log.warnings], dtype=np.float64),
        "seen_agent": np.array([s[0] for s in seen], dtype=np.int64),
        "seen_frame": np.array([s[1] for s in seen], dtype=np.int64),
        "light_frame": np.array(light_frames, dtype=np.int64),
        "light_phase": np.array([log.lights[f] for f in light_frames], dtype=np.int64).reshape(len(light_frames), n_lights),
        **media_arrays,
    }
    atomic_savez(path, **arrays)


def _column(z, name: str, ndim: int, dtype) -> np.ndarray:
    a = z[name]
    if a.ndim != ndim or not np.issubdtype(a.dtype, dtype):
        raise CacheError(f"{name} has shape {a.shape} and dtype {a.dtype}; expected {ndim}-D {np.dtype(dtype).name}")
    return a


def load_log(path: Path, key: str, case: str) -> EpisodeLog:
    """The log stored at `path`, validated against the config `key` and `case`.

    Raises:
        CacheError: for anything but a complete entry of this format, key and case.
    """
    try:
        with np.load(path, allow_pickle=False) as z:
            header = json.loads(_column(z, "header", 1, np.uint8).tobytes().decode("utf-8"))
            if not isinstance(header, dict) or header.get("format") != FORMAT:
                raise CacheError(f"format {header.get('format') if isinstance(header, dict) else None!r}; "
                                 f"expected {FORMAT!r}")
            if header.get("key") != key or header.get("case") != case:
                raise CacheError(f"entry of key {header.get('key')!r}, case {header.get('case')!r}; "
                                 f"expected {key!r}, {case!r}")
            c = {n: _column(z, n, 1, np.integer) for n in ("pred_method", "pred_frame", "pred_agent", "pred_len",
                                                           "track_agent", "track_frame", "warn_frame", "warn_agent",
                                                           "seen_agent", "seen_frame", "light_frame")}
            pts = _column(z, "pred_points", 2, np.floating)
            values = _column(z, "track_values", 2, np.floating)
            timings = _column(z, "timings", 2, np.floating)
            dist = _column(z, "warn_dist", 1, np.floating)
            phases = _column(z, "light_phase", 2, np.integer)
            methods = header["methods"]
            n = len(c["pred_method"])
            if not (len(c["pred_frame"]) == len(c["pred_agent"]) == len(c["pred_len"]) == n
                    and int(c["pred_len"].sum()) == len(pts) and pts.shape[1] == 2
                    and (n == 0 or (0 <= c["pred_method"].min() and c["pred_method"].max() < len(methods)))):
                raise CacheError("prediction columns disagree in length")
            if not (len(c["track_agent"]) == len(c["track_frame"]) == len(values) and values.shape[1] == 6):
                raise CacheError("track columns disagree in length")
            if not (len(c["warn_frame"]) == len(c["warn_agent"]) == len(dist)) or timings.shape[1] != N_TIMINGS:
                raise CacheError("warning or timing columns have the wrong shape")
            if len(c["seen_agent"]) != len(c["seen_frame"]) or len(c["light_frame"]) != len(phases):
                raise CacheError("observation or light columns disagree in length")
            media = _dec(header["media"], {k: z[k] for k in z.files if k.startswith("m") and k[1:].isdigit()})
    except CacheError:
        raise
    except (OSError, EOFError, ValueError, KeyError, TypeError, AttributeError, zipfile.BadZipFile,
            UnicodeDecodeError) as e:  # json.JSONDecodeError is a ValueError
        raise CacheError(f"unreadable ({type(e).__name__}: {e})") from None
    log = EpisodeLog(case=case, elapsed_s=float(header["elapsed_s"]), media=media)
    starts = np.concatenate([[0], np.cumsum(c["pred_len"])])
    for i in range(n):
        log.preds.append((methods[c["pred_method"][i]], int(c["pred_frame"][i]), int(c["pred_agent"][i]),
                          pts[starts[i]:starts[i + 1]]))
    for aid, f, v in zip(c["track_agent"].tolist(), c["track_frame"].tolist(), values.tolist()):
        log.tracks.setdefault(aid, {})[f] = tuple(v)
    log.timings = timings.tolist()
    log.warnings = list(zip(c["warn_frame"].tolist(), c["warn_agent"].tolist(), dist.tolist()))
    for aid, f in zip(c["seen_agent"].tolist(), c["seen_frame"].tolist()):
        log.observed.setdefault(aid, set()).add(f)
    for f, row in zip(c["light_frame"].tolist(), phases.tolist()):
        log.lights[f] = tuple(LightPhase(p) for p in row)
    return log


def cached_or_run(path: Path, key: str, case: str, run) -> EpisodeLog:
    """The valid cached log at `path`, else `run()`'s log (stored there). A bad entry gets a one-line warning."""
    if path.exists():
        try:
            return load_log(path, key, case)
        except CacheError as e:
            print(f"trajpred reproduce: ignoring cache entry {path}: {e}; recomputing", file=sys.stderr)
    log = run()
    save_log(path, log, key)
    return log
