"""The closed loop: build a scenario's map, world and controllers, then snapshot -> act -> step per frame.

Callbacks hang off the loop: each is called as ``callback(snapshot, world)`` with the initial snapshot
(frame 0) and then after every frame; the world is the live `sim.world.World` (read it, do not step it).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from controllers.autopilot import Autopilot, AutopilotParams
from controllers.base import Controller, Observation, dead_ends
from controllers.human import HumanDriver
from controllers.observer import Observer
from controllers.script import ReplayDriver
from sim.car import CarParams
from sim.lanemap import LaneMap
from sim.scenario import Placement, Scenario, scenario_lanemap
from sim.types import FIRST_PEDESTRIAN_ID, FIRST_TRAFFIC_ID, OBSERVER_ID, PLAYER_ID, AgentKind, Command, Snapshot
from sim.world import (
    OBSTACLE_SIZE,
    CarSpec,
    Divergence,
    ObstacleSpec,
    PedestrianSpec,
    World,
    WorldSpec,
    build_world,
    snapshot,
    step,
)

Callback = Callable[[Snapshot, World], None]
_MIN_SPAWN_GAP = 15.0  # [m] between randomly placed cars and any other car


@dataclass(frozen=True)
class EpisodeResult:
    """What a run produced.

    Attributes:
        scenario: the scenario run (with the duration actually asked for).
        lanemap: its lane map (light timings applied).
        snapshots: frame 0 and every frame after it, in order.
        reason: "duration" when it ran to the end, else "divergence: <what happened>".
        player_commands: the player's command at each step (len(snapshots) - 1), e.g. to save as a recording.
    """

    scenario: Scenario
    lanemap: LaneMap
    snapshots: tuple[Snapshot, ...]
    reason: str
    player_commands: tuple[Command, ...]

    @property
    def completed(self) -> bool:
        """True when the episode ran for its whole duration."""
        return self.reason == "duration"


def _placement_pose(lm: LaneMap, p: Placement) -> tuple[float, float, float]:
    ln = lm.lane(p.lane)
    s = min(p.s, ln.length)
    x, y = lm.frenet_to_xy(p.lane, [s], [p.d])[0]
    return float(x), float(y), float(lm.lane_heading(p.lane, [s])[0])


def _behind(lm: LaneMap, lane: int, s: float, back: float) -> Placement:
    """The placement `back` metres behind (lane, s), walking to predecessors (road lanes first)."""
    s -= back
    while s < 0:
        preds = sorted(lm.predecessors(lane), key=lambda i: (lm.lane(i).intersection_id != -1, i))
        if not preds:
            return Placement(lane, 0.0)
        lane = preds[0]
        s += lm.lane(lane).length
    return Placement(lane, s)


def _seed(scenario: Scenario, agent_id: int) -> int:
    return int(np.random.SeedSequence([scenario.seed, agent_id]).generate_state(1)[0])


def _obstacle_points(obstacles: Sequence[ObstacleSpec]) -> tuple[tuple[float, float], ...]:
    """Points the drivers keep clear of: cone centres, and three points along each barrier."""
    pts = []
    for o in obstacles:
        hx = OBSTACLE_SIZE[o.kind][0]
        for u in ((0.0,) if o.kind == "cone" else (-0.8 * hx, 0.0, 0.8 * hx)):
            pts.append((o.x + u * math.cos(o.yaw), o.y + u * math.sin(o.yaw)))
    return tuple(pts)


def build_agents(scenario: Scenario, lm: LaneMap) -> tuple[WorldSpec, dict[int, Controller]]:
    """The world spec (cars, obstacles, pedestrians) and a controller per car of a scenario."""
    pl = scenario.player
    cars = [CarSpec(PLAYER_ID, AgentKind.PLAYER, *_placement_pose(lm, pl.start), pl.start.speed)]
    if pl.recording is not None:
        ctrl: dict[int, Controller] = {PLAYER_ID: ReplayDriver(pl.recording)}
    else:
        ctrl = {PLAYER_ID: HumanDriver(scenario.player_params, pl.route, pl.events, scenario.red_light_run_prob)}
    if scenario.observer.enabled:
        back = _behind(lm, pl.start.lane, pl.start.s, scenario.observer.gap_m + CarParams().length)
        cars.append(CarSpec(OBSERVER_ID, AgentKind.OBSERVER, *_placement_pose(lm, back), pl.start.speed))
        ctrl[OBSERVER_ID] = Observer(PLAYER_ID, scenario.observer.gap_m)
    aid = FIRST_TRAFFIC_ID
    for car in scenario.cars:
        cars.append(CarSpec(aid, AgentKind.AGENT, *_placement_pose(lm, car.start), car.start.speed))
        ctrl[aid] = Autopilot(replace(AutopilotParams(), speed_factor=car.speed_factor), car.route)
        aid += 1
    rng = np.random.default_rng([scenario.seed, 77])
    dead = dead_ends(lm)
    lanes = [ln for ln in lm.lanes if ln.intersection_id == -1 and ln.length > 20.0]
    lanes = [ln for ln in lanes if ln.lane_id not in dead] or lanes  # not on roads out of the map
    weights = np.array([ln.length for ln in lanes]) / sum(ln.length for ln in lanes)
    for _ in range(scenario.traffic):
        for _try in range(50):
            ln = lanes[int(rng.choice(len(lanes), p=weights))]
            x, y, yaw = _placement_pose(lm, Placement(ln.lane_id, float(rng.uniform(8.0, ln.length - 8.0))))
            if all(math.hypot(x - c.x, y - c.y) >= _MIN_SPAWN_GAP for c in cars):
                break
        else:
            continue  # the map is full
        cars.append(CarSpec(aid, AgentKind.AGENT, x, y, yaw, 0.5 * ln.speed_limit))
        ctrl[aid] = Autopilot(replace(AutopilotParams(), speed_factor=float(rng.uniform(0.7, 1.0))))
        aid += 1
    walkers = []
    for k, w in enumerate(scenario.pedestrians):
        if w.crosswalk >= 0:
            if w.crosswalk >= len(lm.crosswalks):
                raise ValueError(f"Scenario {scenario.name!r}: pedestrians[{k}].crosswalk = {w.crosswalk}; "
                                 f"the map has {len(lm.crosswalks)} crosswalks")
            cw = lm.crosswalks[w.crosswalk]
            path = (cw.p1, cw.p0) if w.reverse else (cw.p0, cw.p1)
        else:
            path = w.path
        walkers.append(PedestrianSpec(FIRST_PEDESTRIAN_ID + k, tuple(path), w.speed, w.start_time_s))
    obstacles = tuple(ObstacleSpec(o.kind, o.x, o.y, o.yaw) for o in scenario.obstacles)
    return WorldSpec(tuple(cars), obstacles, tuple(walkers), physics_dt=scenario.physics_dt), ctrl


class Episode:
    """A scenario being run: its map, world, controllers and latest snapshot; `step()` advances one frame."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.lanemap = scenario_lanemap(scenario)
        self.world_spec, self.controllers = build_agents(scenario, self.lanemap)
        self.world = build_world(self.lanemap, self.world_spec)
        for aid, c in self.controllers.items():
            c.reset(self.lanemap, aid, _seed(scenario, aid))
        self.obstacle_points = _obstacle_points(self.world_spec.obstacles)
        self.snapshot = snapshot(self.world)

    def commands(self) -> dict[int, Command]:
        """Every controller's command for the current snapshot."""
        snap = self.snapshot
        return {aid: c.act(Observation(snap, aid, self.lanemap, snap.frame, self.obstacle_points))
                for aid, c in self.controllers.items()}

    def step(self, override: Mapping[int, Command] | None = None) -> tuple[Snapshot, dict[int, Command]]:
        """Advance one frame; `override` replaces controllers' commands (e.g. an external player).

        Raises:
            Divergence: the physics diverged (the reason is in the exception).
        """
        cmds = self.commands()
        cmds.update(override or {})
        self.snapshot = step(self.world, cmds)
        return self.snapshot, cmds


