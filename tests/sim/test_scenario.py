"""Scenario specs: the registry, TOML loading with clear errors, validation, and map rebuilding from meta."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from sim import scenario as sc_mod
from sim.driver_spec import personality
from sim.scenario import (
    PRESETS,
    Placement,
    PlayerSpec,
    Scenario,
    get_scenario,
    load_scenario,
    parse_scenario,
    register,
    scenario_map,
)

ROOT = Path(__file__).resolve().parents[2]
PAPER = {"curved_road", "intersection_construction", "red_light_construction", "pedestrian_crossing",
         "red_light_offence", "lane_change", "random_town"}

GOOD = """
name = "my_case"
map = "intersection"
seed = 3
duration_s = 12.5
traffic = 2
red_light_run_prob = 0.5

[player]
start = { lane = 25, s = 80.0, speed = 10.0 }
personality = "sporty"
params = { reaction_s = 0.7, wander_m = 0.3 }
route = ["left", "straight"]
events = [{ t = 2.0, do = "lane_change_left" }, { t = 1.0, do = "set_speed", value = 8 }]

[observer]
gap_m = 20.0

[[cars]]
start = { lane = 5, s = 40.0, speed = 8.0 }
route = ["straight"]

[[pedestrians]]
crosswalk = 0
start_time_s = 4.0

[[pedestrians]]
path = [[0.0, 20.0], [0.0, -20.0]]
speed = 1.2
start_time_s = 1.0

[[obstacles]]
kind = "cone"
x = 1.0
y = 2.0

