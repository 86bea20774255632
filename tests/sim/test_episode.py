"""The closed loop: every preset runs and does what it says; same seed, bit-identical snapshots."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from controllers.build import run_episode, scenario_episode
from sim import episode as episode_mod
from sim.scenario import JAM_SPEED_MAX, PRESETS, get_scenario, scenario_town
from sim.types import AgentKind, LightPhase
from sim.world import Divergence
from tests.sim.test_scenario import node_arm

# Seconds each preset is run for its behaviour check (long enough for its event, short for the suite).
RUN_S = {
    "curved_road": 12.0,
    "intersection_construction": 22.0,
    "red_light_construction": 22.0,
    "pedestrian_crossing": 12.0,
    "red_light_offence": 11.0,
    "lane_change": 10.0,
    "random_town": 10.0,
    "random_highway": 10.0,
    "highway_traffic": 10.0,
    "highway_overtaking": 10.0,
    "highway_jam": 20.0,
    "highway_jam_reactive": 10.0,
    "give_way_town": 24.0,
    "red_light_town": 24.0,
    "crosswalk_town": 20.0,
    "curvy_road": 20.0,
    "overtake_road": 22.0,
}
# The validation scenes run at the first seed of their range (at seed 0 the give-way draw lets the player turn before
# the oncoming car arrives: not every seed forces a give-way, see the README).
RUN_SEED = {"give_way_town": 6000, "red_light_town": 6000, "crosswalk_town": 6000, "curvy_road": 6000,
            "overtake_road": 6000}
FRONT = 3.6  # [m] rear axle to front bumper of the default car


class ConeContacts:
    """Callback: records MuJoCo contacts between the player's geoms and any cone geom."""

    def __init__(self) -> None:
        self.hits: list[int] = []

    def __call__(self, snapshot, world) -> None:
        m, d = world.model, world.data
        for c in d.contact[: d.ncon]:
            names = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or "" for g in (c.geom1, c.geom2)}
            agents = {int(world.geom_agent[g]) for g in (c.geom1, c.geom2)}
            if 0 in agents and any(n.startswith("cone") for n in names):
                self.hits.append(snapshot.frame)


@pytest.fixture(scope="module")
def runs():
    """One run of every preset (seed 0), with a cone-contact recorder on the construction case."""
    out = {}
    for name in sorted(PRESETS):
        contacts = ConeContacts()
        res = run_episode(get_scenario(name, RUN_SEED.get(name, 0)), seconds=RUN_S[name], callbacks=[contacts])
        out[name] = (res, contacts)
    return out


def test_every_preset_has_a_behaviour_check():
    assert set(RUN_S) == set(PRESETS)


@pytest.mark.parametrize("name", sorted(RUN_S))
def test_preset_runs_to_completion(runs, name):
    res, _ = runs[name]
    assert res.completed, res.reason
    assert len(res.snapshots) == round(RUN_S[name] / 0.1) + 1
    assert [s.frame for s in res.snapshots] == list(range(len(res.snapshots)))
    kinds = {a.agent_id: a.kind for a in res.snapshots[0].agents}
    assert kinds[0] == AgentKind.PLAYER and kinds[1] == AgentKind.OBSERVER
    assert all(k == AgentKind.AGENT for i, k in kinds.items() if 2 <= i < 100)
    assert all(k == AgentKind.PEDESTRIAN for i, k in kinds.items() if i >= 100)
    for s in res.snapshots:
        for a in s.agents:
            assert math.isfinite(a.x) and math.isfinite(a.y) and math.isfinite(a.speed)


@pytest.mark.parametrize("name", sorted(RUN_S))
def test_same_seed_gives_bit_identical_snapshots(runs, name):
    res, _ = runs[name]
    again = run_episode(get_scenario(name, RUN_SEED.get(name, 0)), seconds=3.0)
    assert again.snapshots == res.snapshots[: len(again.snapshots)]


def test_other_seed_gives_other_random_town():
    a = run_episode(get_scenario("random_town", 1), seconds=1.0)
    b = run_episode(get_scenario("random_town", 2), seconds=1.0)
    assert a.snapshots[-1].agent(0) != b.snapshots[-1].agent(0)


