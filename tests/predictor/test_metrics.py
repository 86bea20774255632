"""Tests of the prediction metrics on hand-computed cases."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from predictor import metrics as m


def _line(n: int, h: int, offset: float) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(1, h + 1, dtype=float)
    true = np.zeros((n, h, 2))
    true[:, :, 0] = t
    pred = true.copy()
    pred[:, :, 1] += offset
    return pred, true


def test_displacement_errors_constant_offset():
    pred, true = _line(3, 40, 1.5)
    e = m.displacement_errors(pred, true)
    assert e.shape == (3, 40)
    np.testing.assert_allclose(e, 1.5)


def test_errors_accept_single_prediction_and_reject_mismatch():
    pred, true = _line(1, 5, 2.0)
    assert m.displacement_errors(pred[0], true[0]).shape == (1, 5)
    with pytest.raises(ValueError, match="shape"):
        m.displacement_errors(pred, true[:, :4])


def test_lookahead_stats_hand_computed():
    # two predictions whose error grows linearly, 1 m/s and 3 m/s
    t = 0.1 * np.arange(1, 41)
    e = np.stack([1.0 * t, 3.0 * t])
    s = m.lookahead_stats(e)
    np.testing.assert_allclose(s.t_ahead, t)
    np.testing.assert_allclose(s.rmse, np.sqrt(5.0) * t)
    np.testing.assert_allclose(s.mean, 2.0 * t)
    np.testing.assert_allclose(s.std, 1.0 * t)
    assert s.count == 2
    assert s.at(4.0) == pytest.approx(np.sqrt(5.0) * 4.0)
    assert s.at(1.0) == pytest.approx(np.sqrt(5.0) * 1.0)
    with pytest.raises(ValueError, match="horizon"):
        s.at(4.5)


def test_ade_fde_miss_rate():
    e = np.array([[0.0, 1.0, 2.0], [1.0, 2.0, 3.0]])
    assert m.ade(e) == pytest.approx(1.5)
    assert m.fde(e) == pytest.approx(2.5)
    assert m.miss_rate(e, 2.5) == pytest.approx(0.5)
    assert m.miss_rate(e, 1.0) == pytest.approx(1.0)
    np.testing.assert_allclose(m.instantaneous_error(e), [1.0, 2.0])
    with pytest.raises(ValueError, match="threshold"):
        m.miss_rate(e, 0.0)
    with pytest.raises(ValueError, match="errors"):
        m.ade(np.zeros((0, 3)))


def test_end_frame_improvement_picks_best_baseline():
    imp, best = m.end_frame_improvement({"ours": 1.0, "poly": 4.0, "rnn": 2.0, "cv": 5.0})
    assert best == "rnn"
    assert imp == pytest.approx(50.0)
    imp, best = m.end_frame_improvement({"ours": 3.0, "cv": 2.0})
    assert best == "cv"
    assert imp == pytest.approx(-50.0)
    with pytest.raises(ValueError, match="baseline"):
        m.end_frame_improvement({"ours": 1.0})
    with pytest.raises(ValueError, match="ours"):
        m.end_frame_improvement({"cv": 1.0})


def test_runtime_stats():
    r = m.runtime_stats([1.0, 2.0, 3.0, 10.0])
    assert r.count == 4
    assert r.avg == pytest.approx(4.0)
    assert r.max == pytest.approx(10.0)
    assert r.median == pytest.approx(2.5)
    assert r.std == pytest.approx(np.std([1.0, 2.0, 3.0, 10.0]))
    with pytest.raises(ValueError, match="empty"):
        m.runtime_stats([])
    with pytest.raises(ValueError, match="finite"):
        m.runtime_stats([1.0, float("nan")])


def test_event_window():
    frames = np.arange(0, 100)
    mask = m.event_window(frames, 50, half_width_s=2.0)
    assert mask.sum() == 41
    assert mask[30] and mask[70] and not mask[29] and not mask[71]


@given(st.floats(0.0, 50.0), st.integers(1, 5), st.integers(1, 40))
def test_rmse_of_constant_error_is_that_error(offset, n, h):
    pred, true = _line(n, h, offset)
    s = m.lookahead_stats(m.displacement_errors(pred, true))
    np.testing.assert_allclose(s.rmse, offset, atol=1e-9)
    np.testing.assert_allclose(s.std, 0.0, atol=1e-9)


def test_runtime_summary_pools_episodes_and_drops_each_first_row_for_steady():
    from predictor.metrics import runtime_summary

    eps = [[[10.0, 1.0], [2.0, 1.0], [4.0, 1.0]], [[20.0, 3.0], [6.0, 3.0]]]
    s = runtime_summary(eps, ("a_ms", "b_ms"))
    assert s["count"] == 5 and s["stages"]["a_ms"]["max"] == 20.0
    assert s["steady"]["count"] == 3 and s["steady"]["stages"]["a_ms"]["avg"] == 4.0
    assert runtime_summary([[], []], ("a_ms",)) is None