[[lights]]
light_id = 2
green_s = 30.0
amber_s = 3.0
red_s = 10.0
offset_s = 5.0
"""


def test_registry_holds_the_paper_cases_and_more():
    assert PAPER <= set(PRESETS)
    for name in PRESETS:
        s = get_scenario(name, 4)
        assert isinstance(s, Scenario) and s.name == name and s.seed == 4
        assert get_scenario(name, 4) == s  # a pure function of the seed


def test_unknown_scenario_lists_the_known_ones():
    with pytest.raises(ValueError) as err:
        get_scenario("curved_roads")
    assert "curved_roads" in str(err.value) and "curved_road" in str(err.value) and "random_town" in str(err.value)


def test_duplicate_registration_is_refused(monkeypatch):
    monkeypatch.setattr(sc_mod, "PRESETS", dict(PRESETS))

    def curved_road(seed: int = 0) -> Scenario:  # same name as a preset
        return get_scenario("lane_change", seed)

    with pytest.raises(ValueError, match="already registered"):
        register(curved_road)


def test_random_town_varies_with_the_seed():
    a, b = get_scenario("random_town", 1), get_scenario("random_town", 2)
    assert a.town_seed == 1 and b.town_seed == 2
    assert a.player != b.player and a.pedestrians and a.obstacles and a.traffic > 0


def test_load_scenario_reads_every_field(tmp_path):
    path = tmp_path / "case.toml"
    path.write_text(GOOD)
    s = load_scenario(path)
    assert s.name == "my_case" and s.seed == 3 and s.duration_s == 12.5 and s.traffic == 2
    assert s.player.start == Placement(25, 80.0, 10.0)
    assert s.player.route == ("left", "straight") and s.player.personality == "sporty"
    assert s.player_params.reaction_s == 0.7 and s.player_params.wander_m == 0.3
    assert s.player_params.max_accel == personality("sporty").max_accel  # the rest from the preset
    assert [e.t for e in s.player.events] == [1.0, 2.0] and s.player.events[0].value == 8.0
    assert s.observer.gap_m == 20.0
    assert s.cars[0].route == ("straight",) and s.cars[0].speed_factor == 0.9
    assert s.pedestrians[0].crosswalk == 0 and s.pedestrians[1].path == ((0.0, 20.0), (0.0, -20.0))
    assert s.obstacles[0].kind == "cone" and s.lights[0].offset_s == 5.0
    lm = scenario_map(s)
    assert lm.light(2).green_s == 30.0 and lm.light(0).green_s != 30.0


def test_shipped_toml_scenarios_load():
    files = sorted((ROOT / "sim" / "scenarios").glob("*.toml"))
    assert files
    for f in files:
        s = load_scenario(f)
        assert s.player.events or s.player.recording is not None


@pytest.mark.parametrize(
    "edit, field, value",
    [
        (("duration_s = 12.5", 'duration_s = "long"'), "duration_s", "'long'"),  # wrong type
        (("duration_s = 12.5", "duration_s = -2.0"), "duration_s", "-2.0"),  # bad value
        (('map = "intersection"', 'map = "moon"'), "map", "'moon'"),
        (("seed = 3", "seed = 3.5"), "seed", "3.5"),
        (("start = { lane = 25, s = 80.0, speed = 10.0 }", ""), "player.start", "missing"),  # missing field
        (("start = { lane = 25, s = 80.0, speed = 10.0 }", "start = { lane = 25, s = -8.0 }"), "s", "-8.0"),
        (('do = "lane_change_left"', 'do = "moonwalk"'), "player.events[0].do", "'moonwalk'"),  # unknown command
        (("t = 2.0", "t = -2.0"), "player.events", "-2.0"),  # negative time
        (('personality = "sporty"', 'personality = "grumpy"'), "personality", "'grumpy'"),
        (('route = ["left", "straight"]', 'route = "left"'), "player.route", "'left'"),
        (('kind = "cone"', 'kind = "tree"'), "kind", "'tree'"),
        (("gap_m = 20.0", "gap_m = 20.0\nzoom = 2"), "observer", "zoom"),  # unknown key
        (("traffic = 2", "traffic = true"), "traffic", "True"),
        (("reaction_s = 0.7", "reaction_s = -0.7"), "reaction_s", "-0.7"),
        (("reaction_s = 0.7", "reaction_time = 0.7"), "player.params", "reaction_time"),
        (("red_light_run_prob = 0.5", "red_light_run_prob = 1.5"), "red_light_run_prob", "1.5"),
    ],
)
def test_malformed_scenario_error_names_file_field_and_value(tmp_path, edit, field, value):
    path = tmp_path / "broken_case.toml"
    old, new = edit
    assert old in GOOD
    path.write_text(GOOD.replace(old, new, 1))
    with pytest.raises(ValueError) as err:
        load_scenario(path)
    msg = str(err.value)
    assert "broken_case.toml" in msg and field in msg and value in msg, msg


def test_missing_name_and_bad_toml(tmp_path):
    with pytest.raises(ValueError, match=r"x\.toml: name is missing"):
        parse_scenario('map = "crossing"\n[player]\nstart = { lane = 0, s = 5 }\n', "x.toml")
    with pytest.raises(ValueError, match="not valid TOML"):
        parse_scenario("name = \n", "x.toml")
    with pytest.raises(ValueError, match="no such file"):
        parse_scenario('name = "a"\nmap = "crossing"\n[player]\nscript = "nope.toml"\nstart = { lane = 0, s = 5 }\n',
                       "x.toml", tmp_path)
    with pytest.raises(ValueError, match="is not a file"):
        load_scenario(tmp_path / "absent.toml")


def test_script_errors_name_the_script_file(tmp_path):
    (tmp_path / "drive.toml").write_text('[[events]]\nt = 1.0\ndo = "jump"\n')
    (tmp_path / "case.toml").write_text('name = "a"\nmap = "crossing"\n[player]\nscript = "drive.toml"\n'
                                        "start = { lane = 0, s = 5 }\n")
    with pytest.raises(ValueError) as err:
        load_scenario(tmp_path / "case.toml")
    assert "drive.toml" in str(err.value) and "'jump'" in str(err.value)


def test_scenario_validation_in_code():
    player = PlayerSpec(Placement(0, 10.0))
    with pytest.raises(ValueError, match="town_seed"):
        Scenario("x", "town", player)
    with pytest.raises(ValueError, match="town_seed"):
        Scenario("x", "crossing", player, town_seed=3)
    with pytest.raises(ValueError, match="duration_s"):
        Scenario("x", "crossing", player, duration_s=0.0)
    with pytest.raises(ValueError, match="personality"):
        PlayerSpec(Placement(0, 1.0), personality="sleepy")
    with pytest.raises(ValueError, match="lights light_id"):
        scenario_map(Scenario("x", "crossing", player, lights=(sc_mod.LightTiming(7, 1, 1, 1),)))


@pytest.mark.parametrize("name", ["red_light_offence", "random_town"])
def test_scenario_map_rebuilds_from_episode_meta(name):
    s = get_scenario(name, 5)
    meta = {"scenario": name, "seed": 5, "town_seed": s.town_seed, "map": scenario_map(s).name, "frame_dt": 0.1}
    a, b = scenario_map(s), scenario_map(meta)
    assert [ln.lane_id for ln in a.lanes] == [ln.lane_id for ln in b.lanes]
    assert [(lt.green_s, lt.offset_s) for lt in a.lights] == [(lt.green_s, lt.offset_s) for lt in b.lights]
    assert all(np.array_equal(x.centerline, y.centerline) for x, y in zip(a.lanes, b.lanes))


def test_scenario_map_of_an_unregistered_scenario_uses_map_and_town_seed():
    lm = scenario_map({"scenario": "someone_elses", "seed": 0, "town_seed": 7, "map": "town_7"})
    assert lm.name == "town_7"
    assert scenario_map({"scenario": "x", "seed": 0, "town_seed": None, "map": "crossing"}).name == "crossing"
    lm = scenario_map({"scenario": "x", "seed": 0, "town_seed": None, "map": "intersection_1lane"})
    assert lm.name == "intersection_1lane"


def test_driver_parameters_have_physical_ranges():
    from sim.driver_spec import HumanParams

    for field, value in (("reaction_s", 1e308), ("wander_m", 1e308), ("lat_accel", 1e-300), ("max_accel", 1e308)):
        with pytest.raises(ValueError, match=f"HumanParams.{field}"):
            HumanParams(**{field: value})


def test_random_town_construction_sites_stand_on_their_lanes_right_edge():
    """The cones stand 0.35 m inside the right edge of the site's lane and the barrier 0.5 m beyond it (before session
    27 a wrong `Lane.width` put most sites several metres off the road)."""
    import numpy as np
    import shapely

    from sim.scenario import random_town, scenario_town

    checked = 0
    for seed in range(12):
        sc = random_town(seed)
        if not sc.obstacles:
            continue
        lm = scenario_town("town", seed).lanemap
        barrier = next(o for o in sc.obstacles if o.kind == "barrier")
        cones = np.array([(o.x, o.y) for o in sc.obstacles if o.kind == "cone"])
        ln = lm.lane(int(lm.project(cones[len(cones) // 2][None])[0][0]))
        area, edge = shapely.Polygon(np.concatenate([ln.left, ln.right[::-1]])), shapely.LineString(ln.right)
        pts = shapely.points(cones)
        assert shapely.contains(area, pts).all(), seed
        assert np.allclose(shapely.distance(pts, edge), 0.35, atol=0.1), (seed, shapely.distance(pts, edge))
        b = shapely.Point(barrier.x, barrier.y)
        assert not area.contains(b) and edge.distance(b) == pytest.approx(0.5, abs=0.1)
        checked += 1
    assert checked >= 6


def _light_of_lane(lm, lane_id: int):
    """The TrafficLight at the stop line that ends `lane_id`."""
    lid = next(sl.light_id for sl in lm.stop_lines if sl.lane_id == lane_id)
    return next(lt for lt in lm.lights if lt.light_id == lid)


def node_arm(town, lane: int) -> tuple[int, str]:
    """(junction, approach arm) that `lane` enters."""
    return next((n.node_id, a) for n in town.spec.intersections for a in n.arms if lane in town.approach(n.node_id, a))


def _town_scene(name: str, seed: int):
    """A validation scene with its town, lane map (its lights applied) and the player's (junction, arm)."""
    from sim.scenario import scenario_lanemap, scenario_town

    sc = get_scenario(name, seed)
    town = scenario_town("town", seed)
    return sc, town, scenario_lanemap(sc), *node_arm(town, sc.player.start.lane)


