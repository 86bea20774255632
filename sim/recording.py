"""Episode recordings as columnar arrays (the npz dataset schema, version 1) and tracks.csv text; no file I/O."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sim.labels import LabelParams, label_agent
from sim.lanemap import LaneMap
from sim.types import FRAME_DT, AgentKind, Snapshot

SCHEMA_VERSION = 1
TRACKS_HEADER = "frame,time_s,agent_id,kind,x,y,yaw,speed,accel,steer,lane_id"
KIND_CODES: dict[AgentKind, int] = {
    AgentKind.PLAYER: 0,
    AgentKind.OBSERVER: 1,
    AgentKind.AGENT: 2,
    AgentKind.PEDESTRIAN: 3,
}
FLOAT_FIELDS = ("x", "y", "yaw", "speed", "yaw_rate", "accel", "steer")  # [m, m, rad, m/s, rad/s, m/s^2, rad]
INT_FIELDS = ("frame", "agent_id", "kind", "lane_id", "label")
ARRAY_FIELDS = INT_FIELDS + FLOAT_FIELDS


@dataclass(frozen=True)
class EpisodeMeta:
    """Metadata stored as the `meta` JSON string of an episode file."""

    scenario: str
    seed: int
    town_seed: int | None
    map: str
    frame_dt: float = FRAME_DT  # [s]
    schema_version: int = SCHEMA_VERSION

    def __post_init__(self) -> None:
        if self.schema_version != SCHEMA_VERSION:
            raise ValueError(f"EpisodeMeta.schema_version = {self.schema_version!r}; expected {SCHEMA_VERSION}")
        if not isinstance(self.seed, int):
            raise ValueError(f"EpisodeMeta.seed = {self.seed!r}; expected an int")
        if self.town_seed is not None and not isinstance(self.town_seed, int):
            raise ValueError(f"EpisodeMeta.town_seed = {self.town_seed!r}; expected an int or None")
        if not (self.frame_dt > 0):
            raise ValueError(f"EpisodeMeta.frame_dt = {self.frame_dt!r}; expected > 0 [s]")

    def to_json(self) -> str:
        """The JSON text of the schema (keys sorted, so equal metas give equal bytes)."""
        return json.dumps(
            {
                "schema_version": self.schema_version,
                "scenario": self.scenario,
                "seed": self.seed,
                "town_seed": self.town_seed,
                "map": self.map,
                "frame_dt": self.frame_dt,
            },
            sort_keys=True,
        )

    @classmethod
    def from_json(cls, text: str) -> EpisodeMeta:
        """Parse and validate a `meta` string; ValueError names a missing key."""
        d = json.loads(text)
        for key in ("schema_version", "scenario", "seed", "town_seed", "map", "frame_dt"):
            if key not in d:
                raise ValueError(f"episode meta: missing key {key!r} in {text!r}")
        return cls(**{k: d[k] for k in ("scenario", "seed", "town_seed", "map", "frame_dt", "schema_version")})


def tracks_csv(snapshots: Sequence[Snapshot]) -> str:
    """tracks.csv text: the header, then one row per agent per frame (frame order, then agent order).

    Floats are written with 6 decimals, so equal trajectories give byte-identical files.
    """
    lines = [TRACKS_HEADER]
    for snap in snapshots:
        for a in snap.agents:
            lines.append(
                f"{snap.frame},{snap.time_s:.3f},{a.agent_id},{AgentKind(a.kind).value},"
                f"{a.x:.6f},{a.y:.6f},{a.yaw:.6f},{a.speed:.6f},{a.accel:.6f},{a.steer:.6f},{a.lane_id}"
            )
    return "\n".join(lines) + "\n"


def episode_arrays(
    snapshots: Sequence[Snapshot],
    meta: EpisodeMeta,
    lanemap: LaneMap | None,
    params: LabelParams | None = None,
) -> dict[str, np.ndarray]:
    """The arrays of one episode file (schema version 1), with policy labels.

    Rows are one per agent per frame, sorted by agent id then frame. `label` is the `Policy` of the
    future window (see `sim.labels`), -1 when incomplete and for pedestrians.

    Args:
        snapshots: the episode's snapshots in frame order.
        meta: episode metadata.
        lanemap: the map the lane ids refer to (None: labels from motion statistics only).
        params: label thresholds (None: the defaults).

    Returns:
        dict with int64 arrays `frame, agent_id, kind, lane_id, label`, float64 arrays `x, y, yaw, speed,
        yaw_rate, accel, steer` (R,), `light_phases` (T, L) int64 and `meta` (0-d str array, JSON).
    """
    if not snapshots:
        raise ValueError("episode_arrays: snapshots is empty; expected at least one frame")
    cols: dict[str, list] = {k: [] for k in ARRAY_FIELDS if k != "label"}
    for snap in snapshots:
        for a in snap.agents:
            cols["frame"].append(snap.frame)
            cols["agent_id"].append(a.agent_id)
            cols["kind"].append(KIND_CODES[AgentKind(a.kind)])
            cols["lane_id"].append(a.lane_id)
            for f in FLOAT_FIELDS:
                cols[f].append(getattr(a, f))
    out = {k: np.asarray(v, dtype=np.int64 if k in INT_FIELDS else np.float64) for k, v in cols.items()}
    order = np.lexsort((out["frame"], out["agent_id"]))
    out = {k: v[order] for k, v in out.items()}
    label = np.full(len(order), -1, dtype=np.int64)
    for aid in np.unique(out["agent_id"]):
        rows = np.flatnonzero(out["agent_id"] == aid)
        if out["kind"][rows[0]] == KIND_CODES[AgentKind.PEDESTRIAN]:
            continue
        # Frames of one agent are consecutive in the sorted rows; a gap splits the agent into pieces.
        breaks = np.flatnonzero(np.diff(out["frame"][rows]) != 1) + 1
        for piece in np.split(rows, breaks):
            label[piece] = label_agent(
                out["x"][piece],
                out["y"][piece],
                out["yaw"][piece],
                out["speed"][piece],
                out["accel"][piece],
                out["lane_id"][piece],
                lanemap,
                params or LabelParams(),
            )
    out["label"] = label
    n_lights = max(len(s.light_phases) for s in snapshots)
    phases = np.full((len(snapshots), n_lights), -1, dtype=np.int64)
    for i, s in enumerate(snapshots):
        phases[i, : len(s.light_phases)] = [int(p) for p in s.light_phases]
    out["light_phases"] = phases
    out["meta"] = np.array(meta.to_json())
    return out


def validate_episode(arrays: dict[str, np.ndarray] | np.lib.npyio.NpzFile) -> EpisodeMeta:
    """Check an episode file's arrays against the schema; returns its metadata.

    Raises:
        ValueError: naming the missing or inconsistent array.
    """
    keys = set(arrays.keys())
    for k in ARRAY_FIELDS + ("light_phases", "meta"):
        if k not in keys:
            raise ValueError(f"episode: missing array {k!r} (have {sorted(keys)})")
    meta = EpisodeMeta.from_json(str(arrays["meta"]))
    n = len(arrays["frame"])
    for k in ARRAY_FIELDS:
        if arrays[k].shape != (n,):
            raise ValueError(f"episode: array {k!r} has shape {arrays[k].shape}; expected ({n},)")
    return meta


def player_frame_count(arrays: dict[str, np.ndarray] | np.lib.npyio.NpzFile) -> int:
    """Number of player rows (frames) in an episode's arrays."""
    return int(np.sum(np.asarray(arrays["kind"]) == KIND_CODES[AgentKind.PLAYER]))
