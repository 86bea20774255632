"""Scenario spec -> controllers: the world spec (cars, obstacles, pedestrians) and a controller per car.

`run_episode(scenario)` builds a scenario's map, world and controllers and runs it with the generic loop
of `sim.episode`; `scenario_episode(scenario)` gives the `sim.episode.Episode` to step by hand.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from controllers.autopilot import Autopilot, AutopilotParams
from controllers.human import HumanDriver
from controllers.observer import Observer
from controllers.script import ReplayDriver
from sim.car import CarParams
from sim.control import Controller
from sim.driver_spec import OVERTAKE_S, OVERTAKE_SHARE, REACTION_S, VARIED_TRAFFIC, personality
from sim.episode import Callback, Episode, EpisodeResult, run
from sim.lane_graph import dead_ends, end_reach
from sim.lanemap import LaneMap
from sim.scenario import Placement, Scenario, scenario_lanemap
from sim.types import FIRST_PEDESTRIAN_ID, FIRST_TRAFFIC_ID, OBSERVER_ID, PLAYER_ID, AgentKind
from sim.world import OBSTACLE_SIZE, CarSpec, ObstacleSpec, PedestrianSpec, WorldSpec

_MIN_SPAWN_GAP = 15.0  # [m] between randomly placed cars and any other car
FREE_END_CLEAR_S = 60.0  # [s] at the limit: on a map whose every road ends at its border (a highway), random traffic
#                          starts this far from the end (or in the first third of the road if that is shorter), so
#                          it does not queue at the map's edge, where real traffic would drive on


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
    lagged = np.random.default_rng([scenario.seed, 89])  # reaction times ("reactive"): their own stream

    def lag(params: AutopilotParams) -> AutopilotParams:
        if scenario.traffic_drivers != "reactive":
            return params
        return replace(params, accel_lag_s=round(float(lagged.uniform(*REACTION_S)), 1))

    for car in scenario.cars:
        cars.append(CarSpec(aid, AgentKind.AGENT, *_placement_pose(lm, car.start), car.start.speed))
        ctrl[aid] = HumanDriver(personality("calm"), car.route, car.events) if car.events else \
            Autopilot(lag(replace(AutopilotParams(), speed_factor=car.speed_factor)), car.route)
        aid += 1
    rng = np.random.default_rng([scenario.seed, 77])
    varied = scenario.traffic_drivers in ("varied", "overtaking")  # each car its own IDM numbers, at cruise speed
    vary = np.random.default_rng([scenario.seed, 79])  # its own stream: the placements do not depend on the mix
    passing = np.random.default_rng([scenario.seed, 83])  # who overtakes: the IDM numbers do not depend on it
    dead = dead_ends(lm)
    lanes = [ln for ln in lm.lanes if ln.intersection_id == -1 and ln.length > 20.0]
    alive = [ln for ln in lanes if ln.lane_id not in dead]  # not on roads out of the map
    reach = {} if alive else end_reach(lm)  # every road ends at the border: keep clear of the ends
    lanes = alive or lanes
    weights = np.array([ln.length for ln in lanes]) / sum(ln.length for ln in lanes)
    for _ in range(scenario.traffic):
        for _try in range(50):
            ln = lanes[int(rng.choice(len(lanes), p=weights))]
            hi = ln.length - 8.0
            if reach:
                hi = min(hi, max(reach[ln.lane_id] - FREE_END_CLEAR_S * ln.speed_limit, reach[ln.lane_id] / 3.0, 9.0))
            x, y, yaw = _placement_pose(lm, Placement(ln.lane_id, float(rng.uniform(8.0, hi))))
            # varied traffic starts at cruise speed: 2 s at the limit to every car, so nobody brakes hard at once
            gap = max(_MIN_SPAWN_GAP, 2.0 * ln.speed_limit) if varied else _MIN_SPAWN_GAP
            if all(math.hypot(x - c.x, y - c.y) >= gap for c in cars):
                break
        else:
            continue  # the map is full
        params = replace(AutopilotParams(), speed_factor=float(rng.uniform(0.7, 1.0)))
        speed = 0.5 * ln.speed_limit
        if varied:
            params = replace(params, **{k: round(float(vary.uniform(lo, hi)), 3) for k, (lo, hi) in VARIED_TRAFFIC.items()})
            speed = params.speed_factor * ln.speed_limit
        if scenario.traffic_drivers == "overtaking":
            share, gap_s = passing.random(), round(float(passing.uniform(*OVERTAKE_S)), 3)
            params = replace(params, overtake_s=gap_s if share < OVERTAKE_SHARE else 0.0)
        cars.append(CarSpec(aid, AgentKind.AGENT, x, y, yaw, speed))
        ctrl[aid] = Autopilot(lag(params))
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


def scenario_episode(scenario: Scenario) -> Episode:
    """A scenario's episode at frame 0: its map (light timings applied), world and seeded controllers."""
    lanemap = scenario_lanemap(scenario)
    world_spec, controllers = build_agents(scenario, lanemap)
    seeds = {aid: _seed(scenario, aid) for aid in controllers}
    return Episode(lanemap, world_spec, controllers, seeds, _obstacle_points(world_spec.obstacles), scenario=scenario)


def run_episode(scenario: Scenario, seconds: float | None = None, callbacks: Sequence[Callback] = (),
                keep_records: bool = True) -> EpisodeResult:
    """Run `scenario` closed loop for `seconds` [s] (default: its duration); see `sim.episode.run`.

    A physics divergence ends the episode early with its reason; it does not raise.
    """
    if seconds is not None:
        if not (isinstance(seconds, (int, float)) and 0 < seconds <= 3600):
            raise ValueError(f"run_episode: seconds = {seconds!r}; expected a duration in (0, 3600] [s]")
        scenario = replace(scenario, duration_s=float(seconds))
    return run(scenario_episode(scenario), scenario.frames, callbacks, keep_records)
