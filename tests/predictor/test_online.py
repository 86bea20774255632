"""Online observer predictor: range, field of view, occlusion, histories, red-light warnings, determinism."""

import numpy as np
import pytest

from predictor.baselines import ConstantVelocity
from predictor.hazards import HazardAges
from predictor.online import WARN_DECEL, WARN_ROUNDS, OnlinePredictor, pedestrian_path, visible_agents
from predictor.ours import OursPredictor
from predictor.tracking import SensorNoise
from sim.types import AgentKind, AgentState, LightPhase, Snapshot
from tests.predictor.test_interpreter import W, straight_road


def _agent(aid, x, y, v, kind=AgentKind.AGENT, yaw=0.0):
    return AgentState(aid, kind, x, y, yaw, v, 0.0, 0.0, 0.0, 0)


def _scene(frame, starts, phase=LightPhase.GREEN):
    """Snapshot at `frame` of agents {id: (x0, y, v, kind)} driving east at constant speed."""
    t = 0.1 * frame
    agents = tuple(_agent(aid, x0 + v * t, y, v, kind) for aid, (x0, y, v, kind) in sorted(starts.items()))
    return Snapshot(frame, t, agents, (phase,))


STARTS = {
    1: (20.0, -W / 2, 8.0, AgentKind.OBSERVER),
    2: (40.0, -W / 2, 8.0, AgentKind.AGENT),  # ahead in the same lane
    3: (60.0, -W / 2, 8.0, AgentKind.AGENT),  # behind agent 2 as seen from the observer: hidden
    4: (50.0, W / 2, 9.0, AgentKind.AGENT),  # adjacent lane: visible
    5: (5.0, -W / 2, 8.0, AgentKind.AGENT),  # behind the observer: outside the camera's field of view
    6: (150.0, W / 2, 8.0, AgentKind.AGENT),  # beyond the sensing range
    100: (45.0, 5.0, 1.0, AgentKind.PEDESTRIAN),
}


def test_visibility_range_fov_and_occlusion():
    snap = _scene(0, STARTS)
    assert visible_agents(snap, 1, 60.0, 90.0) == [2, 4]
    assert visible_agents(snap, 1, 60.0, 360.0) == [2, 4, 5]
    assert visible_agents(snap, 1, 200.0, 90.0) == [2, 4]  # 6 is in range now, but agent 2 hides it
    no_blocker = _scene(0, {k: v for k, v in STARTS.items() if k != 2})
    assert visible_agents(no_blocker, 1, 200.0, 90.0) == [3, 4, 6]


def test_predicts_visible_vehicles_once_history_is_full():
    online = OnlinePredictor(straight_road(), [OursPredictor(), ConstantVelocity()], t_obs=40, sensor=None)
    for f in range(39):
        assert online.update(_scene(f, STARTS), 1) == {}
    out = online.update(_scene(39, STARTS), 1)
    assert sorted(out) == [2, 4] and set(out[2]) == {"ours", "cv"}
    p = out[4]["ours"]
    assert p.points.shape == (40, 2)  # at least its speed, at most the limit (13.9 m/s) over the 4 s
    assert 50 + 9 * 3.9 + 9 * 4.0 - 1.0 < p.points[-1, 0] < 50 + 9 * 3.9 + 13.9 * 4.0
    # the next round uses this round's predictions of the other vehicles as moving obstacles
    out = online.update(_scene(40, STARTS), 1)
    assert sorted(out) == [2, 4] and out[2]["ours"].info["success"]


def test_red_light_offence_warning():
    m = straight_road(red_at=100.0)
    starts = {1: (20.0, W / 2, 8.0, AgentKind.OBSERVER), 2: (40.0, -W / 2, 14.0, AgentKind.AGENT),
              4: (40.0, W / 2, 6.0, AgentKind.AGENT)}
    online = OnlinePredictor(m, [OursPredictor()], t_obs=40, sensor=None)
    for f in range(39 + WARN_ROUNDS):  # predictions from frame 39 on: the condition holds in every round
        online.update(_scene(f, starts, LightPhase.RED), 1)
        assert bool(online.warnings) == (f >= 39 + WARN_ROUNDS - 1)  # warned once it held WARN_ROUNDS rounds
    assert online.warnings, "a vehicle at 14 m/s 5 m before a red line must raise a warning"
    w = online.warnings[0]
    assert w.agent_id == 2 and w.stop_id == 0 and w.method == "ours" and w.speed > 13.0 and 0 < w.distance < 10
    calm = OnlinePredictor(m, [OursPredictor()], t_obs=40, sensor=None)
    for f in range(39 + WARN_ROUNDS):
        calm.update(_scene(f, starts, LightPhase.GREEN), 1)
    assert calm.warnings == []


