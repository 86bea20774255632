"""What a world holds, as frozen specs: cars, static obstacles, pedestrians, the two clocks."""

from __future__ import annotations

import colorsys
import math
from bisect import bisect_right
from dataclasses import dataclass, field

import numpy as np

from sim.car import CarParams
from sim.geometry import arc_length, box_corners
from sim.types import FRAME_DT, AgentKind

OBSTACLE_SIZE = {"cone": (0.2, 0.2, 0.36), "barrier": (1.0, 0.2, 0.5)}  # [m] half extents x, y, z
PEDESTRIAN_SIZE = 0.5  # [m] footprint length and width reported for pedestrians


def _finite(name: str, v: float) -> None:
    if not (isinstance(v, (int, float)) and math.isfinite(v)):
        raise ValueError(f"{name} = {v!r}; expected a finite number")


@dataclass(frozen=True)
class CarSpec:
    """One car at its initial pose (rear-axle centre, world frame)."""

    agent_id: int
    kind: AgentKind
    x: float  # [m]
    y: float  # [m]
    yaw: float  # [rad]
    speed: float = 0.0  # [m/s] initial
    rgba: tuple[float, float, float, float] | None = None  # None: a distinct colour from the id
    params: CarParams = field(default_factory=CarParams)
    kinematic: bool = False  # replayed (mocap) car, e.g. CommonRoad tracks

    def __post_init__(self) -> None:
        if not isinstance(self.agent_id, int) or self.agent_id < 0:
            raise ValueError(f"CarSpec.agent_id = {self.agent_id!r}; expected an int >= 0")
        if not isinstance(self.kind, AgentKind) or self.kind == AgentKind.PEDESTRIAN:
            raise ValueError(f"CarSpec.kind = {self.kind!r}; expected AgentKind PLAYER, OBSERVER or AGENT")
        for name in ("x", "y", "yaw", "speed"):
            _finite(f"CarSpec.{name}", getattr(self, name))
        if not 0 <= self.speed <= 100 or max(abs(self.x), abs(self.y)) > 1e6:
            raise ValueError(f"CarSpec (x, y, speed) = ({self.x!r}, {self.y!r}, {self.speed!r}); "
                             "expected |x|, |y| <= 1e6 [m] and a speed in [0, 100] [m/s]")
        if self.rgba is not None and (len(self.rgba) != 4 or not all(0 <= c <= 1 for c in self.rgba)):
            raise ValueError(f"CarSpec.rgba = {self.rgba!r}; expected 4 numbers in [0, 1]")


@dataclass(frozen=True)
class ObstacleSpec:
    """A static construction-site obstacle that cars collide with."""

    kind: str  # "cone" | "barrier"
    x: float  # [m]
    y: float  # [m]
    yaw: float = 0.0  # [rad]

    def __post_init__(self) -> None:
        if self.kind not in OBSTACLE_SIZE:
            raise ValueError(f"ObstacleSpec.kind = {self.kind!r}; expected one of {sorted(OBSTACLE_SIZE)}")
        for name in ("x", "y", "yaw"):
            _finite(f"ObstacleSpec.{name}", getattr(self, name))

    def footprint(self) -> np.ndarray:
        """(4, 2) [m] corners of the footprint, counter-clockwise, world frame."""
        hx, hy, _ = OBSTACLE_SIZE[self.kind]
        return box_corners(self.x, self.y, self.yaw, hx, hy)


