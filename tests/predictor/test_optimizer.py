"""The cost-map optimization lowers each active term on constructed cases and is never worse than its guess."""

import numpy as np
import pytest

from predictor.base import PredictContext
from predictor.costmap import build_costmap, red_stop_lines
from predictor.interpreter import interpret
from predictor.online import WARN_PROBABILITY
from predictor.optimizer import TERMS, OptimizerParams, optimize, trajectory_cost
from predictor.ours import ABLATIONS, OursPredictor, mode_red_crossings, red_crossings
from sim.types import LightPhase, Policy
from tests.predictor.test_interpreter import W, history, intersection, straight_road

OURS = OursPredictor()


def _speeds(points, start):
    return np.linalg.norm(np.diff(np.concatenate([start[None], points]), axis=0), axis=1) / 0.1


def _solve(m, h, guess=None, **kw):
    it = interpret(m, h, None)
    g = it.guess if guess is None else guess
    cm = build_costmap(m, h[-1, :3], g, it.reference, it.v_des, **kw)
    return cm, g, optimize(cm, g, h[-1])


def test_trajectory_pushed_back_inside_a_solid_boundary():
    m = straight_road()
    h = history(50, -W / 2, 10.0)
    drift = interpret(m, h, None).guess + np.array([0.0, -3.0]) * np.linspace(0, 1, 40)[:, None] ** 2
    cm, g, res = _solve(m, h, drift)
    assert res.success and res.initial_cost > 0
    before = trajectory_cost(cm, g, h[-1])
    assert res.cost_per_term["g"] < 0.05 * before["g"]
    assert np.all(res.trajectory[:, 1] > -W + 1.0)  # back inside the lane, off the edge
    assert np.abs(res.trajectory[-1, 1] + W / 2) < 0.6


def test_slow_vehicle_stops_before_red_line_and_fast_one_runs_it():
    m = straight_road(red_at=100.0)
    ctx = PredictContext(lanemap=m, light_phases=(LightPhase.RED,))
    slow = OURS.predict(history(80, -W / 2, 6.0), 40, ctx)
    assert slow.points[:, 0].max() < 100.0  # stops before the line
    assert _speeds(slow.points, np.array([80, -W / 2]))[-1] < 3.0  # from 6 m/s: braking for the line
    assert slow.info["red_crossings"] == []
    assert slow.info["cost_per_term"]["r"] <= slow.info["initial_cost"]
    fast = OURS.predict(history(90, -W / 2, 14.0), 40, ctx)
    assert fast.points[-1, 0] > 130.0  # too fast to stop within 10 m at a_max: the offence is predicted
    (crossing,) = fast.info["red_crossings"]
    assert crossing.stop_id == 0 and crossing.speed > 10.0 and crossing.distance == pytest.approx(10.0)
    green = OURS.predict(history(80, -W / 2, 6.0), 40, PredictContext(lanemap=m, light_phases=(LightPhase.GREEN,)))
    assert green.points[-1, 0] > 100.0  # the same slow vehicle drives on at green


def test_a_red_line_repels_only_until_its_release():
    m = straight_road(red_at=100.0)
    h = history(90, -W / 2, 6.0)
    it = interpret(m, h, None)
    t = np.arange(1, 41) * 0.1
    guess = np.c_[90.0 + 6.0 * t, np.full(40, -W / 2)]  # through the line at 6 m/s (crossing at about 1.7 s)
    v_des = np.tile([6.0, 0.0], (40, 1))
    costs = {}
    for until in (np.inf, 1.0, 0.0):
        cm = build_costmap(m, h[-1, :3], guess, it.reference, v_des, light_phases=(LightPhase.RED,), stop_ids=(0,),
                           stop_release={0: until})
        assert cm.stop_ids == (0,) and cm.stop_until == (until,)
        costs[until] = trajectory_cost(cm, guess, h[-1])["r"]
    assert costs[np.inf] > 1.0 and costs[1.0] < 0.05 * costs[np.inf]  # only the first second's approach counts
    assert costs[0.0] == 0.0  # released now: no red-light cost at all