def _green_throughout(lm, lane: int, sc) -> bool:
    from sim.types import LightPhase

    light = _light_of_lane(lm, lane)
    return {light.phase(k) for k in range(0, int(sc.duration_s * 10), 5)} == {LightPhase.GREEN}


@pytest.mark.parametrize("seed", [6000, 6001, 6002, 7003])
def test_give_way_scene_turns_left_across_an_oncoming_car_on_green(seed):
    sc, town, lm, node, arm = _town_scene("give_way_town", seed)
    assert sc.player.route[0] == "left" and town.connectors(node, arm, sc_mod._LEFT_OF[arm])
    (oncoming,) = sc.cars
    assert oncoming.start.lane in town.approach(node, sc_mod._OPPOSITE[arm]) and oncoming.route == ("straight",)
    for lane in (sc.player.start.lane, oncoming.start.lane):  # both GREEN for the whole scene
        assert _green_throughout(lm, lane, sc)
    assert sc.town_seed == seed and sc.map == "town"


@pytest.mark.parametrize("seed", range(6000, 6008))
def test_red_light_scene_is_red_on_arrival_then_green_and_runs_only_when_scripted(seed):
    from sim.scenario import scenario_lanemap
    from sim.types import LightPhase

    sc = get_scenario("red_light_town", seed)
    light = _light_of_lane(scenario_lanemap(sc), sc.player.start.lane)
    assert light.phase(0) == LightPhase.RED
    green_at = light.time_to_green(0)
    assert 10.0 <= green_at <= 16.0
    assert light.phase(int(round(green_at * 10)) + 1) == LightPhase.GREEN
    runs = any(e.do == "run_red_light" for e in sc.player.events)
    assert (sc.red_light_run_prob == 1.0) == runs and (not runs or sc.player.personality == "sporty")