@dataclass(frozen=True)
class PedestrianSpec:
    """A kinematic pedestrian walking a polyline at constant speed from a start time, waiting at both ends."""

    agent_id: int
    path: tuple[tuple[float, float], ...]  # [m] world
    speed: float  # [m/s]
    start_time_s: float  # [s]

    def __post_init__(self) -> None:
        if not isinstance(self.agent_id, int) or self.agent_id < 0:
            raise ValueError(f"PedestrianSpec.agent_id = {self.agent_id!r}; expected an int >= 0")
        pts = tuple((float(p[0]), float(p[1])) for p in self.path)
        if len(pts) < 2 or not np.all(np.isfinite(pts)) or np.max(np.abs(pts)) > 1e6:
            raise ValueError(f"PedestrianSpec.path = {self.path!r}; expected >= 2 finite (x, y) points within +-1e6 [m]")
        if np.sum(np.linalg.norm(np.diff(np.array(pts), axis=0), axis=1)) <= 0:
            raise ValueError(f"PedestrianSpec.path = {self.path!r}; expected a path of positive length")
        object.__setattr__(self, "path", pts)
        if not (self.speed > 0 and math.isfinite(self.speed)):
            raise ValueError(f"PedestrianSpec.speed = {self.speed!r}; expected a finite speed > 0 [m/s]")
        if not (self.start_time_s >= 0 and math.isfinite(self.start_time_s)):
            raise ValueError(f"PedestrianSpec.start_time_s = {self.start_time_s!r}; expected a finite time >= 0 [s]")

    def position_at(self, frame: int, frame_dt: float = FRAME_DT) -> tuple[float, float, float, float]:
        """(x [m], y [m], yaw [rad], speed [m/s]) at integer `frame`; a pure function of the frame."""
        pts, seg, seg_len, cum = self._geometry()
        t = frame * frame_dt - self.start_time_s
        dist = min(max(t, 0.0) * self.speed, cum[-1])
        moving = 0.0 < t and dist < cum[-1]
        k = min(max(bisect_right(self.__dict__["_cum_list"], dist) - 1, 0), len(cum) - 2)  # `segment_of`, scalar
        while seg_len[k] == 0 and k > 0:
            k -= 1
        u = (dist - cum[k]) / seg_len[k] if seg_len[k] > 0 else 0.0
        x, y = pts[k] + u * seg[k]
        return float(x), float(y), float(math.atan2(seg[k, 1], seg[k, 0])), self.speed if moving else 0.0

    def _geometry(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(points, segments, segment lengths, cumulative arc length) of the path, computed once (read-only)."""
        cached = self.__dict__.get("_geom")
        if cached is None or "_cum_list" not in self.__dict__:
            pts = np.array(self.path)
            seg = np.diff(pts, axis=0)
            cached = (pts, seg, np.linalg.norm(seg, axis=1), arc_length(pts))
            for a in cached:
                a.setflags(write=False)
            object.__setattr__(self, "_geom", cached)  # a cache, not a field: eq, hash and repr ignore it
            object.__setattr__(self, "_cum_list", cached[3].tolist())
        return cached


@dataclass(frozen=True)
class WorldSpec:
    """Everything placed in one world: cars, obstacles, pedestrians and the two clocks."""

    cars: tuple[CarSpec, ...]
    obstacles: tuple[ObstacleSpec, ...] = ()
    pedestrians: tuple[PedestrianSpec, ...] = ()
    physics_dt: float = 0.01  # [s]
    frame_dt: float = FRAME_DT  # [s]

    def __post_init__(self) -> None:
        object.__setattr__(self, "cars", tuple(self.cars))
        object.__setattr__(self, "obstacles", tuple(self.obstacles))
        object.__setattr__(self, "pedestrians", tuple(self.pedestrians))
        ids = [c.agent_id for c in self.cars] + [p.agent_id for p in self.pedestrians]
        dup = sorted({i for i in ids if ids.count(i) > 1})
        if dup:
            raise ValueError(f"WorldSpec: duplicate agent ids {dup}; expected unique ids over cars and pedestrians")
        if not (1e-4 <= self.physics_dt <= 0.05):
            raise ValueError(f"WorldSpec.physics_dt = {self.physics_dt!r}; expected a stable step in [1e-4, 0.05] [s]")
        if not (self.frame_dt >= self.physics_dt and math.isfinite(self.frame_dt)):
            raise ValueError(f"WorldSpec.frame_dt = {self.frame_dt!r}; expected >= physics_dt {self.physics_dt} [s]")
        ratio = self.frame_dt / self.physics_dt
        if abs(ratio - round(ratio)) > 1e-6:
            raise ValueError(
                f"WorldSpec.frame_dt = {self.frame_dt!r}; expected a multiple of physics_dt {self.physics_dt}"
            )

    @property
    def substeps(self) -> int:
        """Physics steps per frame."""
        return round(self.frame_dt / self.physics_dt)


def car_colour(agent_id: int) -> tuple[float, float, float, float]:
    """A distinct saturated colour per id (golden-ratio hue spacing)."""
    r, g, b = colorsys.hsv_to_rgb((0.07 + 0.618034 * agent_id) % 1.0, 0.75, 0.9)
    return (r, g, b, 1.0)