def test_red_crossing_probability_is_the_weight_of_the_crossing_modes():
    m = straight_road(red_at=100.0)
    state = np.array([80.0, -W / 2, 0.0, 10.0])
    t = np.arange(1, 41)[:, None] * 0.1
    run = np.c_[80.0 + 10.0 * t[:, 0], np.full(40, -W / 2)]  # 10 m/s through the line
    stop = np.c_[80.0 + 19.0 * (1 - np.exp(-t[:, 0])), np.full(40, -W / 2)]  # stops 1 m before it
    ref = interpret(m, history(80, -W / 2, 10.0), None).reference
    lines = red_stop_lines(m, ref, (LightPhase.RED,), OURS._params.cost, state[:2])
    assert mode_red_crossings(lines, m, (LightPhase.RED,), state, [stop], np.array([1.0]), 0.1) == []
    (rc,) = mode_red_crossings(lines, m, (LightPhase.RED,), state, [stop, run], np.array([0.7, 0.3]), 0.1)
    assert rc.stop_id == 0 and rc.probability == pytest.approx(0.3) and rc.speed == pytest.approx(10.0, abs=0.1)
    assert rc.distance == pytest.approx(20.0)
    # the mean of the two crosses the line, though the stop is the likelier mode
    mean = 0.7 * stop + 0.3 * run
    assert red_crossings(lines, m, (LightPhase.RED,), state, mean, 0.1)
    assert WARN_PROBABILITY > rc.probability


def test_path_bends_around_a_construction_cone():
    m = straight_road()
    cone = np.array([[70.0, -2.5], [70.4, -2.5], [70.4, -2.1], [70.0, -2.1]])  # right half of the lane
    h = history(50, -W / 2, 10.0)
    cm, g, res = _solve(m, h, obstacles=(cone,))
    before = trajectory_cost(cm, g, h[-1])
    assert before["s"] > 0 and res.cost_per_term["s"] < 0.2 * before["s"]
    centre = cone.mean(axis=0)
    assert np.min(np.linalg.norm(res.trajectory - centre, axis=1)) > np.min(np.linalg.norm(g - centre, axis=1)) + 0.7
    k = int(np.argmin(np.abs(res.trajectory[:, 0] - centre[0])))
    assert res.trajectory[k, 1] > -W / 2 + 0.5  # swerved left, away from the cone
    assert np.abs(res.trajectory[-1, 1] - res.trajectory[0, 1]) < np.abs(res.trajectory[k, 1] - res.trajectory[0, 1])


def test_vehicle_slows_behind_a_slower_one_ahead():
    m = straight_road()
    lead = np.stack([65 + 5.0 * 0.1 * np.arange(1, 41), np.full(40, -W / 2)], axis=1)
    h = history(50, -W / 2, 10.0)
    cm, g, res = _solve(m, h, others={7: lead})
    before = trajectory_cost(cm, g, h[-1])
    assert before["d"] > 0 and res.cost_per_term["d"] < 0.2 * before["d"]
    gap = lead[:, 0] - res.trajectory[:, 0]
    assert gap.min() > 7.0  # stays behind (the guess drove through the leader)
    sp = _speeds(res.trajectory, h[-1, :2])
    assert sp[-1] < 9.0 and sp.mean() < 10.0
    free = OURS.predict(h, 40, PredictContext(lanemap=m, others={8: lead + [0.0, 2 * W]}))
    assert np.allclose(free.points, g, atol=0.05)  # a car two lanes over does not matter


def test_never_worse_than_the_guess_on_random_guesses():
    m = straight_road(red_at=100.0)
    rng = np.random.default_rng(3)
    cone = np.array([[85.0, -2.4], [85.4, -2.4], [85.4, -2.0], [85.0, -2.0]])
    for k in range(8):
        h = history(60 + 3 * k, -W / 2, 6.0 + k)
        it = interpret(m, h, None)
        guess = it.guess + rng.normal(0, 0.4 + 0.1 * k, it.guess.shape).cumsum(axis=0) * 0.3
        lead = it.guess[::-1][:40] * 0 + it.guess + [12.0, 0.0]
        cm = build_costmap(m, h[-1, :3], guess, it.reference, it.v_des, light_phases=(LightPhase.RED,),
                           obstacles=(cone,), others={5: lead})
        res = optimize(cm, guess, h[-1])
        start = sum(trajectory_cost(cm, guess, h[-1]).values())
        assert res.success and res.iterations <= 20
        assert res.cost <= start + 1e-9 and res.initial_cost == pytest.approx(start)
        assert set(res.cost_per_term) == set(TERMS)


def test_failure_falls_back_to_the_guess_and_says_so():
    m = straight_road()
    h = history(50, -W / 2, 10.0)
    it = interpret(m, h, None)
    cm = build_costmap(m, h[-1, :3], it.guess, it.reference, it.v_des)
    cm.fields["d_solid"][:] = np.nan
    res = optimize(cm, it.guess, h[-1])
    assert not res.success and res.status.startswith("fallback") and np.array_equal(res.trajectory, it.guess)