def test_random_highway_player_keeps_highway_speed_on_its_road(runs):
    res, _ = runs["random_highway"]
    speeds = [next(a.speed for a in s.agents if a.agent_id == 0) for s in res.snapshots]
    assert min(speeds[20:]) > 15.0 and max(speeds) < 36.0  # 80-120 km/h limits, no jam at the start
    assert all(a.lane_id >= 0 for s in res.snapshots for a in s.agents if a.agent_id == 0)


def test_highway_jam_queues_follow_their_heads_stop_and_go_without_touching(runs):
    res, _ = runs["highway_jam"]
    ids = sorted(a.agent_id for a in res.snapshots[0].agents)
    v = np.array([[s.agent(i).speed for i in ids] for s in res.snapshots])
    assert v[20:].min() > -0.1 and v.max() < JAM_SPEED_MAX + 1.0  # congested: no highway speeds
    assert len(ids) >= 2 + 6 + 5  # player, observer, its queue, at least one more lane's head and queue
    # The car behind the observer follows the player's speed changes, a second or two later.
    first = ids.index(next(c for c in ids if c >= 2))
    lagged = [np.corrcoef(v[:-k, 0], v[k:, first])[0, 1] for k in range(10, 31, 5)]
    assert max(lagged) > 0.8 and np.std(v[:, first]) > 1.0
    # Cars of one lane never close to less than a car length plus half a metre (rear axle to rear axle).
    for s in res.snapshots:
        by_lane: dict[int, list] = {}
        for a in s.agents:
            by_lane.setdefault(a.lane_id, []).append((a.x, a.y))
        for pts in by_lane.values():
            p = np.array(pts)
            d = np.linalg.norm(p[:, None] - p[None], axis=2) + np.eye(len(p)) * 1e9
            assert d.min() > 5.0


def test_pedestrian_crossing_fast_player_brakes_to_a_stop_before_the_crosswalk(runs):
    res, _ = runs["pedestrian_crossing"]
    cw = res.lanemap.crosswalks[res.scenario.pedestrians[0].crosswalk]
    near_edge = min(cw.p0[0], cw.p1[0]) - cw.width / 2  # the road runs east; the crosswalk is across x
    player = [s.agent(0) for s in res.snapshots]
    v = np.array([a.speed for a in player])
    front = np.array([a.x + FRONT * math.cos(a.yaw) for a in player])
    fast = int(np.argmax(v > 8.0))
    assert v[fast] > 8.0
    slow = fast + int(np.argmax(v[fast:] < 1.0))
    assert v[slow] < 1.0, f"min speed after being fast: {v[fast:].min():.2f} m/s"
    assert front[slow] < near_edge, f"front bumper at x={front[slow]:.2f}, crosswalk edge {near_edge:.2f}"
    assert np.all(front[: slow + 1] < near_edge)
    assert np.max(v) - v[slow] > 7.0


def test_red_light_offence_player_crosses_the_stop_line_on_red(runs):
    res, _ = runs["red_light_offence"]
    town = scenario_town("intersection")
    app = town.approach(0, "W")[0]
    stop = res.lanemap.stop_lines_on(app)[0]
    crossed = None
    for s in res.snapshots:
        p = s.agent(0)
        if p.lane_id != app:  # past the approach lane end = past the stop line
            crossed = s
            break
        _, s_on, _ = res.lanemap.project(np.array([[p.x, p.y]]), lane_id=app)
        if s_on[0] + FRONT > stop.s:
            crossed = s
            break
    assert crossed is not None, "the player never reached the stop line"
    assert crossed.light_phases[stop.light_id] == LightPhase.RED
    assert crossed.agent(0).speed > 5.0


def test_lane_change_moves_the_player_to_the_adjacent_lane(runs):
    res, _ = runs["lane_change"]
    lanes = [s.agent(0).lane_id for s in res.snapshots]
    first = lanes[0]
    changed = next(lid for lid in lanes if lid != first)
    assert changed == res.lanemap.lane(first).left_neighbor
    assert lanes[-1] == changed


