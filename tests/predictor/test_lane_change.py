"""Lane changes from the lateral motion, for vehicles the policy network does not cover (roads faster than its
training towns): `predictor.lane_change` and its use in ours."""

from dataclasses import replace

import numpy as np
import pytest

from predictor.base import PredictContext
from predictor.lane_change import lane_change_probs, lateral_consistent, lateral_speed, turn_consistent
from predictor.registry import build_predictors
from sim.types import Policy
from tests.factories import straight_road
from tests.paths import ROOT

RIGHT, LEFT = -5.25, -1.75  # [m] centre lines of the eastbound lanes (right, left) of `straight_road`


def _history(y_end: float, vy: float, v: float = 28.0, frames: int = 20, x_end: float = 100.0) -> np.ndarray:
    t = (np.arange(frames) - (frames - 1)) * 0.1
    return np.stack([x_end + v * t, y_end + vy * t, np.full(frames, np.arctan2(vy, v)), np.full(frames, v)], axis=1)


def _highway():
    return straight_road(lanes_per_dir=2, length=600.0, speed_limit=30.0).lanemap


def test_the_lateral_motion_tells_a_lane_change_from_lane_keeping_and_from_one_just_finished():
    lm = _highway()
    d, d_start, vy = lateral_speed(lm, _history(RIGHT + 0.5, 0.8), 0.1)
    assert abs(d - 0.5) < 0.05 and abs(d_start + 0.3) < 0.05 and abs(vy - 0.8) < 0.05
    changing = lane_change_probs(lm, _history(RIGHT + 0.5, 0.8), 0.1)
    keeping = lane_change_probs(lm, _history(RIGHT + 0.1, 0.0), 0.1)
    crossed = lane_change_probs(lm, _history(LEFT - 1.2, 0.8), 0.1)  # in its new lane, still moving to its centre
    rightwards = lane_change_probs(lm, _history(LEFT - 0.4, -0.7), 0.1)
    for p in (changing, keeping, crossed, rightwards):
        assert np.isclose(p.sum(), 1.0) and p[Policy.YIELD] == p[Policy.TURN_LEFT] == p[Policy.TURN_RIGHT] == 0.0
    assert changing[Policy.LANE_CHANGE_LEFT] > 0.8
    assert keeping[Policy.FORWARD] > 0.9
    assert crossed[Policy.LANE_CHANGE_LEFT] == 0.0 and crossed[Policy.FORWARD] > 0.95
    assert rightwards[Policy.LANE_CHANGE_RIGHT] > 0.5 > rightwards[Policy.LANE_CHANGE_LEFT]


def test_ours_predicts_a_highway_lane_change_in_progress_and_keeps_a_steady_car_in_its_lane():
    shipped = build_predictors(["ours"], ROOT / "assets" / "policy_net.pt")[0]
    assert not shipped.lane_change_kinematics  # an option, off by default
    ours = replace(shipped, lane_change_kinematics=True)
    lm = _highway()
    ctx = PredictContext(lanemap=lm)
    hist = _history(RIGHT + 0.5, 0.8)
    with_kin, without = (p.predict(hist, 40, ctx) for p in (ours, shipped))
    assert with_kin.policy_probs is not None and with_kin.policy_probs[Policy.LANE_CHANGE_LEFT] > 0.8
    assert without.policy_probs is None  # beyond the network's towns: FORWARD alone
    assert abs(with_kin.points[-1, 1] - LEFT) < 1.0  # in the left lane at 4 s
    assert abs(without.points[-1, 1] - RIGHT) < abs(with_kin.points[-1, 1] - RIGHT) - 1.5
    steady = ours.predict(_history(RIGHT, 0.0), 40, ctx)
    assert np.all(np.abs(steady.points[:, 1] - RIGHT) < 0.3)
    town = straight_road(lanes_per_dir=2, length=600.0).lanemap  # a town street: the network's probabilities
    slow = _history(RIGHT + 0.5, 0.8, v=10.0)
    probs, = ours.policy_probs([slow], PredictContext(lanemap=town))
    fused = lateral_consistent(town, slow, 0.1, probs)  # consistent with its motion: moving off-centre to the left
    assert np.allclose(ours.predict(slow, 40, PredictContext(lanemap=town)).policy_probs, fused)
    assert fused[Policy.LANE_CHANGE_LEFT] == pytest.approx(probs[[Policy.FORWARD, Policy.LANE_CHANGE_LEFT,
                                                                  Policy.LANE_CHANGE_RIGHT]].sum())


def test_a_car_settling_fast_into_its_new_lane_is_keeping_it():
    # Just across the line of a quick change to the right: 1.1 m left of the new lane's centre, moving right at 1.7
    # m/s. Neither a change to the right (already across) nor one to the left (it moves the other way).
    lm = _highway()
    p = lane_change_probs(lm, _history(RIGHT + 1.1, -1.7), 0.1)
    assert p[Policy.FORWARD] > 0.99
    arrived = np.concatenate([_history(RIGHT + 1.0, -1.0, frames=10, x_end=72.0), _history(RIGHT, 0.0, frames=10)])
    p = lane_change_probs(lm, arrived[-11:], 0.1)  # back at the centre after settling: its 1 s slope still -0.9 m/s
    assert p[Policy.FORWARD] > 0.95


