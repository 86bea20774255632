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
