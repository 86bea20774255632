"""Baselines: CV exact on a straight track, CTRV exact on a circle, poly on a parabola and a stop, bad input."""

import numpy as np
import pytest

from predictor.base import PredictContext, Predictor
from predictor.baselines import CTRV, ConstantVelocity, PolyFit

CTX = PredictContext()
DT = 0.1


def _track(fn, n_hist: int = 40, horizon: int = 40):
    """History (n_hist, 4) and the true future (horizon, 2) of a path fn(t) -> (x, y, yaw, v), t = 0 now."""
    t_h = DT * (np.arange(n_hist) - (n_hist - 1))
    t_f = DT * np.arange(1, horizon + 1)
    return np.stack([fn(t) for t in t_h]), np.stack([fn(t)[:2] for t in t_f])


def straight(t, yaw=0.7, v=9.0, p=(12.0, -4.0)):
    return np.array([p[0] + v * t * np.cos(yaw), p[1] + v * t * np.sin(yaw), yaw, v])


def circle(t, r=15.0, v=6.0, c=(3.0, 8.0), phase=0.4):
    a = phase + v / r * t
    return np.array([c[0] + r * np.cos(a), c[1] + r * np.sin(a), a + np.pi / 2, v])


def parabola(t, v=10.0, acc=1.0):
    return np.array([v * t, 0.5 * acc * t**2, np.arctan2(acc * t, v), np.hypot(v, acc * t)])


@pytest.mark.parametrize("pred", [ConstantVelocity(), CTRV(), PolyFit()])
def test_every_baseline_is_a_predictor_and_exact_on_a_straight_track(pred):
    hist, fut = _track(straight)
    assert isinstance(pred, Predictor)
    out = pred.predict(hist, 40, CTX)
    assert out.method == pred.name and out.points.shape == (40, 2)
    np.testing.assert_allclose(out.points, fut, atol=1e-6)


def test_cv_is_wrong_on_a_circle_but_ctrv_is_exact():
    hist, fut = _track(circle)
    np.testing.assert_allclose(CTRV().predict(hist, 40, CTX).points, fut, atol=1e-6)
    assert np.linalg.norm(ConstantVelocity().predict(hist, 40, CTX).points[-1] - fut[-1]) > 5.0


def test_ctrv_clockwise_circle_across_the_pi_wrap():
    hist, fut = _track(lambda t: circle(-t, phase=np.pi / 2) * [1, 1, 1, 1] - [0, 0, np.pi, 0])
    hist[:, 2] = (hist[:, 2] + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(CTRV().predict(hist, 40, CTX).points, fut, atol=1e-6)


def test_poly_follows_a_parabola_far_better_than_cv():
    hist, fut = _track(parabola)
    err_poly = np.linalg.norm(PolyFit().predict(hist, 40, CTX).points - fut, axis=1)
    err_cv = np.linalg.norm(ConstantVelocity().predict(hist, 40, CTX).points - fut, axis=1)
    assert err_poly[-1] < 1.0  # the ridge term leaves a small bias (0.6 m of 8 m at lam = 0.01)
    assert err_poly[-1] < 0.25 * err_cv[-1]
    np.testing.assert_allclose(PolyFit(ridge=0.0).predict(hist, 40, CTX).points, fut, atol=1e-6)


def test_poly_acceleration_regulator_limits_the_implied_acceleration():
    hist, _ = _track(lambda t: parabola(t, acc=8.0))
    out = PolyFit(ridge=0.0, a_max=3.0).predict(hist, 40, CTX)
    assert np.linalg.norm(out.info["accel"]) == pytest.approx(3.0)


def test_poly_holds_the_stop_point_instead_of_reversing():
    def braking(t, v0=8.0, a=3.0):
        return np.array([v0 * t - 0.5 * a * t**2, 0.0, 0.0, v0 - a * t])
    hist, _ = _track(braking, n_hist=20)
    out = PolyFit(ridge=0.0).predict(hist, 40, CTX)
    x = out.points[:, 0]
    assert np.all(np.diff(x) >= -1e-9)  # never moves backwards
    np.testing.assert_allclose(x[-1], 8.0**2 / 6.0, atol=1e-3)  # stops where v0^2 / (2a) puts it
    assert out.info["t_stop"] == pytest.approx(8.0 / 3.0)


@pytest.mark.parametrize("pred", [ConstantVelocity(), CTRV(), PolyFit()])
def test_nan_history_and_bad_horizon_rejected(pred):
    hist, _ = _track(straight)
    hist[5, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        pred.predict(hist, 40, CTX)
    with pytest.raises(ValueError, match="horizon"):
        pred.predict(_track(straight)[0], 0, CTX)


def test_bad_parameters_rejected():
    with pytest.raises(ValueError, match="fit_frames"):
        PolyFit(fit_frames=2)
    with pytest.raises(ValueError, match="rate_frames"):
        CTRV(rate_frames=0)
