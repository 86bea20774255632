"""The records a CommonRoad file becomes: `Track`, `LoadWarning`, `CommonRoadScenario` (see `sim.commonroad`)."""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from sim.lanemap import LaneMap


@dataclass(frozen=True)
class Track:
    """The recorded trajectory of one dynamic obstacle, one row per consecutive time step.

    Attributes:
        obstacle_id: CommonRoad obstacle id (agent id for exported sim episodes).
        time_steps: (T,) int consecutive time steps (multiply by the scenario's dt for seconds).
        xy: (T, 2) [m] world frame, centre of the obstacle's shape.
        yaw: (T,) [rad] orientation as recorded.
        v: (T,) [m/s] speed.
        length, width: [m] footprint.
        kind: CommonRoad obstacle type ("car", "truck", ...).
    """

    obstacle_id: int
    time_steps: np.ndarray  # (T,) int
    xy: np.ndarray  # (T, 2) [m]
    yaw: np.ndarray  # (T,) [rad]
    v: np.ndarray  # (T,) [m/s]
    length: float = 4.5  # [m]
    width: float = 1.8  # [m]
    kind: str = "car"

    def __post_init__(self) -> None:
        ts = np.asarray(self.time_steps)
        if ts.ndim != 1 or len(ts) < 1 or not np.issubdtype(ts.dtype, np.integer):
            raise ValueError(f"track {self.obstacle_id} time_steps: expected a non-empty (T,) int array, got {ts!r}")
        gaps = np.flatnonzero(np.diff(ts) != 1)
        if len(gaps):
            raise ValueError(
                f"track {self.obstacle_id} time_steps jump from {ts[gaps[0]]} to {ts[gaps[0] + 1]}; "
                "expected consecutive steps"
            )
        arrays = {"xy": (len(ts), 2), "yaw": (len(ts),), "v": (len(ts),)}
        for name, shape in arrays.items():
            arr = np.asarray(getattr(self, name), dtype=float)
            if arr.shape != shape:
                raise ValueError(f"track {self.obstacle_id} {name}: expected shape {shape}, got {arr.shape}")
            bad = np.flatnonzero(~np.isfinite(arr.reshape(len(ts), -1)).all(axis=1))
            if len(bad):
                raise ValueError(
                    f"track {self.obstacle_id} {name}: row {bad[0]} (time step {ts[bad[0]]}) is "
                    f"{arr[bad[0]].tolist()}; expected finite values"
                )
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "time_steps", ts.astype(np.int64))
        for name in ("length", "width"):
            val = getattr(self, name)
            if not (val > 0 and math.isfinite(val)):
                raise ValueError(f"track {self.obstacle_id} {name} = {val!r}; expected a finite > 0 [m]")

    def index_of(self, time_step: int) -> int | None:
        """Row of `time_step`, or None when the obstacle is not recorded then."""
        k = int(time_step) - int(self.time_steps[0])
        return k if 0 <= k < len(self.time_steps) else None


@dataclass(frozen=True)
class LoadWarning:
    """Something in a file that was skipped or defaulted while reading it.

    Attributes:
        kind: the class of problem, e.g. "duplicate id", "degenerate lanelet", "missing speed limit" (the
            per-file counts are by kind).
        element: the element as the file names it, e.g. '<dynamicObstacle id="373">'.
        message: one line: what was found and what was done.
    """

    kind: str
    element: str
    message: str


@dataclass(frozen=True)
class CommonRoadScenario:
    """A loaded CommonRoad scenario.

    Attributes:
        benchmark_id: the file's benchmarkID.
        dt: [s] time-step size.
        lanemap: the lanelet network as a `LaneMap` (name = benchmark_id).
        tracks: every usable dynamic obstacle's trajectory.
        static_obstacles: footprints, each a (K, 2) [m] world polygon.
        light_ids: CommonRoad id of each TrafficLight, indexed by its light_id.
        source: the file read ("" for a buffer).
        warnings: what was skipped or defaulted while reading, in file order.
    """

    benchmark_id: str
    dt: float  # [s]
    lanemap: LaneMap
    tracks: tuple[Track, ...]
    static_obstacles: tuple[np.ndarray, ...] = ()
    light_ids: tuple[int, ...] = ()
    source: str = ""
    warnings: tuple[LoadWarning, ...] = ()

    def __post_init__(self) -> None:
        if not (self.dt > 0 and math.isfinite(self.dt)):
            raise ValueError(f"CommonRoadScenario.dt = {self.dt!r}; expected a positive step [s]")

    def track(self, obstacle_id: int) -> Track:
        """Track by obstacle id; KeyError names the id."""
        for tr in self.tracks:
            if tr.obstacle_id == obstacle_id:
                return tr
        raise KeyError(f"obstacle {obstacle_id} not in scenario {self.benchmark_id!r}")

    @property
    def warning_counts(self) -> dict[str, int]:
        """{warning kind: how many}, in order of first occurrence."""
        return dict(Counter(w.kind for w in self.warnings))