def test_no_red_light_warning_while_a_gentle_stop_is_still_possible():
    """A car at 14 m/s 45 m before a red line could still stop braking at 2.2 m/s^2: ours' modes cross the line from
    the second round on, but the warning waits until stopping would take WARN_DECEL, then WARN_ROUNDS rounds."""
    m = straight_road(red_at=100.0)
    v, dist = 14.0, 45.0
    x0 = 100.0 - dist - v * 3.9  # 45 m before the line at frame 39, the first prediction round
    starts = {1: (x0 - 20.0, W / 2, 8.0, AgentKind.OBSERVER), 2: (x0, -W / 2, v, AgentKind.AGENT)}
    online = OnlinePredictor(m, [OursPredictor()], t_obs=40, sensor=None)
    crossing_from = None
    for f in range(39 + 12):
        out = online.update(_scene(f, starts, LightPhase.RED), 1)
        if crossing_from is None and 2 in out and out[2]["ours"].info.get("red_crossings"):
            crossing_from = out[2]["ours"].info["red_crossings"][0].distance
    assert crossing_from is not None and v * v / (2 * crossing_from) < WARN_DECEL  # crossing while it could stop
    assert online.warnings, "a car holding 14 m/s towards a red line must be warned before it"
    assert all(w.speed ** 2 >= 2 * WARN_DECEL * w.distance for w in online.warnings)
    first = online.warnings[0]
    assert first.distance <= v * v / (2 * WARN_DECEL) - (WARN_ROUNDS - 1) * v * 0.1 + 0.2


def test_sensor_noise_is_deterministic_under_the_seed_and_tracked():
    def run(seed):
        online = OnlinePredictor(straight_road(), [ConstantVelocity()], sensor=SensorNoise(), seed=seed, t_obs=20)
        out = {}
        for f in range(25):
            out = online.update(_scene(f, STARTS), 1)
        return out[2]["cv"].points, online

    (a, online), (b, _), (c, _) = run(1), run(1), run(2)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert all(np.isnan(d.speed) for d in online.detections)  # no speed is measured
    # the filtered speed of agent 2 (8 m/s) from noisy positions alone: cv's 4 s point within a few metres
    assert a[-1, 0] == pytest.approx(40.0 + 8.0 * 2.4 + 8.0 * 4.0, abs=4.0)


def test_pedestrians_are_detected_and_predicted_along_their_walk():
    online = OnlinePredictor(straight_road(), [ConstantVelocity()], sensor=None, t_obs=5)
    starts = {1: (20.0, -W / 2, 8.0, AgentKind.OBSERVER), 100: (45.0, 5.0, 1.0, AgentKind.PEDESTRIAN)}
    for f in range(8):
        online.update(_scene(f, starts), 1)
    assert any(d.agent_id == 100 for d in online.detections)
    path = pedestrian_path(45.0, 5.0, 1.0, 0.0, 40, 0.1)
    assert path.shape == (41, 2) and path[-1, 0] == pytest.approx(49.0) and path[0, 0] == pytest.approx(45.0)
    assert np.allclose(pedestrian_path(1.0, 2.0, 0.1, 0.0, 10, 0.1), [1.0, 2.0])  # standing still


def test_history_restarts_after_a_missed_frame_and_input_is_validated():
    online = OnlinePredictor(straight_road(), [ConstantVelocity()], t_obs=5, sensor=None)
    for f in range(4):
        online.update(_scene(f, STARTS), 1)
    online.update(_scene(5, STARTS), 1)  # frame 4 missing: histories restart
    assert online.update(_scene(6, STARTS), 1) == {}
    with pytest.raises(ValueError, match="fov_deg"):
        OnlinePredictor(None, [ConstantVelocity()], fov_deg=0.0)
    with pytest.raises(ValueError, match="predictors"):
        OnlinePredictor(None, [])


def test_hazard_ages_count_from_an_observed_start_only():
    clock = HazardAges(straight_road(red_at=200.0))
    seen = []
    for f in range(20):
        phase = LightPhase.RED if f < 3 else LightPhase.GREEN if f < 8 else LightPhase.AMBER if f < 12 else LightPhase.RED
        # a pedestrian standing 6 m left of the road's centre until frame 10, then walking towards it at 1.4 m/s
        y = 6.0 - 1.4 * 0.1 * max(f - 10, 0)
        path = pedestrian_path(45.0, y, 0.0, -1.4 if f >= 10 else 0.0, 40, 0.1)
        seen.append(clock.update(f, (phase,), {100: path}, 0.1))
    assert seen[0][0] == (np.inf,)  # RED when first seen: its start is unknown
    assert seen[9][0] == pytest.approx((0.1,)) and seen[15][0] == pytest.approx((0.7,))  # AMBER at 8, RED on from it
    assert seen[9][1][100] == np.inf and seen[10][1][100] == 0.0 and seen[19][1][100] == pytest.approx(0.9)
    assert HazardAges(straight_road()).update(0, (), {7: path}, 0.1)[1] == {7: np.inf}  # on the road when first seen
    # the online predictor keeps one such clock per run
    assert isinstance(OnlinePredictor(straight_road(), [ConstantVelocity()], sensor=None)._hazards, HazardAges)