@pytest.mark.parametrize("seed", [6000, 6001, 6002, 7003])
def test_crosswalk_scene_puts_a_walker_across_the_players_straight_way_on_green(seed):
    sc, town, lm, node, arm = _town_scene("crosswalk_town", seed)
    (walker,) = sc.pedestrians
    cw = lm.crosswalks[walker.crosswalk]
    (conn, *_) = town.connectors(node, arm, sc_mod._OPPOSITE[arm])
    _, s_c, d_c = lm.project(np.add(cw.p0, cw.p1)[None] / 2, lane_id=conn)
    assert abs(d_c[0]) < 2.5 and 0 <= s_c[0] < lm.lane(conn).length / 2  # across the way straight on, at the box's entry
    assert sc.player.route[0] == "straight" and walker.start_time_s >= 0 and 1.0 <= walker.speed <= 1.8
    assert _green_throughout(lm, sc.player.start.lane, sc)


@pytest.mark.parametrize("seed", [6000, 6001, 7003])
def test_curvy_road_scene_is_a_drawn_road_of_strong_curves(seed):
    from sim.scenario import scenario_town

    sc = get_scenario("curvy_road", seed)
    town = scenario_town(sc.map, sc.town_seed)
    assert sc.map == "curvy_road" and sc.town_seed == seed and town.lanemap.name == f"curvy_road_{seed}"
    arcs = [g for g in town.spec.roads[0].segments if g.radius > 0]
    assert len(arcs) >= 3 and min(g.radius for g in arcs) <= 110.0
    assert {math.copysign(1.0, g.angle) for g in arcs} == {-1.0, 1.0}  # curves both ways
    assert town.lanemap.lane(sc.player.start.lane).length > 600.0
    assert scenario_town("curvy_road", seed + 1).lanemap.name != town.lanemap.name


@pytest.mark.parametrize("seed", [6000, 6001, 6007, 7003])
def test_overtake_scene_passes_a_slow_car_ahead_in_the_players_lane(seed):
    from sim.scenario import scenario_town

    sc = get_scenario("overtake_road", seed)
    town = scenario_town(sc.map, sc.town_seed)
    lanes = town.road_lanes(0, 1)
    assert sc.map == "multilane_road" and 2 <= len(lanes) <= 3 and sc.player.start.lane == lanes[0]
    slow = sc.cars[0]
    assert slow.start.lane == lanes[0] and slow.start.s > sc.player.start.s + 40.0 and slow.speed_factor <= 0.6
    does = [e.do for e in sc.player.events]
    assert does[0] == "lane_change_left" and does[-1] == "lane_change_right" and set(does[1:-1]) <= {"lane_change_left"}
    assert len(sc.cars) == (2 if len(lanes) > 2 else 1) and all(c.start.lane in lanes for c in sc.cars)
    assert sc.player.events[-1].t < sc.duration_s - 5.0  # time to score the change back
