"""`trajpred collect`: many diverse labelled episodes in parallel processes, resumable, one npz file per episode."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections import Counter
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from experiments.io import atomic_savez, atomic_write_text
from experiments.pool import add_backend_args, check_backend, imap_jobs
from sim.types import Policy

DEFAULT_EPISODES = 52  # about 31,000 player frames, 29,000 labelled: more than the paper's 21,260
HIGHWAY_EVERY = 4  # with --highways every 4th episode (index % 4 == 3) is a highway: 20-35 m/s in the data
JAM_AT = 1  # with --jams the episodes of index % HIGHWAY_EVERY == JAM_AT are stop-and-go highway queues
DEFAULT_SECONDS = 60.0  # [s] random-town episode length
TOWN_SEEDS = 1000  # town seeds are drawn from range(TOWN_SEEDS)


def episode_path(out_dir: str | Path, index: int) -> Path:
    """File of episode `index`."""
    return Path(out_dir) / f"episode_{index:05d}.npz"


def episode_scenario(index: int, seed: int = 0, seconds: float = DEFAULT_SECONDS, highways: bool = False,
                     jams: bool = False):
    """The scenario of collection episode `index`: a pure function of (seed, index).

    Every episode is `random_town` on a random training town seed (below TOWN_SEEDS, far below the
    evaluation seeds from 100000; it draws the player's start, personality, route of intentions and
    lane-change times, pedestrians and a construction site) with a fresh episode seed for the drivers and
    the traffic, a random traffic density and red-light-running chance; the first intention alternates
    between right (odd indices) and left (even ones). The paper's cases and `lane_change` are evaluation
    scenes and never collected: their maps are not towns. Episodes are named ``collect_town``, so that the
    episode meta rebuilds the map from `town_seed`. With `highways`, every HIGHWAY_EVERY-th episode is instead
    `random_highway` on a training seed (named ``collect_highway``): highway speeds (80-120 km/h limits) with
    lane changes in dense traffic, so that features and networks see 20-35 m/s. With `jams`, every HIGHWAY_EVERY-th
    episode from index JAM_AT is a `highway_jam` on a training seed (named ``collect_jam``): stop-and-go queues at
    0-15 m/s on a multi-lane highway, the congested-freeway regime that the towns and the free-flowing highways lack.
    """
    from sim.scenario import get_scenario

    rng = np.random.default_rng([seed, index, 2019])
    ep_seed = int(rng.integers(0, 2**31 - 1))
    if highways and index % HIGHWAY_EVERY == HIGHWAY_EVERY - 1:
        sc = get_scenario("random_highway", seed=int(rng.integers(0, TOWN_SEEDS)))
        return replace(sc, name="collect_highway", seed=ep_seed, duration_s=float(seconds))
    if jams and index % HIGHWAY_EVERY == JAM_AT:
        sc = get_scenario("highway_jam", seed=int(rng.integers(0, TOWN_SEEDS)))
        return replace(sc, name="collect_jam", seed=ep_seed, duration_s=float(seconds))
    sc = get_scenario("random_town", seed=int(rng.integers(0, TOWN_SEEDS)))
    first_turn = "right" if index % 2 else "left"  # both turns early in every small collection
    player = replace(sc.player, route=(first_turn,) + sc.player.route[1:])
    return replace(
        sc,
        name="collect_town",
        player=player,
        seed=ep_seed,
        duration_s=float(seconds),
        traffic=int(rng.integers(2, 13)),
        red_light_run_prob=float(rng.choice([0.0, 0.1, 0.2, 0.5])),
    )


def episode_config(index: int, seed: int, seconds: float, scenario=None, highways: bool = False,
                   jams: bool = False) -> dict:
    """The full configuration of collection episode `index` as JSON data (stored in its meta as "collect")."""
    sc = scenario if scenario is not None else episode_scenario(index, seed, seconds, highways, jams)
    return json.loads(json.dumps({"index": index, "seed": seed, "seconds": float(seconds), "scenario": asdict(sc)}))


def run_one(index: int, seed: int, seconds: float, out_dir: str, highways: bool = False, jams: bool = False) -> dict:
    """Run, label and save collection episode `index` (atomically); returns its statistics.

    The episode's meta holds, besides the schema's keys, its whole collection configuration under
    "collect" (index, collection seed, seconds and the scenario's every field), so a resume can check it.
    """
    from controllers.build import run_episode
    from sim.recording import EpisodeMeta, episode_arrays

    start, cpu = time.perf_counter(), time.process_time()
    sc = episode_scenario(index, seed, seconds, highways, jams)
    res = run_episode(sc)
    meta = EpisodeMeta(scenario=sc.name, seed=sc.seed, town_seed=sc.town_seed, map=res.lanemap.name or sc.map)
    arrays = episode_arrays(res.snapshots, meta, res.lanemap)
    full = {**json.loads(meta.to_json()), "collect": episode_config(index, seed, seconds, sc)}
    arrays["meta"] = np.array(json.dumps(full, sort_keys=True))
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    atomic_savez(episode_path(out_dir, index), **arrays)
    return {
        "index": index,
        "frames": len(res.snapshots) - 1,
        "rows": int(len(arrays["frame"])),
        "cars": sum(1 for a in res.snapshots[-1].agents if a.kind.name != "PEDESTRIAN"),
        "wall_s": wall,
        "cpu_s": cpu,
        "reason": res.reason,
        "scenario": sc.name,
    }


def _run_task(task: tuple[int, int, float, str, bool, bool]) -> dict:
    return run_one(*task)


_FLAGS = {"seed": "--seed", "seconds": "--seconds", "index": "episode index"}


def _refuse(out: Path, what: str, field: str, recorded: object, requested: object) -> ValueError:
    name = _FLAGS.get(field, field)
    return ValueError(f"collect: {what} was collected with {name} = {recorded!r}, but this run asks for "
                      f"{requested!r}; use a new --out or delete {out}")


def episodes_to_run(out: Path, n_episodes: int, seed: int, seconds: float, highways: bool = False,
                    jams: bool = False) -> list[int]:
    """Indices of `out` to (re)compute: missing or unreadable files; ValueError for a folder of another collection.

    A file whose recorded configuration differs from this request (or that records none, from an older
    trajpred) refuses the whole folder; a truncated or corrupt file is recomputed with a warning.
    """
    from experiments.episodes import CONFIG_FILE, first_difference, read_config, read_episode_file

    if not out.exists():
        return list(range(n_episodes))
    config = read_config(out)
    for key, want in (("seed", seed), ("seconds", float(seconds))):
        if config is not None and key in config and first_difference(config[key], want):
            raise _refuse(out, f"{out} ({CONFIG_FILE if (out / CONFIG_FILE).exists() else 'summary.json'})",
                          key, config[key], want)
    todo = []
    for i in range(n_episodes):
        path = episode_path(out, i)
        if not path.exists():
            todo.append(i)
            continue
        try:
            _, meta = read_episode_file(path)
        except ValueError as exc:
            print(f"trajpred collect: warning: {exc}; recomputing it", file=sys.stderr)
            todo.append(i)
            continue
        rec = meta.get("collect")
        if not isinstance(rec, dict):
            raise ValueError(f"collect: {path} records no collection configuration (written by an older trajpred); "
                             f"use a new --out or delete {out}")
        for key, want in (("seed", seed), ("seconds", float(seconds)), ("index", i)):
            if first_difference(rec.get(key), want):
                raise _refuse(out, str(path), key, rec.get(key), want)
        diff = first_difference(rec.get("scenario"), episode_config(i, seed, seconds, None, highways, jams)["scenario"],
                                "scenario")
        if diff:
            raise _refuse(out, f"{path} (the episode plan changed since)", *diff)
    return todo


def label_counts(out_dir: str | Path, indices) -> dict:
    """Label counts over the given episode files: player rows and all car rows, by policy name."""
    player, cars = Counter(), Counter()
    frames = 0
    for i in indices:
        with np.load(episode_path(out_dir, i)) as d:
            lab, kind = d["label"], d["kind"]
            frames += int(np.sum(kind == 0))
            for counter, mask in ((player, kind == 0), (cars, kind != 3)):
                vals, cnt = np.unique(lab[mask & (lab >= 0)], return_counts=True)
                counter.update({Policy(int(v)).name: int(c) for v, c in zip(vals, cnt)})
    order = [p.name for p in Policy]
    return {
        "player_frames": frames,
        "labelled_player_frames": int(sum(player.values())),
        "player": {k: int(player.get(k, 0)) for k in order},
        "all_cars": {k: int(cars.get(k, 0)) for k in order},
    }


def collect(
    n_episodes: int = DEFAULT_EPISODES,
    workers: int = 2,
    out_dir: str | Path = "data/collect",
    seed: int = 0,
    seconds: float = DEFAULT_SECONDS,
    progress: bool = True,
    backend: str = "local",
    address: str | None = None,
    highways: bool = False,
    jams: bool = False,
) -> dict:
    """Collect `n_episodes` episodes into `out_dir` with `workers` processes, skipping finished ones.

    Each finished episode is one atomically written `episode_<index>.npz`, so an interrupted run keeps
    its finished episodes and a rerun runs only the missing indices (no duplicates). A rerun resumes only
    a folder of the same request: `collect.json` (written first) and every kept episode's recorded
    configuration must match `seed`, `seconds` and the episode plan, else ValueError (nothing is written);
    a truncated or corrupt episode file is recomputed with a warning. Ends by writing `summary.json` with
    the label counts and the simulation rate. `backend`/`address`: local processes or Ray
    (`experiments.pool`); the episode files do not depend on them. `highways`: every HIGHWAY_EVERY-th
    episode a `random_highway`; `jams`: every HIGHWAY_EVERY-th from index JAM_AT a `highway_jam` (see
    `episode_scenario`).

    Returns:
        The summary dict (also printed by the CLI).
    """
    if not isinstance(n_episodes, int) or n_episodes < 1:
        raise ValueError(f"collect: n_episodes = {n_episodes!r}; expected an int >= 1")
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"collect: workers = {workers!r}; expected an int >= 1")
    if not (isinstance(seconds, (int, float)) and 1.0 <= seconds <= 3600):
        raise ValueError(f"collect: seconds = {seconds!r}; expected a duration in [1, 3600] [s]")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"collect: seed = {seed!r}; expected an int >= 0")
    check_backend(backend, address)
    out = Path(out_dir)
    todo = episodes_to_run(out, n_episodes, seed, seconds, highways, jams)
    out.mkdir(parents=True, exist_ok=True)
    for stale in out.glob(".episode_*.tmp"):  # temporary files of a killed run
        stale.unlink(missing_ok=True)
    from experiments.episodes import CONFIG_FILE

    atomic_write_text(out / CONFIG_FILE, json.dumps({"seed": seed, "seconds": float(seconds)}, indent=2) + "\n")
    tasks = [(i, seed, float(seconds), str(out), bool(highways), bool(jams)) for i in todo]
    results: list[dict] = []
    start = time.perf_counter()
    from tqdm import tqdm

    bar = tqdm(total=n_episodes, initial=n_episodes - len(todo), unit="ep", disable=not progress, desc="collect")
    try:
        for _, r in imap_jobs(tasks, _run_task, workers, backend, address):
            results.append(r)
            bar.update(1)
    finally:
        bar.close()
    wall = time.perf_counter() - start
    # Per core: frames over the workers' CPU seconds (robust to other load on the machine); the wall-clock
    # rate per worker is reported too.
    cpu_s = sum(r["cpu_s"] for r in results)
    worker_s = sum(r["wall_s"] for r in results)
    frames, rows = sum(r["frames"] for r in results), sum(r["rows"] for r in results)
    summary = {
        "episodes": n_episodes,
        "ran_now": len(results),
        "skipped_existing": n_episodes - len(todo),
        "seed": seed,
        "seconds": float(seconds),
        "highways": bool(highways),
        "jams": bool(jams),
        "workers": workers,
        "wall_s": round(wall, 3),
        "frames_per_s_per_core": round(frames / cpu_s, 1) if cpu_s > 0 else None,
        "agent_frames_per_s_per_core": round(rows / cpu_s, 1) if cpu_s > 0 else None,
        "frames_per_wall_s_per_worker": round(frames / worker_s, 1) if worker_s > 0 else None,
        "mean_cars": round(sum(r.get("cars", 0) for r in results) / len(results), 1) if results else None,
        "diverged": sorted(r["index"] for r in results if r["reason"] != "duration"),
        "labels": label_counts(out, range(n_episodes)),
    }
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    return summary


def _cmd(args: argparse.Namespace) -> int:
    s = collect(args.episodes, args.workers, args.out, seed=args.seed, seconds=args.seconds,
                progress=sys.stderr.isatty(), backend=args.backend, address=args.address, highways=args.highways,
                jams=args.jams)  # no progress bar in logs and pipes
    lab = s["labels"]
    print(
        f"trajpred collect: {s['episodes']} episodes in {args.out} ({s['ran_now']} run now, "
        f"{s['skipped_existing']} already there); {lab['player_frames']} player frames, "
        f"{lab['labelled_player_frames']} labelled"
    )
    print("player label counts: " + ", ".join(f"{k}={v}" for k, v in lab["player"].items()))
    print("all-car label counts: " + ", ".join(f"{k}={v}" for k, v in lab["all_cars"].items()))
    if s["frames_per_s_per_core"] is not None:
        print(
            f"simulation: {s['frames_per_s_per_core']} frames/s per core with {s['mean_cars']} cars on average "
            f"({s['agent_frames_per_s_per_core']} agent-frames/s per core, CPU time; "
            f"{s['frames_per_wall_s_per_worker']} frames per wall second per worker), no rendering"
        )
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add the `collect` subcommand."""
    p = sub.add_parser("collect", help="collect labelled episodes in parallel (resumable)")
    p.add_argument("--episodes", type=int, default=DEFAULT_EPISODES, help=f"number of episodes ({DEFAULT_EPISODES})")
    p.add_argument("--workers", type=int, default=max(1, min(4, os.cpu_count() or 1)), help="processes")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--seed", type=int, default=0, help="collection seed")
    p.add_argument("--seconds", type=float, default=DEFAULT_SECONDS, help="random-town episode length [s]")
    p.add_argument("--highways", action="store_true",
                   help=f"every {HIGHWAY_EVERY}th episode a random highway (80-120 km/h) instead of a town")
    p.add_argument("--jams", action="store_true",
                   help=f"every {HIGHWAY_EVERY}th episode (index {JAM_AT}, {JAM_AT + HIGHWAY_EVERY}, ...) a stop-and-go "
                        "highway queue (highway_jam) instead of a town")
    add_backend_args(p)
    p.set_defaults(func=_cmd)
