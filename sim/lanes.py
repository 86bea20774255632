"""The records a lane map is made of: lanes with typed boundaries, traffic lights, stop lines, crosswalks, references."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import shapely

from sim.geometry import arc_length, drop_duplicates, resample
from sim.types import BoundaryType, LightPhase, Policy


def _as_polyline(name: str, pts: np.ndarray) -> np.ndarray:
    arr = np.asarray(pts, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name}: expected an (K, 2) array of points [m], got shape {arr.shape}")
    if len(arr) < 2:
        raise ValueError(f"{name}: a polyline needs at least 2 points, got {len(arr)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: polyline has non-finite coordinates")
    return arr


@dataclass(frozen=True)
class Lane:
    """One lane (or CommonRoad lanelet).

    Attributes:
        lane_id: unique id.
        centerline: (K, 2) [m] world frame, in the direction of travel.
        left: (K_l, 2) [m] left boundary polyline (same direction).
        right: (K_r, 2) [m] right boundary polyline (same direction).
        left_type, right_type: boundary markings.
        speed_limit: [m/s].
        successors: ids of lanes that continue this one.
        successor_policies: policy each successor realises (FORWARD, TURN_LEFT or TURN_RIGHT).
        left_neighbor, right_neighbor: same-direction adjacent lane ids or None.
        road_id: id of the road (or -1), connectors: the intersection id in `intersection_id`.
        intersection_id: id of the intersection this connector lane crosses, or -1.
    """

    lane_id: int
    centerline: np.ndarray
    left: np.ndarray
    right: np.ndarray
    left_type: BoundaryType = BoundaryType.SOLID
    right_type: BoundaryType = BoundaryType.SOLID
    speed_limit: float = 13.9  # [m/s]
    successors: tuple[int, ...] = ()
    successor_policies: tuple[Policy, ...] = ()
    left_neighbor: int | None = None
    right_neighbor: int | None = None
    road_id: int = -1
    intersection_id: int = -1

    def __post_init__(self) -> None:
        object.__setattr__(self, "centerline", drop_duplicates(_as_polyline(f"lane {self.lane_id} centerline", self.centerline)))
        object.__setattr__(self, "left", _as_polyline(f"lane {self.lane_id} left bound", self.left))
        object.__setattr__(self, "right", _as_polyline(f"lane {self.lane_id} right bound", self.right))
        if len(self.centerline) < 2:
            raise ValueError(f"lane {self.lane_id} centerline: has zero length")
        if not (self.speed_limit > 0):
            raise ValueError(f"lane {self.lane_id} speed_limit = {self.speed_limit!r}; expected > 0 [m/s]")
        if len(self.successors) != len(self.successor_policies):
            raise ValueError(
                f"lane {self.lane_id}: successors {self.successors} and successor_policies "
                f"{self.successor_policies} differ in length"
            )

    @cached_property
    def length(self) -> float:
        """Centre-line length [m] (computed on first use; the lane is frozen)."""
        return float(arc_length(self.centerline)[-1])

    @property
    def width(self) -> float:
        """Mean lane width [m]: the distance from each of about ten points along the centre line to the left bound
        plus that to the right bound, averaged. (Pairing the resampled bounds point by point, as before session 27,
        drifts apart wherever one bound is longer than the other, e.g. on a curve: 151 m on a curved highway lane.)"""
        c = shapely.points(resample(self.centerline, max(self.length / 10, 0.5)))
        left, right = shapely.LineString(self.left), shapely.LineString(self.right)
        return float(np.mean(shapely.distance(c, left) + shapely.distance(c, right)))


@dataclass(frozen=True)
class TrafficLight:
    """A signal head; its phase is a pure function of the step count.

    The cycle is green -> amber -> red, `offset_s` shifts it per approach.
    """

    light_id: int
    position: tuple[float, float]  # [m] world, where the pole stands
    green_s: float = 12.0  # [s]
    amber_s: float = 3.0  # [s]
    red_s: float = 15.0  # [s]
    offset_s: float = 0.0  # [s]

    def __post_init__(self) -> None:
        for name in ("green_s", "amber_s", "red_s"):
            v = getattr(self, name)
            if not (v >= 0) or not math.isfinite(v):
                raise ValueError(f"light {self.light_id} {name} = {v!r}; expected a finite duration >= 0 [s]")
        if self.cycle_s <= 0:
            raise ValueError(f"light {self.light_id}: cycle length is 0; expected green_s + amber_s + red_s > 0")

    @property
    def cycle_s(self) -> float:
        """Cycle length [s]."""
        return self.green_s + self.amber_s + self.red_s

    def time_to_green(self, step: int, dt: float = 0.1) -> float:
        """[s] from frame `step` until the light next turns GREEN (0 while GREEN; inf without a green phase): the
        signal timing (SPaT) that a light broadcasts to connected vehicles."""
        if self.green_s <= 0:
            return math.inf
        t = round((step * dt + self.offset_s) % self.cycle_s, 9)
        return 0.0 if t < self.green_s else round(self.cycle_s - t, 9)

    def phase(self, step: int, dt: float = 0.1) -> LightPhase:
        """Phase at integer frame `step` with frame period `dt` [s]."""
        t = (step * dt + self.offset_s) % self.cycle_s
        t = round(t, 9)
        if t < self.green_s:
            return LightPhase.GREEN
        if t < self.green_s + self.amber_s:
            return LightPhase.AMBER
        return LightPhase.RED


@dataclass(frozen=True)
class StopLine:
    """Stop line across `lane_id` at arc length `s` [m], segment p0-p1, controlled by `light_id` (-1: none)."""

    stop_id: int
    lane_id: int
    s: float  # [m] along the lane
    p0: tuple[float, float]  # [m]
    p1: tuple[float, float]  # [m]
    light_id: int = -1


@dataclass(frozen=True)
class Crosswalk:
    """A pedestrian crossing: a centre segment p0-p1 [m] and a width [m]."""

    crosswalk_id: int
    p0: tuple[float, float]
    p1: tuple[float, float]
    width: float = 3.0  # [m]


@dataclass(frozen=True)
class Reference:
    """A reference line of a policy: (M, 2) polyline [m] starting at the projection of the pose, lanes it follows."""

    policy: Policy
    points: np.ndarray
    lane_ids: tuple[int, ...]
    speed_limit: float  # [m/s] lowest limit along it
