"""`trajpred drive`: run a scenario (or replay a CommonRoad file) and write tracks.csv, videos and a rerun recording."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from experiments.io import atomic_savez, atomic_write_bytes, atomic_write_text
from experiments.media import FrameMedia
from sim.types import FRAME_DT, AgentKind


def resolve_scenario(scenario_name: str | None, town_seed: int | None, seed: int):
    """The Scenario to drive: a preset by name, or `random_town` with `town_seed` when no name is given.

    `random_town`'s seed is its town seed, so `--town-seed N` means `random_town` with seed N.
    """
    from sim.scenario import get_scenario

    name = scenario_name or "random_town"
    if town_seed is not None:
        if name != "random_town":
            raise ValueError(f"--town-seed = {town_seed}; only random_town (or no scenario name) takes a town seed")
        if seed not in (0, town_seed):
            raise ValueError(f"--seed = {seed} and --town-seed = {town_seed}; random_town's seed is its town seed")
        seed = town_seed
    return get_scenario(name, seed=seed)


def drive(
    scenario_name: str | None,
    out_dir: str | Path,
    *,
    town_seed: int | None = None,
    seconds: float | None = None,
    seed: int = 0,
    video: bool | None = None,
    rerun: bool = False,
    commonroad: str | Path | None = None,
    follow_id: int | None = None,
    export_commonroad: bool = False,
    width: int = 640,
    height: int = 480,
) -> dict:
    """Run one episode and write its outputs into `out_dir`, each file atomically.

    Always writes `tracks.csv` (header `frame,time_s,agent_id,kind,x,y,yaw,speed,accel,steer,lane_id`),
    `episode.npz` (the dataset schema, with labels) and `summary.json`; with `video` also `observer.mp4`
    (boxes, IDs and speeds drawn) and `birdseye.mp4`; with `rerun` `episode.rrd`; with `export_commonroad`
    `episode.xml` (CommonRoad 2020a, lanelet map and every car's trajectory).

    Args:
        scenario_name: a registered preset; None means `random_town`.
        out_dir: output folder (created).
        town_seed: town of `random_town`.
        seconds: duration [s] (default: the scenario's, or the followed CommonRoad track's).
        seed: scenario seed.
        video: render headless to mp4; None means on exactly when no scenario is named (the foundation form
            `trajpred drive --town-seed N`).
        rerun: render headless to a rerun recording.
        commonroad: a CommonRoad XML file to replay instead of a scenario (its map built as the world, its
            vehicles kinematic, the observer following `follow_id`, default the longest-recorded vehicle).
        follow_id: the CommonRoad obstacle id the observer follows.
        export_commonroad: also write the episode as CommonRoad XML.
        width, height: image size [px].

    Returns:
        A summary dict (scenario, frames, agents, reason, files).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if video is None:
        video = scenario_name is None and commonroad is None
    if commonroad is not None:
        if scenario_name is not None or town_seed is not None:
            raise ValueError("--commonroad replays a file; do not also give a scenario name or --town-seed")
        from experiments.replay import replay_commonroad

        run = lambda cbs: replay_commonroad(commonroad, seconds, follow_id, cbs)  # noqa: E731
        title = Path(commonroad).stem
    else:
        from controllers.build import run_episode

        scenario = resolve_scenario(scenario_name, town_seed, seed)
        run = lambda cbs: run_episode(scenario, seconds, cbs)  # noqa: E731
        title = scenario.name
    media = None
    files: list[Path] = []
    try:
        if video or rerun:
            media = FrameMedia(out, None, title, video, rerun, width, height)
        rec = run([media] if media is not None else [])
        if media is not None:
            files += media.close()
    except BaseException:
        if media is not None:
            media.abort()
        raise
    return _write_outputs(out, rec, files, export_commonroad)


def _meta(res):
    """The `EpisodeMeta` of a run: the replay's, or the scenario's."""
    from sim.recording import EpisodeMeta

    if "meta" in res.info:
        return res.info["meta"]
    sc = res.scenario
    return EpisodeMeta(scenario=sc.name, seed=sc.seed, town_seed=sc.town_seed, map=res.lanemap.name or sc.map)


def _write_outputs(out: Path, res, files: list[Path], export_commonroad: bool) -> dict:
    from sim.recording import episode_arrays, tracks_csv

    snaps, meta = res.snapshots, _meta(res)
    files.append(atomic_write_text(out / "tracks.csv", tracks_csv(snaps)))
    arrays = episode_arrays(snaps, meta, res.lanemap)
    files.append(atomic_savez(out / "episode.npz", **arrays))
    if export_commonroad:
        files.append(
            atomic_write_bytes(
                out / "episode.xml", episode_commonroad_xml(arrays, res.lanemap, meta.scenario)
            )
        )
    kinds = {a.agent_id: AgentKind(a.kind).value for s in snaps for a in s.agents}
    summary = {
        "scenario": meta.scenario,
        "seed": meta.seed,
        "town_seed": meta.town_seed,
        "map": meta.map,
        "frames": len(snaps),
        "agents": {str(k): v for k, v in sorted(kinds.items())},
        "reason": res.reason,
        "files": sorted(p.name for p in files) + ["summary.json"],
    }
    summary.update({k: v for k, v in res.info.items() if k == "followed"})
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2, sort_keys=True) + "\n")
    return summary