def test_a_car_outside_every_mapped_lane_is_predicted_without_the_map():
    # A recording whose map leaves out the lane a car drives on (here: 3.5 m right of the only mapped lane): the map
    # would pull the car onto the mapped lane; without it the car keeps its line.
    from tests.predictor.test_interpreter import _lane, _line

    ours = build_predictors(["ours"], ROOT / "assets" / "policy_net.pt")[0]
    one = type(_highway())([_lane(0, _line(0, -1.75, 600, -1.75), speed_limit=30.0)], name="one lane")
    beside = _history(-5.25, 0.0)
    assert not one.inside_drivable(beside[-1:, :2])[0]
    pred = ours.predict(beside, 40, PredictContext(lanemap=one))
    assert pred.info["status"] == "guess (no map)"
    assert np.all(np.abs(pred.points[:, 1] + 5.25) < 0.1)
    on = ours.predict(_history(-1.75, 0.0), 40, PredictContext(lanemap=one))  # on the lane: the map as before
    assert on.info["status"] != "guess (no map)"
    # Just over the edge (0.5 m beyond it: a car hugging the curb, or tracking noise) keeps the map and its lane.
    edge = _history(-4.0, 0.0)
    assert not one.inside_drivable(edge[-1:, :2])[0]
    near = ours.predict(edge, 40, PredictContext(lanemap=one))
    assert near.info["status"] != "guess (no map)" and near.points[-1, 1] > -3.5
    # Just left the mapped area (1.75 m beyond the edge now, on the lane 1 s ago: a wide turn, not an unmapped lane)
    # keeps the map; without the hold (`off_map_hold_s` 0) the map goes at once.
    left = _history(-5.25, -3.5)
    assert one.inside_drivable(left[-11:-10, :2])[0] and not one.inside_drivable(left[-1:, :2])[0]
    assert ours.predict(left, 40, PredictContext(lanemap=one)).info["status"] != "guess (no map)"
    at_once = replace(ours, off_map_hold_s=0.0).predict(left, 40, PredictContext(lanemap=one))
    assert at_once.info["status"] == "guess (no map)"
    with pytest.raises(ValueError, match="off_map_hold_s"):
        replace(ours, off_map_hold_s=-1.0)


def test_lateral_consistency_follows_a_clear_sideways_motion_and_leaves_the_rest():
    lm = _highway()
    net = np.zeros(len(Policy))
    net[[Policy.FORWARD, Policy.YIELD, Policy.LANE_CHANGE_LEFT, Policy.LANE_CHANGE_RIGHT]] = 0.5, 0.1, 0.3, 0.1

    def fused(y_end, vy):
        return lateral_consistent(lm, _history(y_end, vy), 0.1, net)

    assert np.array_equal(fused(RIGHT + 0.1, 0.0), net)  # no sideways motion: the network as it is
    assert np.array_equal(fused(RIGHT + 0.8, 0.3), net)  # within a lane keeper's wander
    out = fused(RIGHT + 0.8, 0.9)  # well off the centre, moving left: changing left
    assert out[Policy.LANE_CHANGE_LEFT] == pytest.approx(0.9) and out[Policy.FORWARD] == out[Policy.LANE_CHANGE_RIGHT] == 0
    assert out[Policy.YIELD] == net[Policy.YIELD] and out.sum() == pytest.approx(net.sum())
    crossed = fused(LEFT - 1.0, 0.9)  # in the new lane, still moving to its centre: no change back, no further one
    assert crossed[Policy.LANE_CHANGE_RIGHT] == 0 and crossed[Policy.FORWARD] == pytest.approx(0.6)
    assert crossed[Policy.LANE_CHANGE_LEFT] == net[Policy.LANE_CHANGE_LEFT]  # no lane to its left: left to feasibility
    early = fused(RIGHT + 0.3, 0.9)  # moving, but not yet off the centre: only the change against it goes
    assert early[Policy.FORWARD] == pytest.approx(0.6) and early[Policy.LANE_CHANGE_LEFT] == pytest.approx(0.3)


def test_in_a_junction_box_the_turn_beliefs_follow_where_the_car_is():
    from tests.predictor.test_interpreter import W, intersection

    lm = intersection()  # connectors 10 straight, 11 left, 12 right from approach lane 0; the box from x = -10
    net = np.zeros(len(Policy))
    net[[Policy.FORWARD, Policy.YIELD, Policy.TURN_LEFT, Policy.TURN_RIGHT, Policy.LANE_CHANGE_LEFT]] = (
        0.3, 0.1, 0.25, 0.25, 0.1)
    approach = turn_consistent(lm, np.array([-20.0, -W / 2, 0.0]), net)  # before the box: the anticipation stays
    entry = turn_consistent(lm, np.array([-9.8, -W / 2, 0.0]), net)  # the connectors still coincide
    straight = turn_consistent(lm, np.array([-2.0, -W / 2, 0.0]), net)  # 8 m into the box, heading straight on
    a = np.pi / 4  # half-way round the left connector (radius 10 + W / 2 about (-10, 10)), heading along it
    left = turn_consistent(lm, np.array([-10 + 11.75 * np.sin(a), 10 - 11.75 * np.cos(a), a]), net)
    assert np.array_equal(approach, net)
    assert np.allclose(entry, net, atol=0.02)
    for p in (entry, straight, left):
        assert p.sum() == pytest.approx(1.0) and p[Policy.LANE_CHANGE_LEFT] == pytest.approx(0.1)
    assert straight[Policy.FORWARD] + straight[Policy.YIELD] > 0.85 and straight[Policy.TURN_LEFT] < 0.01
    assert straight[Policy.FORWARD] / straight[Policy.YIELD] == pytest.approx(3.0)  # the same line: the same weight
    assert left[Policy.TURN_LEFT] > 0.85 and left[Policy.TURN_RIGHT] < 1e-6