def run_episode(scenario: Scenario, seconds: float | None = None, callbacks: Sequence[Callback] = ()) -> EpisodeResult:
    """Run `scenario` closed loop for `seconds` [s] (default: its duration).

    Each callback is called as ``callback(snapshot, world)`` for frame 0 and after every frame. A physics
    divergence ends the episode early with its reason; it does not raise.
    """
    if seconds is not None:
        if not (isinstance(seconds, (int, float)) and 0 < seconds <= 3600):
            raise ValueError(f"run_episode: seconds = {seconds!r}; expected a duration in (0, 3600] [s]")
        scenario = replace(scenario, duration_s=float(seconds))
    ep = Episode(scenario)
    snaps, player_cmds = [ep.snapshot], []
    for cb in callbacks:
        cb(ep.snapshot, ep.world)
    reason = "duration"
    for _ in range(scenario.frames):
        try:
            snap, cmds = ep.step()
        except Divergence as exc:
            reason = f"divergence: {exc.reason}"
            break
        snaps.append(snap)
        player_cmds.append(cmds.get(PLAYER_ID, Command(0.0, 0.0)))
        for cb in callbacks:
            cb(snap, ep.world)
    return EpisodeResult(scenario, ep.lanemap, tuple(snaps), reason, tuple(player_cmds))
