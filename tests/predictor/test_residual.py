"""The online along-path residual correction: learns a predictor's along-path error on the scene, causally, per step."""

from pathlib import Path

import numpy as np
import pytest

from predictor.base import PredictContext, Prediction, SequentialPredictMany
from predictor.baselines import BASELINES
from predictor.residual import AlongPathResidual, ResidualCorrected, regressors, shift_along
from sim.town import generate_town

H, N_OBS, DT = 40, 20, 0.1
ACCELS = (-0.25, 0.0, 0.5, 1.0)  # [m/s^2] each vehicle's steady acceleration


def _pos(aid: int, frame: int) -> np.ndarray:
    t = frame * DT
    return np.array([20.0 * aid + 10.0 * t + 0.5 * ACCELS[aid] * t * t, 4.0 * aid])


def _history(aid: int, frame: int) -> np.ndarray:
    rows = []
    for f in range(frame - N_OBS + 1, frame + 1):
        x, y = _pos(aid, f)
        rows.append((x, y, 0.0, 10.0 + ACCELS[aid] * f * DT))
    return np.array(rows)


def _run(pred, frames, lanemap=None, order=None, with_id=True):
    """{(frame, aid): points} of `pred` on the steadily accelerating vehicles, one predict_many per frame."""
    out = {}
    for f in frames:
        ids = list(order(f) if order else range(len(ACCELS)))
        ctxs = [PredictContext(lanemap=lanemap, frame=f, agent_id=a if with_id else None) for a in ids]
        for a, p in zip(ids, pred.predict_many([_history(a, f) for a in ids], H, ctxs)):
            out[(f, a)] = p.points
    return out


def _final_error(points: dict, frames) -> float:
    return float(np.sqrt(np.mean([np.sum((points[(f, a)][-1] - _pos(a, f + H)) ** 2)
                                  for f in frames for a in range(len(ACCELS))])))


def test_shift_along_moves_points_back_on_their_path_without_reversing():
    origin = np.zeros(2)
    pts = np.stack([np.arange(1, 6, dtype=float), np.zeros(5)], 1)
    assert np.allclose(shift_along(origin, pts, np.zeros(5), 0.0), pts)
    back = shift_along(origin, pts, np.full(5, 0.5), 0.0)
    assert np.allclose(back[:, 0], pts[:, 0] - 0.5) and np.allclose(back[:, 1], 0.0)
    huge = shift_along(origin, pts, np.array([3.0, 0.0, 0.0, 10.0, 0.0]), 0.0)
    assert np.all(np.diff(huge[:, 0]) >= 0) and huge[0, 0] >= 0  # in order, never behind the start
    ahead = shift_along(origin, pts, np.full(5, -1.0), 0.0)  # past the end: straight on along the last direction
    assert np.allclose(ahead[:, 0], pts[:, 0] + 1.0)
    # a bent path: the moved point stays on it
    bent = np.array([[1.0, 0.0], [2.0, 0.0], [2.0, 1.0], [2.0, 2.0]])
    b = shift_along(origin, bent, np.array([0.0, 0.0, 0.5, 0.5]), 0.0)
    assert np.allclose(b[2], [2.0, 0.5]) and np.allclose(b[3], [2.0, 1.5])


def test_learns_the_error_of_constant_velocity_on_accelerating_traffic():
    frames = range(N_OBS, 240)
    cv = BASELINES["cv"]()
    plain, corrected = _run(cv, frames), _run(ResidualCorrected(cv, prior=10.0, cap=1000.0), frames)
    late = range(180, 240)
    e_cv, e_corr = _final_error(plain, late), _final_error(corrected, late)
    assert e_cv > 3.0  # 0.5 a t^2 = 8 m at 1 m/s^2, 4 s
    assert e_corr < 0.25 * e_cv
    early = (N_OBS, N_OBS + 1)  # nothing scored yet (a frame's scores count from the next frame): as the inner predictor
    assert all(np.allclose(plain[(f, a)], corrected[(f, a)], atol=1e-9) for f in early for a in range(len(ACCELS)))
    assert not np.allclose(plain[(N_OBS + 2, 3)], corrected[(N_OBS + 2, 3)], atol=1e-6)


class _BrakesSome(SequentialPredictMany):
    """Predicts vehicles 0 and 2 to brake at 2 m/s^2 (to a stop), the others to hold their speed."""

    name = "brakes_some"

    def predict(self, history, horizon, ctx):
        t = DT * np.arange(1, horizon + 1)
        v0, b = history[-1, 3], 2.0 if ctx.agent_id in (0, 2) else 0.0
        s = np.where(t < v0 / b, v0 * t - 0.5 * b * t * t, 0.5 * v0 * v0 / b) if b else v0 * t
        return Prediction(self.name, np.stack([history[-1, 0] + s, np.full(horizon, history[-1, 1])], 1))


