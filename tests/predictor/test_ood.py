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
