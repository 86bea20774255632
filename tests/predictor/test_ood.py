"""Speeds outside the policy network's training range: FORWARD as without a network, the rest unchanged."""

import numpy as np

from predictor.base import PredictContext
from predictor.ours import NET_MAX_SPEED
from predictor.registry import build_predictors
from tests.factories import straight_road
from tests.paths import ROOT


def _history(v: float, frames: int = 20) -> np.ndarray:
    t = (np.arange(frames) - (frames - 1)) * 0.1
    return np.stack([50.0 + v * t, np.full(frames, -1.75), np.zeros(frames), np.full(frames, v)], axis=1)


def test_a_vehicle_faster_than_the_training_towns_gets_forward_and_a_steady_forecast():
    ours = build_predictors(["ours"], ROOT / "assets" / "policy_net.pt")[0]
    lm = straight_road(length=600.0).lanemap
    ctx = PredictContext(lanemap=lm)
    slow, fast = ours.policy_probs([_history(10.0), _history(NET_MAX_SPEED + 15.0)], ctx)
    assert slow is not None and np.isclose(slow.sum(), 1.0) and fast is None
    pred = ours.predict(_history(35.0), 40, ctx)
    step = np.linalg.norm(np.diff(pred.points, axis=0), axis=1) / 0.1
    assert np.all(np.abs(step - 35.0) < 1.0)  # no braking to the 13.9 m/s limit, no acceleration
    assert np.all(np.abs(pred.points[:, 1] + 1.75) < 0.3)  # keeps its lane


def test_a_slow_vehicle_on_a_road_faster_than_the_training_towns_gets_forward_too():
    # A highway (limit above NET_MAX_SPEED) is outside the town-trained network's range even for a car below it:
    # behind a leader the network read YIELD there, and the YIELD mode braked steady highway followers to a stop.
    from tests.predictor.test_interpreter import _lane, _line

    ours = build_predictors(["ours"], ROOT / "assets" / "policy_net.pt")[0]
    town = straight_road(length=600.0).lanemap
    highway = type(town)([_lane(0, _line(0, -1.75, 600, -1.75), speed_limit=NET_MAX_SPEED + 5.0)], name="highway")
    on_town, = ours.policy_probs([_history(18.0)], PredictContext(lanemap=town))
    on_highway, = ours.policy_probs([_history(18.0)], PredictContext(lanemap=highway))
    assert on_town is not None and on_highway is None
    pred = ours.predict(_history(18.0), 40, PredictContext(lanemap=highway))
    assert [m[0] for m in pred.info["modes"]] == ["FORWARD"]
    step = np.linalg.norm(np.diff(pred.points, axis=0), axis=1) / 0.1
    assert np.all(np.abs(step - 18.0) < 1.0)  # keeps its pace
