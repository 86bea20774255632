"""The controller interface of the closed loop: what a controller sees (`Observation`) and what it is (`Controller`).

`sim.episode` runs an episode with whatever controllers it is handed; `controllers/` implements them and
turns a scenario spec into them (`controllers.build`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol

from sim.lanemap import LaneMap
from sim.types import AgentState, Command, Snapshot


@dataclass(frozen=True)
class Observation:
    """What a controller sees each frame.

    Attributes:
        snapshot: the frozen world state after the last frame.
        agent_id: the id of the car this controller drives.
        lanemap: the road network.
        frame: integer frame count of `snapshot`.
        obstacles: static obstacle centres (cones, barriers) as ((x, y), ...) [m] world frame.
    """

    snapshot: Snapshot
    agent_id: int
    lanemap: LaneMap
    frame: int
    obstacles: tuple[tuple[float, float], ...] = ()

    @property
    def me(self) -> AgentState:
        """The state of the controlled car."""
        return self.snapshot.agent(self.agent_id)


class Controller(Protocol):
    """One small interface for every driver: reset once per episode, then one command per frame."""

    def reset(self, lanemap: LaneMap, agent_id: int, seed: int) -> None:
        """Prepare for a new episode on `lanemap` driving car `agent_id`, seeding any randomness with `seed`."""
        ...

    def act(self, observation: Observation) -> Command:
        """The steering [rad] and pedal [-1, 1] for the next frame."""
        ...


def act_all(controllers: Mapping[int, Controller], observations: Mapping[int, Observation]) -> dict[int, Command]:
    """Every controller's command for its observation (agent id -> Command, in the controllers' order).

    A controller class may offer a static `act_many(controllers, observations) -> commands` that gives what
    `act` would give each of them, in order (e.g. with work batched across cars); the controllers sharing one
    such function are handed to it together, the others act one by one.
    """
    groups: dict = {}
    for aid, c in controllers.items():
        groups.setdefault(getattr(type(c), "act_many", None), []).append(aid)
    out: dict[int, Command] = {}
    for many, aids in groups.items():
        if many is None:
            out.update({aid: controllers[aid].act(observations[aid]) for aid in aids})
        else:
            out.update(zip(aids, many([controllers[a] for a in aids], [observations[a] for a in aids])))
    return {aid: out[aid] for aid in controllers}
