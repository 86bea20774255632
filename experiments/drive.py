"""`trajpred drive`: run a scenario (or replay a CommonRoad file) and write tracks.csv, videos and a rerun recording."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from experiments.io import atomic_savez, atomic_write_bytes, atomic_write_text
from experiments.media import FrameMedia
from sim.types import FRAME_DT, AgentKind, Snapshot

OBSERVER_ID, PLAYER_ID = 1, 0
_CR_GAP_M = 15.0  # [m] observer gap behind the followed CommonRoad vehicle


def _pose_at(track, t: float, dt: float) -> tuple[float, float, float, float] | None:
    """Centre (x, y) [m], yaw [rad], speed [m/s] of a CommonRoad track at time `t` [s], or None when absent."""
    k = t / dt - float(track.time_steps[0])
    n = len(track.time_steps)
    if k < -1e-9 or k > n - 1 + 1e-9:
        return None
    i = int(min(max(math.floor(k), 0), max(n - 2, 0)))
    u = min(max(k - i, 0.0), 1.0) if n > 1 else 0.0
    j = min(i + 1, n - 1)
    xy = (1 - u) * track.xy[i] + u * track.xy[j]
    yaw = track.yaw[i] + u * math.remainder(track.yaw[j] - track.yaw[i], math.tau)
    return float(xy[0]), float(xy[1]), float(yaw), float((1 - u) * track.v[i] + u * track.v[j])


def replay_commonroad(
    path: str | Path, seconds: float | None = None, follow_id: int | None = None, callbacks=()
) -> dict:
    """Replay a CommonRoad scenario in MuJoCo: its lanelet map as the world, its vehicles as kinematic cars.

    The followed vehicle (default: the longest recorded, ties to the lowest id) becomes the player (id 0),
    the other vehicles agents 2.. (in obstacle-id order). The observer (id 1) is a kinematic camera car that
    drives the followed vehicle's own path `_CR_GAP_M` (bumper gap) behind it: replayed traffic does not
    react, so a dynamic observer would be rammed in dense recorded traffic. Time 0 is the followed vehicle's first recorded step; vehicles outside their
    recorded span are parked off the map and left out of the snapshots.

    Returns:
        dict with snapshots, lanemap, meta (`EpisodeMeta`), reason and followed (obstacle id -> agent id).
    """
    from sim.car import CarParams
    from sim.commonroad import load_commonroad
    from sim.recording import EpisodeMeta
    from sim.world import CarSpec, Divergence, WorldSpec, build_world, snapshot, step

    cr = load_commonroad(path)
    lm, dt = cr.lanemap, cr.dt
    tracks = [t for t in cr.tracks if t.kind not in ("pedestrian", "bicycle")]
    if not tracks:
        raise ValueError(f"{path}: no vehicle trajectories to replay")
    if follow_id is None:
        followed = min(tracks, key=lambda t: (-len(t.time_steps), t.obstacle_id))
    else:
        followed = next((t for t in tracks if t.obstacle_id == follow_id), None)
        if followed is None:
            raise ValueError(
                f"--follow = {follow_id}: no vehicle with that id in {path} "
                f"(have {sorted(t.obstacle_id for t in tracks)[:20]}...)"
            )
    others = sorted((t for t in tracks if t is not followed), key=lambda t: t.obstacle_id)
    ids = {followed.obstacle_id: PLAYER_ID} | {t.obstacle_id: 2 + k for k, t in enumerate(others)}
    t0 = float(followed.time_steps[0]) * dt
    frames = int(math.floor((len(followed.time_steps) - 1) * dt / FRAME_DT + 1e-9))
    if seconds is not None:
        frames = min(frames, int(round(seconds / FRAME_DT)))
    if frames < 1:
        raise ValueError(f"{path}: vehicle {followed.obstacle_id} is recorded for less than one frame")
    params = {
        t.obstacle_id: CarParams(length=t.length, width=t.width, wheelbase=0.6 * t.length, track=0.85 * t.width)
        for t in [followed, *others]
    }
    park = lm.bounds_min - 100.0

    def rear_poses(frame: int) -> dict[int, tuple[float, float, float, float]]:
        out = {}
        for k, t in enumerate([followed, *others]):
            pose = _pose_at(t, t0 + frame * FRAME_DT, dt)
            if pose is None:
                out[ids[t.obstacle_id]] = (float(park[0] - 10.0 * k), float(park[1]), 0.0, 0.0)
                continue
            x, y, yaw, v = pose
            hw = params[t.obstacle_id].wheelbase / 2
            out[ids[t.obstacle_id]] = (x - hw * math.cos(yaw), y - hw * math.sin(yaw), yaw, v)
        return out

    def present(frame: int) -> set[int]:
        return {OBSERVER_ID} | {
            ids[t.obstacle_id] for t in [followed, *others] if _pose_at(t, t0 + frame * FRAME_DT, dt) is not None
        }

    # The observer's path: the followed vehicle's centres, extended backwards along its first heading.
    path = followed.xy
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    head0 = float(followed.yaw[0])
    back = _CR_GAP_M + (followed.length + CarParams().length) / 2  # centre to centre

    def observer_pose(frame: int) -> tuple[float, float, float, float]:
        k = min(max((t0 + frame * FRAME_DT) / dt - float(followed.time_steps[0]), 0.0), len(arc) - 1.0)
        s_obs = float(np.interp(k, np.arange(len(arc)), arc)) - back
        v = float(np.interp(k, np.arange(len(arc)), followed.v))
        if s_obs < 0:
            cx, cy, yaw = path[0, 0] + s_obs * math.cos(head0), path[0, 1] + s_obs * math.sin(head0), head0
        else:
            j = int(min(np.searchsorted(arc, s_obs, side="right") - 1, len(arc) - 2))
            u = (s_obs - arc[j]) / max(arc[j + 1] - arc[j], 1e-9)
            cx, cy = (1 - u) * path[j] + u * path[j + 1]
            yaw = float(followed.yaw[j] + u * math.remainder(followed.yaw[j + 1] - followed.yaw[j], math.tau))
        hw = CarParams().wheelbase / 2
        return float(cx - hw * math.cos(yaw)), float(cy - hw * math.sin(yaw)), yaw, v

    def poses(frame: int) -> dict[int, tuple[float, float, float, float]]:
        return rear_poses(frame) | {OBSERVER_ID: observer_pose(frame)}

    start = poses(0)
    cars = [
        CarSpec(
            ids[t.obstacle_id],
            AgentKind.PLAYER if t is followed else AgentKind.AGENT,
            *start[ids[t.obstacle_id]][:3],
            params=params[t.obstacle_id],
            kinematic=True,
        )
        for t in [followed, *others]
    ]
    cars.insert(1, CarSpec(OBSERVER_ID, AgentKind.OBSERVER, *start[OBSERVER_ID][:3], kinematic=True))
    world = build_world(lm, WorldSpec(tuple(cars)))

    def keep(snap: Snapshot) -> Snapshot:
        live = present(snap.frame)
        return Snapshot(snap.frame, snap.time_s, tuple(a for a in snap.agents if a.agent_id in live), snap.light_phases)

    snap = keep(snapshot(world))
    snaps, reason = [snap], "duration"
    for cb in callbacks:
        cb(snap, world)
    for f in range(1, frames + 1):
        try:
            snap = keep(step(world, {}, kinematic_poses=poses(f)))
        except Divergence as exc:
            reason = f"divergence: {exc.reason}"
            break
        snaps.append(snap)
        for cb in callbacks:
            cb(snap, world)
    meta = EpisodeMeta(scenario=f"commonroad:{cr.benchmark_id}", seed=0, town_seed=None, map=lm.name or cr.benchmark_id)
    return {
        "snapshots": tuple(snaps),
        "lanemap": lm,
        "meta": meta,
        "reason": reason,
        "followed": {str(k): v for k, v in ids.items()},
    }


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
        run = lambda cbs: replay_commonroad(commonroad, seconds, follow_id, cbs)  # noqa: E731
        title = Path(commonroad).stem
    else:
        from sim.episode import run_episode

        scenario = resolve_scenario(scenario_name, town_seed, seed)
        run = lambda cbs: _from_result(run_episode(scenario, seconds, cbs))  # noqa: E731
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


def _from_result(res) -> dict:
    from sim.recording import EpisodeMeta

    sc = res.scenario
    meta = EpisodeMeta(scenario=sc.name, seed=sc.seed, town_seed=sc.town_seed, map=res.lanemap.name or sc.map)
    return {"snapshots": res.snapshots, "lanemap": res.lanemap, "meta": meta, "reason": res.reason}


def _write_outputs(out: Path, rec: dict, files: list[Path], export_commonroad: bool) -> dict:
    from sim.recording import episode_arrays, tracks_csv

    snaps = rec["snapshots"]
    files.append(atomic_write_text(out / "tracks.csv", tracks_csv(snaps)))
    arrays = episode_arrays(snaps, rec["meta"], rec["lanemap"])
    files.append(atomic_savez(out / "episode.npz", **arrays))
    if export_commonroad:
        files.append(
            atomic_write_bytes(
                out / "episode.xml", episode_commonroad_xml(arrays, rec["lanemap"], rec["meta"].scenario)
            )
        )
    kinds = {a.agent_id: AgentKind(a.kind).value for s in snaps for a in s.agents}
    summary = {
        "scenario": rec["meta"].scenario,
        "seed": rec["meta"].seed,
        "town_seed": rec["meta"].town_seed,
        "map": rec["meta"].map,
        "frames": len(snaps),
        "agents": {str(k): v for k, v in sorted(kinds.items())},
        "reason": rec["reason"],
        "files": sorted(p.name for p in files) + ["summary.json"],
    }
    summary.update({k: v for k, v in rec.items() if k == "followed"})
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
