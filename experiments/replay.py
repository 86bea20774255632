"""A CommonRoad recording replayed in MuJoCo: its lanelet map as the world, its vehicles as kinematic cars."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from sim.car import CarParams
from sim.commonroad import load_commonroad
from sim.episode import Episode, EpisodeResult, run
from sim.recording import EpisodeMeta
from sim.types import FRAME_DT, OBSERVER_ID, PLAYER_ID, AgentKind
from sim.world import CarSpec, WorldSpec

CR_GAP_M = 15.0  # [m] observer gap behind the followed CommonRoad vehicle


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
) -> EpisodeResult:
    """Replay a CommonRoad scenario in MuJoCo: its lanelet map as the world, its vehicles as kinematic cars.

    The followed vehicle (default: the longest recorded, ties to the lowest id) becomes the player (id 0),
    the other vehicles agents 2.. (in obstacle-id order). The observer (id 1) is a kinematic camera car that
    drives the followed vehicle's own path `CR_GAP_M` (bumper gap) behind it: replayed traffic does not
    react, so a dynamic observer would be rammed in dense recorded traffic. Time 0 is the followed vehicle's first recorded step; vehicles outside their
    recorded span are parked off the map and left out of the snapshots.

    Runs through the same loop as a scenario (`sim.episode.run`: kinematic cars, no controllers).

    Returns:
        The `sim.episode.EpisodeResult`; its info holds "meta" (`EpisodeMeta`) and "followed" (obstacle id ->
        agent id).
    """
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
    back = CR_GAP_M + (followed.length + CarParams().length) / 2  # centre to centre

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
    ep = Episode(lm, WorldSpec(tuple(cars)), {}, kinematic_poses=poses, visible=present)
    res = run(ep, frames, callbacks)
    meta = EpisodeMeta(scenario=f"commonroad:{cr.benchmark_id}", seed=0, town_seed=None, map=lm.name or cr.benchmark_id)
    return replace(res, info={"meta": meta, "followed": {str(k): v for k, v in ids.items()}})