def test_intersection_construction_turns_left_without_touching_a_cone(runs):
    res, contacts = runs["intersection_construction"]
    town = scenario_town("intersection")
    lanes = [s.agent(0).lane_id for s in res.snapshots]
    assert town.connectors(0, "W", "N")[0] in lanes
    assert lanes[-1] == town.exit(0, "N")[0]
    assert contacts.hits == []
    cones = [o for o in res.scenario.obstacles if o.kind == "cone"]
    assert len(cones) >= 6
    min_clear = math.inf
    for s in res.snapshots:
        p = s.agent(0)
        c, sn = math.cos(p.yaw), math.sin(p.yaw)
        for o in cones:  # distance from the cone centre to the player's footprint rectangle
            lx, ly = c * (o.x - p.x) + sn * (o.y - p.y), -sn * (o.x - p.x) + c * (o.y - p.y)
            dx = max(-0.9 - lx, 0.0, lx - FRONT)
            dy = max(abs(ly) - 0.9, 0.0)
            min_clear = min(min_clear, math.hypot(dx, dy))
    assert min_clear > 0.25, f"closest cone {min_clear:.2f} m from the car body"
    assert min_clear < 1.5, "the cones should be close enough to matter"


def test_left_turn_waits_for_the_oncoming_car(runs):
    res, _ = runs["intersection_construction"]
    town = scenario_town("intersection")
    conn = town.connectors(0, "W", "N")[0]
    onc_through = next(s.frame for s in res.snapshots if s.agent(2).x < -2.0)  # oncoming car past the centre
    player_enters = next(s.frame for s in res.snapshots if s.agent(0).lane_id == conn)
    assert player_enters > onc_through - 5


def test_red_light_construction_stops_at_red_then_goes(runs):
    res, _ = runs["red_light_construction"]
    town = scenario_town("intersection")
    app = town.approach(0, "W")[0]
    stop = res.lanemap.stop_lines_on(app)[0]
    x_stop = stop.p0[0]
    for s in res.snapshots:
        p = s.agent(0)
        if s.light_phases[stop.light_id] == LightPhase.RED:
            assert p.x + FRONT < x_stop + 0.5
    assert min(s.agent(0).speed for s in res.snapshots) < 0.3
    assert res.snapshots[-1].agent(0).x > x_stop  # went on at green


def test_observer_follows_the_player_in_its_lane(runs):
    res, _ = runs["curved_road"]
    gaps = [math.hypot(s.agent(0).x - s.agent(1).x, s.agent(0).y - s.agent(1).y) for s in res.snapshots]
    assert 10.0 < min(gaps) and max(gaps) < 35.0
    same = [s.agent(0).lane_id == s.agent(1).lane_id for s in res.snapshots]
    assert np.mean(same) > 0.95
    bearing = [abs(math.remainder(math.atan2(s.agent(0).y - s.agent(1).y, s.agent(0).x - s.agent(1).x)
                                  - s.agent(1).yaw, 2 * math.pi)) for s in res.snapshots]
    assert np.mean(np.array(bearing) < math.radians(30)) > 0.95  # inside the 60 deg camera's view


def test_callbacks_see_every_frame_and_the_world():
    seen = []
    res = run_episode(get_scenario("red_light_offence"), seconds=1.0,
                      callbacks=[lambda snap, world: seen.append((snap.frame, world.frame))])
    assert seen == [(i, i) for i in range(11)]
    assert len(res.player_commands) == 10


def test_divergence_ends_the_episode_with_its_reason(monkeypatch):
    real_step = episode_mod.step

    def flaky(world, commands):
        if world.frame == 5:
            raise Divergence("car 0 flipped at frame 5")
        return real_step(world, commands)

    monkeypatch.setattr(episode_mod, "step", flaky)
    res = run_episode(get_scenario("curved_road"), seconds=2.0)
    assert res.reason == "divergence: car 0 flipped at frame 5"
    assert not res.completed
    assert len(res.snapshots) == 6


def test_episode_step_accepts_an_external_player_command():
    from sim.types import Command

    ep = scenario_episode(get_scenario("curved_road"))
    for _ in range(20):
        snap, cmds = ep.step({0: Command(0.0, -1.0)})
    assert cmds[0].pedal == -1.0
    assert snap.agent(0).speed < 1.0


def test_bad_seconds_is_refused():
    with pytest.raises(ValueError, match="seconds"):
        run_episode(get_scenario("curved_road"), seconds=-1.0)