def test_regressors_and_a_wrongly_predicted_stop_is_learned_per_prediction():
    hist = np.array([[0.0, 0.0, 0.0, 10.0], [1.0, 0.0, 0.0, 10.0], [2.0, 0.0, 0.0, 10.0]])
    t = DT * np.arange(1, H + 1)
    x_cv = regressors(hist, np.stack([2.0 + 10.0 * t, np.zeros(H)], 1), DT)
    assert x_cv.shape == (H, 3) and np.allclose(x_cv[:, 0], 1.0) and np.allclose(x_cv[:, 1:], 0.0, atol=1e-9)
    x_brake = regressors(hist, np.stack([2.0 + 10.0 * t - 0.5 * t * t, np.zeros(H)], 1), DT)  # 1 m/s^2
    assert np.allclose(x_brake[:, 2], -0.5 * t)  # (s - v0 t) / t
    # every vehicle holds its speed (no acceleration) but two are predicted to stop: (1, a0) cannot tell them apart,
    # the predicted change of pace can, so the stop is taken back for those two and the others are left alone
    global ACCELS
    saved, ACCELS = ACCELS, (0.0, 0.0, 0.0, 0.0)
    try:
        frames = range(N_OBS, 240)
        plain, corrected = _run(_BrakesSome(), frames), _run(ResidualCorrected(_BrakesSome(), prior=10.0, cap=1000.0),
                                                            frames)
        late = range(180, 240)
        assert _final_error(plain, late) > 10.0
        assert _final_error(corrected, late) < 0.15 * _final_error(plain, late)
    finally:
        ACCELS = saved


def test_one_vehicle_weighs_at_most_cap_windows():
    frames = range(N_OBS, 240)
    few, many = ResidualCorrected(BASELINES["cv"](), cap=20.0), ResidualCorrected(BASELINES["cv"](), cap=1000.0)
    _run(few, frames), _run(many, frames)
    c_few, c_many = few.calib.coefficients(H)[-1], many.calib.coefficients(H)[-1]
    assert few.calib.n[-1] == many.calib.n[-1] > 4 * 20  # the same scores, weighed differently
    assert abs(c_few[1]) < 0.5 * abs(c_many[1])  # 4 vehicles x 20 windows against the prior of 100: shrunk
    with pytest.raises(ValueError, match="cap"):
        AlongPathResidual(H, cap=0.0)


def test_causal_order_free_and_restarting_on_a_new_scene():
    frames = range(N_OBS, 120)
    ref = _run(ResidualCorrected(BASELINES["cv"]()), frames)
    rev = _run(ResidualCorrected(BASELINES["cv"]()), frames, order=lambda f: reversed(range(len(ACCELS))))
    assert all(np.allclose(ref[k], rev[k], atol=1e-9) for k in ref)  # a frame's vehicle order does not matter
    # one object over two scenes (a map, then no map; frames restarting) gives each scene's own result
    twice = ResidualCorrected(BASELINES["cv"]())
    _run(twice, frames, lanemap=generate_town(0).lanemap)
    again = _run(twice, frames)
    assert all(np.allclose(ref[k], again[k], atol=1e-12) for k in ref)
    # without vehicle ids nothing is learned
    cv = BASELINES["cv"]()
    anon = _run(ResidualCorrected(cv), frames, with_id=False)
    assert all(np.allclose(anon[k], _run(cv, [k[0]])[k], atol=1e-12) for k in list(anon)[::37])


def test_a_prediction_is_scored_only_against_what_was_observed_by_then():
    cal = AlongPathResidual(H)
    hist = _history(0, 50)
    pts = np.stack([hist[-1, 0] + 10.0 * DT * np.arange(1, H + 1), np.zeros(H)], 1)
    cal.add(0, 50, hist, pts, np.tile([1.0, 0.0, 0.0], (H, 1)))
    cal.score(0, 55, _history(0, 55))
    cal.commit()
    assert cal.n[:5].tolist() == [1] * 5 and cal.n[5:].sum() == 0
    cal.score(0, 55, _history(0, 55))  # scored once
    cal.commit()
    assert cal.n[:5].tolist() == [1] * 5
    with pytest.raises(ValueError, match="prior"):
        AlongPathResidual(H, prior=0.0)


def test_registry_corrects_ours_and_keeps_an_uncorrected_row():
    from predictor.registry import METHODS, NO_RESIDUAL, build_predictors

    assert NO_RESIDUAL in METHODS
    net = Path(__file__).resolve().parents[2] / "assets" / "policy_net.pt"
    ours, raw = build_predictors(["ours", NO_RESIDUAL], net, residual=True)
    assert isinstance(ours, ResidualCorrected) and not isinstance(raw, ResidualCorrected)
    assert not isinstance(build_predictors(["ours"], net)[0], ResidualCorrected)  # the observer's online predictor
    assert (ours.name, raw.name) == ("ours", NO_RESIDUAL)
    assert ours.policy_net is raw.inner.policy_net  # one network, read through the correction
