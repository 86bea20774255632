"""Tracking front end: Kalman filter + Rauch-Tung-Striebel smoother over observed positions and headings.

Model. Two linear Gaussian models, run one after the other:

* position: constant acceleration (CA) per world axis, state (p, v, a), driven by white jerk of spectral
  density `jerk_psd`; x and y are independent with the same noise, so they share one covariance. Only the
  positions are measured (sigma `pos_sigma`); speed, course and acceleration come from the state.
* heading: state (yaw, yaw rate), driven by white yaw acceleration of density `yaw_acc_psd`; measured by the
  observed headings (sigma `heading_sigma`) and by the smoothed course atan2(vy, vx) of the position model
  wherever the speed is at least `course_min_speed` (variance from the velocity covariance).

Why CA rather than CTRA: both models are linear, so the discretisation is exact for any time step, missing
frames are simply steps without an update, and the RTS smoother is closed-form; CTRA's nonlinear transition
needs an EKF/UKF with Jacobians that are singular at zero yaw rate and speed, and a turning vehicle is
represented well enough over a few seconds by the CA model's lateral acceleration. Real traffic accelerates
and brakes steadily, so the model carries the acceleration (issue 11). Outputs: position, yaw, speed (the
velocity along the yaw, >= 0), yaw rate and longitudinal acceleration.

The noise densities are fitted (`fit_noise`, maximum innovation likelihood over a grid) on simulated
vehicles with the sensor noise of `SENSOR_NOISE` (position 0.2 m, heading 3 deg, 2 % dropped detections);
never on real recordings. Pure functions; the same inputs give bit-identical outputs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

# Fitted by `python -m experiments.tracking_fit /tmp/trk/sim` (maximum innovation likelihood, grids
# logspace(-3, 2, 21) and logspace(-4, 1, 21)) on 40 segments of 20 s of the cars of 12 simulated episodes
# (`trajpred collect --episodes 12 --workers 1 --seconds 60 --seed 11 --out /tmp/trk/sim`), both maxima inside
# their grids. On fresh noise, at the last row of 2 s histories, RMSE vs finite differences: speed 0.37 vs
# 2.97 m/s, acceleration 0.72 vs 24.1 m/s^2, yaw rate 4.1 vs 42 deg/s, yaw 2.0 vs 2.9 deg.
FITTED_JERK_PSD = 0.1  # [m^2/s^5]
FITTED_YAW_ACC_PSD = 10**-2.5  # [rad^2/s^3]
INIT_POS_SIGMA = 100.0  # [m] prior about the first observed position (diffuse: the first output may precede it)


@dataclass(frozen=True)
class SensorNoise:
    """Simulated detection noise (the lead's accuracy specification).

    Attributes:
        pos_sigma: [m] position noise per axis.
        heading_sigma: [rad] heading noise.
        drop_prob: probability that a detection (position and heading) is missing.
    """

    pos_sigma: float = 0.2  # [m]
    heading_sigma: float = math.radians(3.0)  # [rad]
    drop_prob: float = 0.02

    def __post_init__(self) -> None:
        for name in ("pos_sigma", "heading_sigma"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"SensorNoise.{name} = {v!r}; expected a finite value > 0")
        if not 0 <= self.drop_prob < 1:
            raise ValueError(f"SensorNoise.drop_prob = {self.drop_prob!r}; expected a probability in [0, 1)")


SENSOR_NOISE = SensorNoise()


@dataclass(frozen=True)
class TrackerParams:
    """Noise of the tracking models.

    Attributes:
        pos_sigma: [m] position measurement noise per axis.
        heading_sigma: [rad] heading measurement noise.
        jerk_psd: [m^2/s^5] white-jerk spectral density of the CA model.
        yaw_acc_psd: [rad^2/s^3] white yaw-acceleration density of the heading model.
        course_min_speed: [m/s] the course of the velocity measures the heading from this speed up.
        init_speed_sigma: [m/s] prior on each velocity component (diffuse).
        init_acc_sigma: [m/s^2] prior on each acceleration component.
        init_yaw_rate_sigma: [rad/s] prior on the yaw rate.
    """

    pos_sigma: float = SENSOR_NOISE.pos_sigma
    heading_sigma: float = SENSOR_NOISE.heading_sigma
    jerk_psd: float = FITTED_JERK_PSD
    yaw_acc_psd: float = FITTED_YAW_ACC_PSD
    course_min_speed: float = 2.0  # [m/s]
    init_speed_sigma: float = 30.0  # [m/s]
    init_acc_sigma: float = 4.0  # [m/s^2]
    init_yaw_rate_sigma: float = 0.5  # [rad/s]

    def __post_init__(self) -> None:
        for name in ("pos_sigma", "heading_sigma", "jerk_psd", "yaw_acc_psd", "init_speed_sigma", "init_acc_sigma",
                     "init_yaw_rate_sigma"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"TrackerParams.{name} = {v!r}; expected a finite value > 0")
        if not (self.course_min_speed >= 0 and math.isfinite(self.course_min_speed)):
            raise ValueError(f"TrackerParams.course_min_speed = {self.course_min_speed!r}; expected a finite value >= 0")


@dataclass(frozen=True)
class TrackEstimate:
    """Smoothed kinematic state at each output time.

    Attributes:
        t: (T,) [s] output times.
        xy: (T, 2) [m] position.
        yaw: (T,) [rad] heading (unwrapped, continuous).
        v: (T,) [m/s] speed along the heading (>= 0).
        yaw_rate: (T,) [rad/s].
        accel: (T,) [m/s^2] longitudinal acceleration.
        pos_std: (T,) [m] position standard deviation per axis.
        loglik: innovation log-likelihood of all measurements (position and heading models).
    """

    t: np.ndarray
    xy: np.ndarray
    yaw: np.ndarray
    v: np.ndarray
    yaw_rate: np.ndarray
    accel: np.ndarray
    pos_std: np.ndarray
    loglik: float

    def history(self) -> np.ndarray:
        """(T, 4) rows (x, y, yaw, v), the predictors' history layout."""
        return np.column_stack([self.xy, self.yaw, self.v])


def _ca(dt: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    f = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    qm = q * np.array([[dt**5 / 20, dt**4 / 8, dt**3 / 6], [dt**4 / 8, dt**3 / 3, dt**2 / 2], [dt**3 / 6, dt**2 / 2, dt]])
    return f, qm


def _cv(dt: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    return np.array([[1.0, dt], [0.0, 1.0]]), q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])


def _kf_rts(times: np.ndarray, model, q: float, x0: np.ndarray, p0: np.ndarray, meas: list[list], wrap: bool):
    """Kalman filter and RTS smoother; `meas[k]` lists (state index, z (m,), variance) scalar measurements.

    x0 is (n, m): m independent columns sharing one covariance. Returns smoothed x (T, n, m), P (T, n, n) and
    the innovation log-likelihood."""
    n_t = len(times)
    xf, pf = np.empty((n_t,) + x0.shape), np.empty((n_t,) + p0.shape)
    xp, pp = np.empty_like(xf), np.empty_like(pf)
    fs = [np.eye(len(p0))] * n_t
    x, p, ll = x0.copy(), p0.copy(), 0.0
    for k in range(n_t):
        if k:
            f, qm = model(float(times[k] - times[k - 1]), q)
            fs[k] = f
            x, p = f @ x, f @ p @ f.T + qm
        xp[k], pp[k] = x, p
        for idx, z, r in meas[k]:
            s = p[idx, idx] + r
            gain = p[:, idx] / s
            innov = np.asarray(z, dtype=float) - x[idx]
            if wrap:
                innov = np.remainder(innov + math.pi, 2 * math.pi) - math.pi
            x = x + np.outer(gain, innov)
            p = p - np.outer(gain, p[idx])
            p = 0.5 * (p + p.T)
            ll += float(-0.5 * np.sum(np.log(2 * math.pi * s) + innov**2 / s))
        xf[k], pf[k] = x, p
    xs, ps = xf.copy(), pf.copy()
    for k in range(n_t - 2, -1, -1):
        c = np.linalg.solve(pp[k + 1].T, (pf[k] @ fs[k + 1].T).T).T  # pf F' pp^-1
        xs[k] = xf[k] + c @ (xs[k + 1] - xp[k + 1])
        ps[k] = pf[k] + c @ (ps[k + 1] - pp[k + 1]) @ c.T
    return xs, ps, ll


def _grid(t_obs: np.ndarray, t_out: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sorted union of the times (within 1e-9 s one) and the grid index of each observation and output."""
    allt = np.concatenate([t_obs, t_out])
    order = np.argsort(allt, kind="stable")
    grid, idx = [], np.empty(len(allt), dtype=np.int64)
    for i in order:
        if not grid or allt[i] - grid[-1] > 1e-9:
            grid.append(float(allt[i]))
        idx[i] = len(grid) - 1
    return np.array(grid), idx[: len(t_obs)], idx[len(t_obs) :]


POS_SIGMA_FLOOR = 1e-3  # [m] the smallest position noise `position_noise_sigma` returns (numerical floor)


def position_noise_sigma(tracks_xy: Sequence[np.ndarray], floor: float = POS_SIGMA_FLOOR) -> float | None:
    """Position measurement noise [m] per axis of a recording, estimated from its own positions.

    Sensor calibration without ground truth: at a fixed time step the second difference of a track,
    x[k+1] - 2 x[k] + x[k-1], is a dt^2 plus noise of variance 6 sigma^2; its robust spread (1.4826 x the
    median absolute deviation, pooled over both axes and every track) over sqrt(6) bounds sigma from above
    (the motion term only adds to it, more at coarse time steps). None when no track has 3 positions.
    """
    d2 = [xy[2:] - 2.0 * xy[1:-1] + xy[:-2] for xy in (np.asarray(a, dtype=float) for a in tracks_xy) if len(xy) >= 3]
    d2 = np.concatenate(d2).ravel() if d2 else np.empty(0)
    d2 = d2[np.isfinite(d2)]
    if not len(d2):
        return None
    mad = float(np.median(np.abs(d2 - np.median(d2))))
    return max(1.4826 * mad / math.sqrt(6.0), floor)


def smooth_track(t: Sequence[float], xy: np.ndarray, heading: np.ndarray | None = None,
                 t_out: Sequence[float] | None = None, params: TrackerParams | None = None) -> TrackEstimate:
    """Smoothed state of one vehicle from its observations (module docstring).

    Args:
        t: (N,) [s] strictly increasing observation times (any spacing).
        xy: (N, 2) [m] observed positions; a row with a NaN is a missed detection.
        heading: (N,) [rad] observed headings (NaN where missed), or None when none is observed.
        t_out: [s] times to estimate at (default `t`); may fall between or after the observations.
        params: the noise parameters (default the fitted ones).

    Raises:
        ValueError: shapes disagree, times not finite and strictly increasing, or no position observed.
    """
    params = params or TrackerParams()
    t = np.asarray(t, dtype=float)
    xy = np.asarray(xy, dtype=float)
    if t.ndim != 1 or xy.shape != (len(t), 2):
        raise ValueError(f"smooth_track: t {t.shape} and xy {xy.shape}; expected (N,) and (N, 2)")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ValueError("smooth_track: t must be finite and strictly increasing [s]")
    hd = np.full(len(t), np.nan) if heading is None else np.asarray(heading, dtype=float)
    if hd.shape != t.shape:
        raise ValueError(f"smooth_track: heading {hd.shape}; expected {t.shape}")
    seen = np.all(np.isfinite(xy), axis=1)
    if not seen.any():
        raise ValueError("smooth_track: no finite position observed; expected at least one")
    t_out = t if t_out is None else np.asarray(t_out, dtype=float)
    grid, at_obs, at_out = _grid(t, t_out)
    n = len(grid)
    # Position model.
    r = params.pos_sigma**2
    meas = [[] for _ in range(n)]
    for i in np.flatnonzero(seen):
        meas[at_obs[i]].append((0, xy[i], r))
    x0 = np.zeros((3, 2))
    x0[0] = xy[np.argmax(seen)]
    p0 = np.diag([INIT_POS_SIGMA**2, params.init_speed_sigma**2, params.init_acc_sigma**2])  # at grid[0], maybe unobserved
    xs, ps, ll = _kf_rts(grid, _ca, params.jerk_psd, x0, p0, meas, wrap=False)
    vel, acc = xs[:, 1, :], xs[:, 2, :]
    speed = np.linalg.norm(vel, axis=1)
    # Heading model: observed headings, and the course where the vehicle moves.
    hmeas = [[] for _ in range(n)]
    for i in np.flatnonzero(np.isfinite(hd)):
        hmeas[at_obs[i]].append((0, hd[i:i + 1], params.heading_sigma**2))
    course = np.arctan2(vel[:, 1], vel[:, 0])
    for k in np.flatnonzero(speed >= max(params.course_min_speed, 1e-6)):
        hmeas[k].append((0, course[k:k + 1], float(ps[k, 1, 1]) / speed[k] ** 2))
    first = next((m[0][1][0] for m in hmeas if m), 0.0)
    h0 = np.array([[first], [0.0]])
    hp0 = np.diag([math.pi**2, params.init_yaw_rate_sigma**2])
    hs, _, hll = _kf_rts(grid, _cv, params.yaw_acc_psd, h0, hp0, hmeas, wrap=True)
    yaw = np.unwrap(hs[:, 0, 0])
    unit = np.column_stack([np.cos(yaw), np.sin(yaw)])
    k = at_out
    return TrackEstimate(
        t=t_out.copy(), xy=xs[k, 0, :].copy(), yaw=yaw[k], v=np.maximum(np.einsum("ij,ij->i", vel, unit), 0.0)[k],
        yaw_rate=hs[k, 1, 0].copy(), accel=np.einsum("ij,ij->i", acc, unit)[k], pos_std=np.sqrt(ps[k, 0, 0]),
        loglik=ll + hll,
    )


def noisy_detections(xy: np.ndarray, yaw: np.ndarray, rng: np.random.Generator,
                     noise: SensorNoise = SENSOR_NOISE) -> tuple[np.ndarray, np.ndarray]:
    """Simulated detections of a true track: Gaussian position and heading noise, dropped rows NaN.

    Returns:
        (xy (N, 2), heading (N,)) with both NaN on the dropped rows (never the first).
    """
    xy, yaw = np.asarray(xy, dtype=float), np.asarray(yaw, dtype=float)
    z = xy + rng.normal(0.0, noise.pos_sigma, xy.shape)
    h = yaw + rng.normal(0.0, noise.heading_sigma, yaw.shape)
    drop = rng.random(len(yaw)) < noise.drop_prob
    drop[0] = False
    z[drop], h[drop] = np.nan, np.nan
    return z, h


def fit_noise(tracks: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]], seed: int = 0,
              jerk_grid: Sequence[float] = tuple(np.logspace(-3, 2, 21)),
              yaw_grid: Sequence[float] = tuple(np.logspace(-4, 1, 21)),
              noise: SensorNoise = SENSOR_NOISE) -> tuple[float, float, dict]:
    """Maximum-likelihood process noise on simulated tracks with simulated detections.

    Args:
        tracks: (t (N,) [s], xy (N, 2) [m], yaw (N,) [rad]) true tracks from the simulator.
        seed: of the detection noise.
        jerk_grid, yaw_grid: candidate densities; the jerk density is chosen first (its likelihood is that of
            the positions alone), then the yaw-acceleration density with it.

    Returns:
        (jerk_psd, yaw_acc_psd, {"jerk": [(psd, loglik)], "yaw": [(psd, loglik)]}).
    """
    rng = np.random.default_rng(seed)
    obs = [(t, *noisy_detections(xy, yaw, rng, noise)) for t, xy, yaw in tracks]
    base = TrackerParams(pos_sigma=noise.pos_sigma, heading_sigma=noise.heading_sigma)

    def total(p: TrackerParams, with_heading: bool) -> float:
        return sum(smooth_track(t, z, h if with_heading else None, params=p).loglik for t, z, h in obs)

    jerk = [(float(q), total(TrackerParams(**{**base.__dict__, "jerk_psd": float(q)}), False)) for q in jerk_grid]
    best_j = max(jerk, key=lambda r: r[1])[0]
    yaw_ll = []
    for q in yaw_grid:
        p = TrackerParams(**{**base.__dict__, "jerk_psd": best_j, "yaw_acc_psd": float(q)})
        yaw_ll.append((float(q), total(p, True)))
    return best_j, max(yaw_ll, key=lambda r: r[1])[0], {"jerk": jerk, "yaw": yaw_ll}
