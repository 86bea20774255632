"""The highway-speed training scenes: seeded highway maps and the random_highway scenario."""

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
