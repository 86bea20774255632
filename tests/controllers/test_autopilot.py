"""The autopilot: IDM law, car following at a gap, red lights, pedestrians, seeded route choice, the observer."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from controllers.autopilot import Autopilot
from controllers.base import Observation, idm_accel
from controllers.build import run_episode
from sim.driver_spec import AutopilotParams
from sim.scenario import ObserverSpec, Placement, PlayerSpec, TrafficCar, Walker, get_scenario, scenario_town
from sim.types import AgentKind, AgentState, Snapshot

FRONT, REAR = 3.6, 0.9  # [m] rear axle to front / rear bumper


def _cars_only(base: str, player: Placement, cars: tuple[TrafficCar, ...], **kw):
    """A preset's map and lights with the given player start and autopilot cars, no observer."""
    sc = get_scenario(base)
    return replace(sc, player=PlayerSpec(player), cars=cars, observer=ObserverSpec(enabled=False), obstacles=(),
                   pedestrians=(), **kw)


def test_idm_law():
    p = AutopilotParams()
    assert idm_accel(0.0, 10.0, math.inf, 0.0, p.max_accel, p.comfort_decel, p.headway_s, p.min_gap) == p.max_accel
    assert idm_accel(10.0, 10.0, math.inf, 0.0, 1.5, 2.5, 1.5, 2.5) == pytest.approx(0.0)
    close = idm_accel(10.0, 12.0, 8.0, 10.0, 1.5, 2.5, 1.5, 2.5)  # closing fast on a stopped car
    assert close <= -5.0
    far = idm_accel(10.0, 12.0, 200.0, 0.0, 1.5, 2.5, 1.5, 2.5)
    assert 0.0 < far < 1.5


def test_keeps_a_gap_behind_a_slower_car():
    town = scenario_town("multilane")
    lane = town.road_lanes(0, 1)[0]
    slow = TrafficCar(Placement(lane, 90.0, 6.0), speed_factor=0.4)  # ~6.7 m/s
    fast = TrafficCar(Placement(lane, 20.0, 12.0), speed_factor=0.9)  # wants 15 m/s
    player = Placement(town.road_lanes(0, 1)[2], 10.0, 8.0)  # out of the way, in the left lane
    res = run_episode(_cars_only("lane_change", player, (slow, fast)), seconds=30.0)
    gaps, closing = [], []
    for s in res.snapshots:
        a, b = s.agent(2), s.agent(3)
        gaps.append(math.hypot(a.x - b.x, a.y - b.y) - FRONT - REAR)
        closing.append(b.speed - a.speed)
    v_lead = res.snapshots[-1].agent(2).speed
    assert min(gaps) > AutopilotParams().min_gap  # never closer than the standstill gap
    assert abs(closing[-1]) < 0.3  # settled to the leader's speed
    desired = AutopilotParams().min_gap + v_lead * AutopilotParams().headway_s
    assert 0.8 * desired < gaps[-1] < 1.6 * desired
    assert gaps[0] > 2 * gaps[-1]  # it did catch up


def test_stops_at_a_red_light_and_for_a_pedestrian():
    town = scenario_town("intersection")
    app = town.approach(0, "W")[0]
    L = town.lanemap.lane(app).length
    car = TrafficCar(Placement(app, L - 60.0, 10.0))
    player = Placement(town.exit(0, "E")[0], 60.0, 5.0)  # driving away east, far from the car
    res = run_episode(_cars_only("red_light_offence", player, (car,)), seconds=14.0)  # W light red all along
    stop = res.lanemap.stop_lines_on(app)[0]
    a = res.snapshots[-1].agent(2)
    _, s_on, _ = res.lanemap.project(np.array([[a.x, a.y]]), lane_id=app)
    assert a.speed < 0.2
    assert 0.0 < stop.s - (s_on[0] + FRONT) < 4.0  # just before the stop line

    town = scenario_town("crossing")
    cw = town.road_crosswalks(0)[0]
    car = TrafficCar(Placement(town.road_lanes(0, 1)[0], 80.0, 12.0))
    player = Placement(town.road_lanes(0, -1)[0], 250.0, 0.0)
    sc = _cars_only("pedestrian_crossing", player, (car,))
    res = run_episode(replace(sc, pedestrians=(Walker(start_time_s=2.0, crosswalk=cw),)), seconds=16.0)
    edge = town.lanemap.crosswalks[cw].p0[0] - town.lanemap.crosswalks[cw].width / 2
    track = [s.agent(2) for s in res.snapshots]
    stopped = [i for i, a in enumerate(track) if a.speed < 0.2]
    assert stopped and all(track[i].x + FRONT < edge for i in stopped)
    assert track[-1].speed > 2.0 and track[-1].x > edge  # went on after the pedestrian crossed


def _branch_choice(seed: int) -> int:
    """The connector an autopilot on the west approach plans to take at the intersection."""
    town = scenario_town("intersection")
    lm = town.lanemap
    app = town.approach(0, "W")[0]
    x, y = lm.frenet_to_xy(app, [100.0], [0.0])[0]
    yaw = float(lm.lane_heading(app, [100.0])[0])
    me = AgentState(5, AgentKind.AGENT, float(x), float(y), yaw, 8.0, 0.0, 0.0, 0.0, app)
    snap = Snapshot(0, 0.0, (me,), tuple(lt.phase(0) for lt in lm.lights))
    ap = Autopilot()
    ap.reset(lm, 5, seed)
    ap.act(Observation(snap, 5, lm, 0))
    return next(lid for lid in ap.plan.lanes if lm.lane(lid).intersection_id != -1)


def test_route_choice_is_random_but_seeded():
    choices = [_branch_choice(seed) for seed in range(12)]
    assert len(set(choices)) >= 2
    assert choices == [_branch_choice(seed) for seed in range(12)]


def test_route_intentions_are_followed():
    town = scenario_town("intersection")
    app = town.approach(0, "W")[0]
    car = TrafficCar(Placement(app, 110.0, 8.0), route=("right",))
    sc = replace(get_scenario("intersection_construction"), cars=(car,), obstacles=())
    res = run_episode(sc, seconds=12.0)
    lanes = {s.agent(2).lane_id for s in res.snapshots}
    assert town.connectors(0, "W", "S")[0] in lanes


def test_params_validation():
    with pytest.raises(ValueError, match="headway_s"):
        AutopilotParams(headway_s=-1.0)
    with pytest.raises(ValueError, match="comfort_decel"):
        AutopilotParams(comfort_decel=0.0)
    with pytest.raises(ValueError, match="route"):
        Autopilot(route=("backwards",))


def test_no_two_cars_touch_in_a_busy_town():
    """Seed 10 has two approach lanes merging into one exit lane; the autopilots must take turns."""
    touching = []

    def contacts(snapshot, world):
        d = world.data
        for c in d.contact[: d.ncon]:
            a, b = int(world.geom_agent[c.geom1]), int(world.geom_agent[c.geom2])
            if a >= 0 and b >= 0 and a != b:
                touching.append((snapshot.time_s, a, b))

    res = run_episode(get_scenario("random_town", 10), seconds=38.0, callbacks=[contacts])
    assert res.completed
    assert touching == []
