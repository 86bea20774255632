"""Tracking front end: noisy constant-velocity / -acceleration / -turn tracks are recovered, missing frames
and any time step are tolerated, results are deterministic, the noise fit finds a known density."""

from __future__ import annotations

import math

import numpy as np
import pytest

from predictor.tracking import (
    SENSOR_NOISE,
    SensorNoise,
    TrackerParams,
    fit_noise,
    noisy_detections,
    position_noise_sigma,
    smooth_track,
)


def _straight(t: np.ndarray, v0: float, a: float, yaw: float) -> tuple[np.ndarray, np.ndarray]:
    s = v0 * t + 0.5 * a * t**2
    return np.column_stack([3.0 + s * math.cos(yaw), -2.0 + s * math.sin(yaw)]), np.full(len(t), yaw)


def _circle(t: np.ndarray, v: float, w: float) -> tuple[np.ndarray, np.ndarray]:
    yaw = 0.3 + w * t
    return np.column_stack([v / w * np.sin(yaw), -v / w * np.cos(yaw)]), yaw


def _inner(x: np.ndarray) -> np.ndarray:
    return x[5:-5]  # away from the ends, where a smoother has data on both sides


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_constant_velocity_track_is_recovered(seed):
    t = np.arange(0.0, 6.0, 0.1)
    xy, yaw = _straight(t, 12.0, 0.0, 2.5)
    z, h = noisy_detections(xy, yaw, np.random.default_rng(seed))
    est = smooth_track(t, z, h)
    raw = np.sqrt(np.nanmean(np.sum((z - xy) ** 2, axis=1)))
    assert np.sqrt(np.mean(np.sum((est.xy - xy) ** 2, axis=1))) < 0.6 * raw  # smoothing removes noise
    assert np.max(np.abs(_inner(est.v) - 12.0)) < 0.5
    assert np.max(np.abs(_inner(est.accel))) < 0.6
    assert np.degrees(np.max(np.abs(est.yaw - 2.5))) < 2.5
    assert np.degrees(np.max(np.abs(_inner(est.yaw_rate)))) < 3.0


@pytest.mark.parametrize("a", [-2.5, 1.5])
def test_constant_acceleration_track_is_recovered(a):
    t = np.arange(0.0, 5.0, 0.1)
    xy, yaw = _straight(t, 15.0, a, -0.7)
    z, h = noisy_detections(xy, yaw, np.random.default_rng(7))
    est = smooth_track(t, z, h)
    assert np.max(np.abs(_inner(est.v) - _inner(15.0 + a * t))) < 0.5
    assert abs(np.mean(_inner(est.accel)) - a) < 0.3 and np.max(np.abs(_inner(est.accel) - a)) < 0.8
    assert abs(est.accel[-1] - a) < 1.0  # the last row is what a predictor extrapolates from


def test_constant_turn_gives_yaw_rate():
    t = np.arange(0.0, 6.0, 0.1)
    xy, yaw = _circle(t, 8.0, 0.25)
    z, h = noisy_detections(xy, yaw, np.random.default_rng(3))
    est = smooth_track(t, z, h)
    assert np.max(np.abs(_inner(est.yaw_rate) - 0.25)) < 0.06
    assert np.degrees(np.max(np.abs(_inner(est.yaw - yaw)))) < 3.0 and np.degrees(np.max(np.abs(est.yaw - yaw))) < 5.0
    assert np.max(np.abs(_inner(est.v) - 8.0)) < 0.5


def test_missing_frames_and_a_gap_are_tolerated():
    t = np.arange(0.0, 6.0, 0.1)
    xy, yaw = _straight(t, 10.0, 1.0, 0.4)
    rng = np.random.default_rng(4)
    z, h = noisy_detections(xy, yaw, rng, SensorNoise(drop_prob=0.2))
    z[20:30], h[20:30] = np.nan, np.nan  # a 1 s gap
    est = smooth_track(t, z, h)
    assert np.all(np.isfinite(est.history()))
    assert np.max(np.linalg.norm(est.xy - xy, axis=1)) < 0.6  # inside the gap too
    assert est.pos_std[25] > est.pos_std[10]  # less sure where nothing was seen
    assert np.max(np.abs(_inner(est.v) - _inner(10.0 + t))) < 0.7


