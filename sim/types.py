"""Shared enums and frozen records of the closed loop: policies, light phases, agents, snapshots."""

from __future__ import annotations

import enum
from dataclasses import dataclass


class Policy(enum.IntEnum):
    """High-level policy labels of the paper (Sec. IV-A); the integer is the network's class index."""

    FORWARD = 0
    YIELD = 1
    TURN_LEFT = 2
    TURN_RIGHT = 3
    LANE_CHANGE_LEFT = 4
    LANE_CHANGE_RIGHT = 5


class LightPhase(enum.IntEnum):
    """Traffic-light phase."""

    GREEN = 0
    AMBER = 1
    RED = 2


class BoundaryType(enum.IntEnum):
    """Lane boundary marking: SOLID must not be crossed, BROKEN may be, NONE is unmarked (intersections)."""

    SOLID = 0
    BROKEN = 1
    NONE = 2


class AgentKind(str, enum.Enum):
    """Role of an agent in the scene (the `kind` column of tracks.csv)."""

    PLAYER = "player"
    OBSERVER = "observer"
    AGENT = "agent"
    PEDESTRIAN = "pedestrian"


@dataclass(frozen=True)
class AgentState:
    """State of one agent after a frame, world frame, rear-axle centre for cars.

    Attributes are in SI units: x, y [m]; yaw [rad]; speed [m/s] (body longitudinal);
    yaw_rate [rad/s]; accel [m/s^2] (longitudinal); steer [rad] (front wheel angle, 0 for
    pedestrians); lane_id (-1 when off every lane).
    """

    agent_id: int
    kind: AgentKind
    x: float  # [m]
    y: float  # [m]
    yaw: float  # [rad]
    speed: float  # [m/s]
    yaw_rate: float  # [rad/s]
    accel: float  # [m/s^2]
    steer: float  # [rad]
    lane_id: int
    length: float = 4.5  # [m]
    width: float = 1.8  # [m]


@dataclass(frozen=True)
class Snapshot:
    """Frozen view of the world after one 0.1 s frame; everything but the physics reads this."""

    frame: int
    time_s: float  # [s]
    agents: tuple[AgentState, ...]
    light_phases: tuple[LightPhase, ...]  # indexed by TrafficLight.light_id

    def agent(self, agent_id: int) -> AgentState:
        """Return the state of `agent_id`; raises KeyError naming the id when absent."""
        for a in self.agents:
            if a.agent_id == agent_id:
                return a
        raise KeyError(f"agent_id {agent_id} not in snapshot (have {[a.agent_id for a in self.agents]})")


@dataclass(frozen=True)
class Command:
    """Driver command: front steering angle [rad] and pedal in [-1, 1] (+ throttle, - brake)."""

    steer: float  # [rad]
    pedal: float  # [-1, 1]

    def __post_init__(self) -> None:
        if not (-1.0 <= self.pedal <= 1.0) or self.pedal != self.pedal:
            raise ValueError(f"Command.pedal = {self.pedal!r}; expected a number in [-1, 1]")
        if self.steer != self.steer:
            raise ValueError(f"Command.steer = {self.steer!r}; expected a finite angle [rad]")


FRAME_DT = 0.1  # [s] observation/prediction period (10 Hz)

# Agent ids of every episode: the player (the car predicted in the paper cases) and the observer (whose
# sensors see the scene), then traffic cars from FIRST_TRAFFIC_ID and pedestrians from FIRST_PEDESTRIAN_ID.
PLAYER_ID, OBSERVER_ID, FIRST_TRAFFIC_ID, FIRST_PEDESTRIAN_ID = 0, 1, 2, 100
