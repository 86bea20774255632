"""The highway-speed training scenes: seeded highway maps and the random_highway scenario."""

import math

import numpy as np

from sim.scenario import get_scenario, scenario_map
from sim.town import HIGHWAY_LIMITS, generate_highway


def test_highway_is_seeded_long_and_fast():
    a, b = generate_highway(4), generate_highway(4)
    assert [ln.length for ln in a.lanemap.lanes] == [ln.length for ln in b.lanemap.lanes]
    lanes = a.lanemap.lanes
    assert 4 <= len(lanes) <= 6 and all(ln.length > 3000.0 for ln in lanes)
    assert {ln.speed_limit for ln in lanes} <= set(HIGHWAY_LIMITS) and min(HIGHWAY_LIMITS) > 20.0
    assert not a.lanemap.lights and not a.lanemap.stop_lines


def test_random_highway_scenario_and_its_map_from_an_episode_meta():
    sc = get_scenario("random_highway", 9)
    assert sc.map == "highway" and sc.town_seed == 9 and sc.player.start.speed > 16.0 and sc.traffic >= 12
    lm = scenario_map({"scenario": "collect_highway", "seed": 123, "map": "highway_9", "town_seed": 9})
    assert np.allclose(lm.lanes[0].centerline, generate_highway(9).lanemap.lanes[0].centerline)


def test_random_highway_lane_changes_start_at_least_the_keeping_time_apart_within_the_drive():
    from sim.scenario import LANE_KEEP_MIN_S

    counts = []
    for seed in range(60):
        sc = get_scenario("random_highway", seed)
        t = np.array([e.t for e in sc.player.events])
        assert np.all(np.diff(t) >= LANE_KEEP_MIN_S - 1e-9) and t.min() >= 2.0 and t.max() <= sc.duration_s - 6.0
        assert {e.do for e in sc.player.events} <= {"lane_change_left", "lane_change_right"}
        counts.append(len(t))
    assert min(counts) >= 1 and max(counts) >= 3  # a change is dropped only when it would come too late


def test_highway_traffic_draws_each_autopilot_its_own_idm_numbers_and_starts_it_at_cruise_speed():
    import math
    from dataclasses import replace

    from controllers.autopilot import Autopilot, AutopilotParams
    from controllers.build import build_agents
    from sim.driver_spec import VARIED_TRAFFIC

    varied = get_scenario("highway_traffic", 9)
    base = replace(get_scenario("random_highway", 9), traffic=varied.traffic)
    assert replace(varied, name=base.name, traffic_drivers="uniform") == base and varied.traffic >= 24
    lm = scenario_map(base)
    spec_u, ctrl_u = build_agents(base, lm)
    spec_v, ctrl_v = build_agents(varied, lm)
    assert spec_u.cars[:2] == spec_v.cars[:2]  # the same player and observer
    auto_u = [c.params for c in ctrl_u.values() if type(c) is Autopilot]
    auto_v = {aid: c.params for aid, c in ctrl_v.items() if type(c) is Autopilot}
    assert len(auto_u) >= 24 and len(auto_v) >= 20
    assert all(replace(p, speed_factor=AutopilotParams().speed_factor) == AutopilotParams() for p in auto_u)
    for k, (lo, hi) in VARIED_TRAFFIC.items():
        vals = [getattr(p, k) for p in auto_v.values()]
        assert all(lo <= x <= hi for x in vals) and max(vals) - min(vals) > 0.5 * (hi - lo), (k, vals)
    limits = {ln.speed_limit for ln in lm.lanes}
    cars = {c.agent_id: c for c in spec_v.cars}
    for aid, p in auto_v.items():  # each starts at its own cruise speed on its lane's limit
        assert any(math.isclose(cars[aid].speed, p.speed_factor * v) for v in limits), (aid, cars[aid].speed)
    placed = [cars[aid] for aid in auto_v]
    gap = min(math.hypot(a.x - b.x, a.y - b.y) for i, a in enumerate(placed) for b in placed[i + 1:])
    assert gap >= 2.0 * min(limits)  # 2 s at the limit between random cars: nobody brakes hard at the start


def test_highway_traffic_starts_clear_of_the_free_ends_and_towns_keep_their_placements():
    # A highway's roads all end at the map border; random traffic placed near an end used to queue there (a third of
    # highway_traffic's cars stood at an end after 60 s). Each autopilot now starts FREE_END_CLEAR_S at its limit
    # from the end, or in the first third of the road where that is shorter.
    from controllers.autopilot import Autopilot
    from controllers.build import FREE_END_CLEAR_S, build_agents
    from sim.lane_graph import dead_ends, end_reach

    for name in ("random_highway", "highway_traffic"):
        sc = get_scenario(name, 11)
        lm = scenario_map(sc)
        reach = end_reach(lm)
        assert set(reach) == set(dead_ends(lm)) and all(v >= lm.lane(k).length for k, v in reach.items())
        spec, ctrl = build_agents(sc, lm)
        cars = {c.agent_id: c for c in spec.cars}
        autos = [aid for aid, c in ctrl.items() if type(c) is Autopilot]
        assert len(autos) >= 10
        for aid in autos:
            c = cars[aid]
            lid, s, _ = lm.project(np.array([[c.x, c.y]]), np.array([c.yaw]))
            ln, s0 = lm.lane(int(lid[0])), float(s[0])
            left = reach[ln.lane_id] - s0
            assert left >= min(FREE_END_CLEAR_S * ln.speed_limit, 2.0 * reach[ln.lane_id] / 3.0) - 1.0, (name, aid, left)
    town = scenario_map(get_scenario("random_town", 3))  # a town has roads that do not end at the border: the rule is off
    assert len(dead_ends(town)) < len(town.lanes)