@pytest.mark.parametrize("dt", [0.1, 0.2, 0.25, 0.5])
def test_any_time_step_with_outputs_on_another_grid(dt):
    t = np.arange(0.0, 8.0 + 1e-9, dt)
    xy, yaw = _straight(t, 14.0, -1.0, 1.0)
    z, h = noisy_detections(xy, yaw, np.random.default_rng(5), SensorNoise(drop_prob=0.0))
    t_out = np.arange(2.0, 6.0 + 1e-9, 0.1)  # 0.1 s rows between the observations
    est = smooth_track(t, z, h, t_out=t_out)
    truth, _ = _straight(t_out, 14.0, -1.0, 1.0)
    assert est.history().shape == (len(t_out), 4)
    assert np.max(np.linalg.norm(est.xy - truth, axis=1)) < 0.35
    assert np.max(np.abs(est.v - (14.0 - t_out))) < 0.5


def test_standing_vehicle_keeps_its_observed_heading():
    t = np.arange(0.0, 3.0, 0.1)
    xy, yaw = np.tile([5.0, 5.0], (len(t), 1)), np.full(len(t), -2.0)
    z, h = noisy_detections(xy, yaw, np.random.default_rng(6))
    est = smooth_track(t, z, h)
    assert np.degrees(np.max(np.abs(est.yaw + 2.0))) < 2.0 and np.max(est.v) < 0.4
    est = smooth_track(t, z)  # no heading observed: still finite
    assert np.all(np.isfinite(est.history()))


def test_deterministic_and_pure():
    t = np.arange(0.0, 4.0, 0.1)
    xy, yaw = _circle(t, 6.0, -0.2)
    z, h = noisy_detections(xy, yaw, np.random.default_rng(8))
    z0, h0 = z.copy(), h.copy()
    a, b = smooth_track(t, z, h), smooth_track(t, z, h)
    for f in ("xy", "yaw", "v", "yaw_rate", "accel", "pos_std"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    assert a.loglik == b.loglik
    assert np.array_equal(z, z0, equal_nan=True) and np.array_equal(h, h0, equal_nan=True)  # inputs untouched


def test_bad_input_is_a_clear_error():
    t = np.arange(5) * 0.1
    with pytest.raises(ValueError, match="expected \\(N,\\) and \\(N, 2\\)"):
        smooth_track(t, np.zeros((4, 2)))
    with pytest.raises(ValueError, match="strictly increasing"):
        smooth_track(t[::-1], np.zeros((5, 2)))
    with pytest.raises(ValueError, match="no finite position"):
        smooth_track(t, np.full((5, 2), np.nan))
    with pytest.raises(ValueError, match="TrackerParams.jerk_psd = -1"):
        TrackerParams(jerk_psd=-1)
    with pytest.raises(ValueError, match="drop_prob"):
        SensorNoise(drop_prob=1.0)


def test_fit_finds_the_density_that_generated_the_motion():
    # Tracks driven by white jerk of a known density: the ML fit lands next to it on a coarse grid.
    rng = np.random.default_rng(9)
    q_true, dt, tracks = 4.0, 0.1, []
    for _ in range(6):
        n = 120
        acc = np.cumsum(rng.normal(0.0, math.sqrt(q_true * dt), (n, 2)), axis=0)
        vel = np.array([10.0, 0.0]) + np.cumsum(acc * dt, axis=0)
        xy = np.cumsum(vel * dt, axis=0)
        tracks.append((np.arange(n) * dt, xy, np.arctan2(vel[:, 1], vel[:, 0])))
    jerk, yaw_acc, table = fit_noise(tracks, seed=0, jerk_grid=(0.25, 1.0, 4.0, 16.0, 64.0), yaw_grid=(0.01, 0.1))
    assert jerk in (1.0, 4.0, 16.0) and yaw_acc in (0.01, 0.1)
    assert len(table["jerk"]) == 5 and max(table["jerk"], key=lambda r: r[1])[0] == jerk
    assert SENSOR_NOISE.pos_sigma == 0.2 and math.isclose(math.degrees(SENSOR_NOISE.heading_sigma), 3.0)


@pytest.mark.parametrize("sigma", [0.01, 0.2])
def test_position_noise_is_estimated_from_the_tracks_themselves(sigma):
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 8.0, 0.1)
    tracks = [_straight(t, v, a, yaw)[0] + rng.normal(0.0, sigma, (len(t), 2))
              for v, a, yaw in ((12.0, 0.5, 0.2), (5.0, -0.8, 2.0), (20.0, 0.0, -1.0))]
    assert position_noise_sigma(tracks) == pytest.approx(sigma, rel=0.2)
    smooth = [_straight(t, 10.0, 1.0, 0.0)[0]]  # noise-free: the floor (the motion term is a dt^2 = 0.01 m)
    assert position_noise_sigma(smooth) <= 0.01 and position_noise_sigma([np.zeros((2, 2))]) is None