def test_runner_hooks_and_streaming_without_records():
    class Hooks:
        def __init__(self):
            self.calls = []

        def on_start(self, snap, world):
            self.calls.append(("start", snap.frame))

        def on_step(self, snap, world):
            self.calls.append(("step", snap.frame))

        def on_end(self, result):
            self.calls.append(("end", result.n_frames))

    plain, hooks = [], Hooks()
    kept = run_episode(get_scenario("curved_road"), seconds=1.0, callbacks=[lambda s, w: plain.append(s.frame), hooks])
    assert plain == list(range(11)) and hooks.calls == [("start", 0)] + [("step", f) for f in range(1, 11)] + [("end", 10)]
    streamed = run_episode(get_scenario("curved_road"), seconds=1.0, keep_records=False)
    assert streamed.snapshots == () and streamed.player_commands == () and streamed.n_frames == 10
    assert streamed.last == kept.snapshots[-1] == kept.last  # same run, nothing kept in memory


def test_give_way_scene_player_turns_left_after_the_oncoming_car(runs):
    from sim.scenario import _LEFT_OF

    res, _ = runs["give_way_town"]
    town = scenario_town("town", res.scenario.town_seed)
    node, arm = node_arm(town, res.scenario.player.start.lane)
    conns, exits = set(town.connectors(node, arm, _LEFT_OF[arm])), set(town.exit(node, arm))
    player_enters = next(s.frame for s in res.snapshots if s.agent(0).lane_id in conns)
    oncoming_out = next(s.frame for s in res.snapshots if s.agent(2).lane_id in exits)  # past the box, straight on
    assert player_enters > oncoming_out - 5


def test_red_light_scene_player_stops_at_red_then_goes(runs):
    res, _ = runs["red_light_town"]
    assert not res.scenario.player.events  # this seed draws a driver who stops
    lane = res.scenario.player.start.lane
    stop = res.lanemap.stop_lines_on(lane)[0]
    for snap in res.snapshots:
        p = snap.agent(0)
        if p.lane_id == lane and snap.light_phases[stop.light_id] == LightPhase.RED:
            _, s_p, _ = res.lanemap.project(np.array([[p.x, p.y]]), lane_id=lane)
            assert s_p[0] + FRONT < stop.s + 0.5
    assert min(s.agent(0).speed for s in res.snapshots) < 0.3
    assert res.snapshots[-1].agent(0).lane_id != lane  # went on at green


def test_crosswalk_scene_player_stops_for_the_walker_then_goes(runs):
    res, _ = runs["crosswalk_town"]
    cw = res.lanemap.crosswalks[res.scenario.pedestrians[0].crosswalk]
    p0, p1 = np.array(cw.p0), np.array(cw.p1)
    normal = np.array([-(p1 - p0)[1], (p1 - p0)[0]]) / np.linalg.norm(p1 - p0)
    player = [s.agent(0) for s in res.snapshots]
    front = np.array([[a.x + FRONT * math.cos(a.yaw), a.y + FRONT * math.sin(a.yaw)] for a in player])
    side = (front - p0) @ normal * np.sign((front[0] - p0) @ normal)  # > 0 before the crosswalk's centre line
    crossed = int(np.argmax(side < 0))
    assert crossed > 0, "the player never crossed the crosswalk"
    v = np.array([a.speed for a in player])
    assert v[:crossed].min() < 0.3 * v[0]  # it braked hard for the walker first
    assert side[int(np.argmin(v[:crossed]))] > cw.width / 2  # short of the crosswalk while slow


def test_curvy_road_scene_player_keeps_its_lane_through_the_curves(runs):
    res, _ = runs["curvy_road"]
    lane = res.scenario.player.start.lane
    heading = [s.agent(0).yaw for s in res.snapshots]
    assert np.ptp(np.unwrap(heading)) > math.radians(40)  # it drove through at least one strong curve
    for snap in res.snapshots:
        p = snap.agent(0)
        _, _, d = res.lanemap.project(np.array([[p.x, p.y]]), lane_id=lane)
        assert abs(float(d[0])) < 1.0 and p.speed > 4.0


def test_overtake_scene_player_passes_the_slow_car_and_changes_back(runs):
    res, _ = runs["overtake_road"]
    right = res.scenario.player.start.lane
    lanes = [s.agent(0).lane_id for s in res.snapshots]
    assert res.lanemap.lane(right).left_neighbor in lanes  # changed left
    s_of = [res.lanemap.project(np.array([[a.x, a.y]]), lane_id=right)[1][0] for a in (
        res.snapshots[-1].agent(0), res.snapshots[-1].agent(2))]
    assert s_of[0] > s_of[1] + 5.0  # ahead of the slow car at the end