def test_optimizer_is_deterministic_and_validates_params():
    m = straight_road()
    cone = np.array([[70.0, -2.5], [70.4, -2.5], [70.4, -2.1], [70.0, -2.1]])
    h = history(50, -W / 2, 10.0)
    a = _solve(m, h, obstacles=(cone,))[2]
    b = _solve(m, h, obstacles=(cone,))[2]
    assert np.array_equal(a.trajectory, b.trajectory) and a.iterations == b.iterations
    with pytest.raises(ValueError, match="weights"):
        OptimizerParams(weights={"g": 1.0})
    with pytest.raises(ValueError, match="max_iter"):
        OptimizerParams(max_iter=-1)
    with pytest.raises(ValueError, match="weights\\['v'\\]"):
        OptimizerParams(weights={t: (np.nan if t == "v" else 1.0) for t in TERMS})


def test_ours_variants_names_and_stage_timings():
    m = intersection()
    ctx = PredictContext(lanemap=m, light_phases=(LightPhase.GREEN,))
    h = history(-30, -W / 2, 8.0)
    for name in ABLATIONS:
        p = OursPredictor.variant(name).predict(h, 40, ctx)
        assert p.method == name and p.points.shape == (40, 2) and np.all(np.isfinite(p.points))
    p = OURS.predict(h, 40, ctx)
    assert p.policy == Policy.FORWARD and p.policy_probs is None
    stages = ("network_ms", "interpreter_ms", "cost_map_ms", "optimization_ms", "forecast_ms")
    assert set(stages) | {"total_ms"} <= set(p.info) and p.info["forecast_ms"] > 0
    assert p.info["total_ms"] == pytest.approx(sum(p.info[k] for k in stages))  # every stage counted, the forecast too
    guess_only = OursPredictor.variant("ours_no_opt").predict(h, 40, ctx)
    assert "optimization_ms" not in guess_only.info
    with pytest.raises(ValueError, match="unknown ours variant"):
        OursPredictor.variant("ours_no_such")
    no_map = OURS.predict(h, 40, PredictContext())
    assert no_map.info["status"] == "guess (no map)" and no_map.points[-1, 1] == pytest.approx(-W / 2)


class _StubNet:
    """A fixed-output stand-in for PolicyNet's predict_proba interface (the real net is tested elsewhere)."""

    config = {"t_obs": 40, "use_context": False}

    def __init__(self, p):
        self.p = np.asarray(p, float)
        self.calls = []

    def predict_proba(self, histories, contexts=None):
        self.calls.append(np.shape(histories))
        return np.tile(self.p, (len(histories), 1))


def test_network_probabilities_pick_the_reference_and_are_batched():
    net = _StubNet(np.eye(6)[Policy.TURN_LEFT] * 0.9 + 0.1 / 6)
    ours = OursPredictor(policy_net=net)
    m = intersection()
    ctx = PredictContext(lanemap=m, light_phases=(LightPhase.GREEN,))
    preds = ours.predict_many([history(-20, -W / 2, 8.0), history(-30, -W / 2, 6.0)], 40, [ctx, ctx])
    assert net.calls == [(2, 40, 4)]  # one batched network call for both vehicles
    assert all(p.policy == Policy.TURN_LEFT for p in preds)
    assert preds[0].points[-1, 1] > 0.0  # turned north
    blind = OursPredictor.variant("ours_no_policy", policy_net=net).predict(history(-20, -W / 2, 8.0), 40, ctx)
    assert blind.policy == Policy.FORWARD and blind.points[-1, 1] < 0.0


def test_ours_is_deterministic_and_handles_a_standing_vehicle():
    m = straight_road(red_at=100.0)
    ctx = PredictContext(lanemap=m, light_phases=(LightPhase.RED,), obstacles=(np.array(
        [[90.0, -2.5], [90.4, -2.5], [90.4, -2.1], [90.0, -2.1]]),))
    a = OURS.predict(history(75, -W / 2, 9.0), 40, ctx)
    b = OURS.predict(history(75, -W / 2, 9.0), 40, ctx)
    assert np.array_equal(a.points, b.points) and a.info["iterations"] == b.info["iterations"]
    still = OURS.predict(history(99, -W / 2, 0.0), 40, ctx)
    assert np.allclose(still.points, [99, -W / 2], atol=1e-6) and still.info["success"]


def test_amber_stops_only_a_car_that_can_stop_and_only_red_counts_as_an_offence():
    m = straight_road(red_at=100.0)
    amber = OURS.predict(history(90, -W / 2, 14.0), 40, PredictContext(lanemap=m, light_phases=(LightPhase.AMBER,)))
    assert amber.points[-1, 0] > 100.0 and amber.info["red_crossings"] == []
    assert amber.info["cost_per_term"]["r"] == 0  # too close to stop on amber: goes through, not pushed back
    far = OURS.predict(history(60, -W / 2, 10.0), 40, PredictContext(lanemap=m, light_phases=(LightPhase.AMBER,)))
    assert far.points[:, 0].max() + 3.5 < 100.5  # far enough to stop comfortably: stops on amber