def test_highway_overtaking_drivers_pass_slower_cars_in_a_free_lane_and_the_others_keep_theirs():
    # highway_overtaking: the varied drivers of highway_traffic, of whom most pass a slower leader in a free
    # neighbour lane (and keep right again). Invariants: only drivers with overtake_s > 0 ever leave their lane;
    # several do, and some end ahead of a car they started behind in the same lane; nobody closes up to another
    # car in its lane (a lane change waits for room); everyone finishes.
    from dataclasses import replace

    from controllers.autopilot import Autopilot
    from controllers.build import build_agents, run_episode
    from sim.driver_spec import OVERTAKE_S

    sc = get_scenario("highway_overtaking", 9)
    assert replace(sc, name="highway_traffic", traffic_drivers="varied") == get_scenario("highway_traffic", 9)
    lm = scenario_map(sc)
    _, ctrl = build_agents(sc, lm)
    gaps = {aid: c.params.overtake_s for aid, c in ctrl.items() if type(c) is Autopilot}
    passers = {aid for aid, g in gaps.items() if g > 0}
    assert 0.4 * len(gaps) <= len(passers) < len(gaps)
    assert all(OVERTAKE_S[0] <= gaps[aid] <= OVERTAKE_S[1] for aid in passers)
    res = run_episode(sc, seconds=40.0)
    assert res.completed, res.reason
    lanes: dict[int, list[int]] = {}
    for snap in res.snapshots:
        for a in snap.agents:
            lanes.setdefault(a.agent_id, []).append(a.lane_id)
    neighbours = {ln.lane_id: {ln.left_neighbor, ln.right_neighbor} for ln in lm.lanes}
    changed = {aid for aid in gaps if any(b in neighbours[a] for a, b in zip(lanes[aid], lanes[aid][1:]))}
    assert changed and changed <= passers and len(changed) >= 3, (changed, passers)
    first, last = res.snapshots[0], res.snapshots[-1]

    def along(snap, aid):  # (state, arc length along its lane [m]; the road's lanes run side by side)
        a = next(x for x in snap.agents if x.agent_id == aid)
        return a, float(lm.project(np.array([[a.x, a.y]]), np.array([a.yaw]))[1][0])

    passes = 0
    for aid in changed:
        a0, s0 = along(first, aid)
        for b in first.agents:
            if b.agent_id != aid and b.lane_id == a0.lane_id and b.agent_id in gaps:
                _, sb0 = along(first, b.agent_id)
                (_, s1), (_, sb1) = along(last, aid), along(last, b.agent_id)
                passes += sb0 > s0 and sb1 < s1
    assert passes >= 1
    for snap in res.snapshots[::5]:  # bumper room to every car in the same lane
        cars = [a for a in snap.agents if a.agent_id in gaps]
        for i, a in enumerate(cars):
            for b in cars[i + 1:]:
                if a.lane_id == b.lane_id:
                    assert math.hypot(a.x - b.x, a.y - b.y) > 6.0, (snap.time_s, a.agent_id, b.agent_id)


def test_reactive_queue_drivers_apply_their_car_following_after_a_reaction_time():
    from dataclasses import replace

    from controllers.autopilot import LAG_BYPASS_DECEL, Autopilot, AutopilotParams
    from controllers.build import build_agents
    from sim.driver_spec import REACTION_S
    from tests.factories import straight_road

    sc = get_scenario("highway_jam_reactive", 9)
    assert replace(sc, name="highway_jam", traffic_drivers="uniform") == get_scenario("highway_jam", 9)
    lm = scenario_map(sc)
    lags = [c.params.accel_lag_s for c in build_agents(sc, lm)[1].values() if type(c) is Autopilot]
    plain = [c.params.accel_lag_s for c in build_agents(get_scenario("highway_jam", 9), lm)[1].values()
             if type(c) is Autopilot]
    assert len(lags) >= 10 and all(REACTION_S[0] <= x <= REACTION_S[1] for x in lags) and len(set(lags)) > 2
    assert set(plain) == {0.0}
    driver = Autopilot(replace(AutopilotParams(), accel_lag_s=0.3))  # 3 frames
    driver.reset(straight_road().lanemap, 5, seed=0)
    decided = [1.0, 1.0, 1.0, 1.0, -1.0, -1.0, -1.0, -1.0, -LAG_BYPASS_DECEL - 1.0]
    applied = [driver._lagged(a) for a in decided]
    assert applied[:7] == [1.0] * 7 and applied[7] == -1.0  # the brake comes 3 frames after it was decided
    assert applied[8] == -LAG_BYPASS_DECEL - 1.0  # a hard brake at once
    at_once = Autopilot(AutopilotParams())
    at_once.reset(straight_road().lanemap, 6, seed=0)
    assert [at_once._lagged(a) for a in decided] == decided