def episode_commonroad_xml(arrays: dict[str, np.ndarray], lanemap, name: str) -> bytes:
    """A recorded episode's cars as CommonRoad 2020a XML with its lanelet map (centre of each car's box)."""
    from sim.car import CarParams
    from sim.commonroad import commonroad_xml, tracks_from_arrays

    cars = arrays["kind"] != 3
    half_wb = CarParams().wheelbase / 2  # the box centre is half a wheelbase ahead of the rear axle
    yaw = arrays["yaw"][cars]
    x = arrays["x"][cars] + half_wb * np.cos(yaw)
    y = arrays["y"][cars] + half_wb * np.sin(yaw)
    tracks = tracks_from_arrays(
        arrays["agent_id"][cars], arrays["frame"][cars], x, y, yaw, arrays["speed"][cars], FRAME_DT
    )
    safe = "".join(c if c.isalnum() else "" for c in name.title()) or "Episode"
    return commonroad_xml(lanemap, tracks, FRAME_DT, f"ZAM_{safe}-1_1_T-1")


def _cmd(args: argparse.Namespace) -> int:
    summary = drive(
        args.scenario,
        args.out,
        town_seed=args.town_seed,
        seconds=args.seconds,
        seed=args.seed,
        video=args.video,
        rerun=args.rerun,
        commonroad=args.commonroad,
        follow_id=args.follow,
        export_commonroad=args.export_commonroad,
        width=args.width,
        height=args.height,
    )
    print(
        f"trajpred drive: {summary['scenario']}: {summary['frames']} frames ({summary['reason']}); wrote "
        + ", ".join(str(Path(args.out) / f) for f in summary["files"])
    )
    return 0


def _positive(text: str) -> float:
    v = float(text)
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a duration > 0 [s]")
    return v


def register(sub: argparse._SubParsersAction) -> None:
    """Add the `drive` subcommand."""
    p = sub.add_parser("drive", help="run a scenario headless; write tracks.csv, videos and a rerun recording")
    p.add_argument("scenario", nargs="?", default=None, help="preset name (default: random_town)")
    p.add_argument("--town-seed", type=int, default=None, help="town of random_town")
    p.add_argument("--seconds", type=_positive, default=None, help="duration [s] (default: the scenario's)")
    p.add_argument("--seed", type=int, default=0, help="scenario seed")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument(
        "--video",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="write observer.mp4 and birdseye.mp4 (default: on when no scenario is named)",
    )
    p.add_argument("--rerun", action="store_true", help="write episode.rrd")
    p.add_argument("--commonroad", default=None, help="replay a CommonRoad XML file instead of a scenario")
    p.add_argument("--follow", type=int, default=None, help="CommonRoad obstacle id the observer follows")
    p.add_argument("--export-commonroad", action="store_true", help="also write episode.xml (CommonRoad 2020a)")
    p.add_argument("--width", type=int, default=640, help="image width [px]")
    p.add_argument("--height", type=int, default=480, help="image height [px]")
    p.set_defaults(func=_cmd)
