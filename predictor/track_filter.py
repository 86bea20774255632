"""The online tracking front end: the Kalman filter of `predictor.tracking`, run one frame at a time.

`predictor.tracking.smooth_track` smooths a whole window (filter + RTS) and costs milliseconds per call;
the observer needs every vehicle's state every frame, so it runs the same two linear models (constant
acceleration per axis for the position, constant yaw rate for the heading; the same fitted noise,
`TrackerParams`) incrementally: one predict and update per frame and vehicle, about 0.1 ms. The filtered
estimate of the current frame is what the smoother gives there (the smoother only revises the past);
a history is the filtered estimates of its frames. Training windows are built with the same filter
(`filter_track`), so the networks see the inputs they get online.
"""

from __future__ import annotations

import math

import numpy as np

from predictor.tracking import TrackerParams

_F_CACHE: dict[tuple[float, float, float], tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}


def _models(dt: float, p: TrackerParams) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Transition and process noise of the CA position model (3x3) and the heading model (2x2) for a step dt [s]."""
    key = (round(dt, 9), p.jerk_psd, p.yaw_acc_psd)
    if key not in _F_CACHE:
        q, qy = p.jerk_psd, p.yaw_acc_psd
        f = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
        qm = q * np.array([[dt**5 / 20, dt**4 / 8, dt**3 / 6], [dt**4 / 8, dt**3 / 3, dt**2 / 2],
                           [dt**3 / 6, dt**2 / 2, dt]])
        fy = np.array([[1.0, dt], [0.0, 1.0]])
        qyy = qy * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
        _F_CACHE[key] = (f, qm, fy, qyy)
    return _F_CACHE[key]


class KalmanTrack:
    """Filtered state of one tracked object; `step(dt, xy, heading)` per frame (NaN: missed detection)."""

    def __init__(self, xy: np.ndarray, heading: float, params: TrackerParams | None = None) -> None:
        self.p = params or TrackerParams()
        r = self.p.pos_sigma**2
        self.x = np.zeros((3, 2))
        self.x[0] = xy
        self.P = np.diag([r, self.p.init_speed_sigma**2, self.p.init_acc_sigma**2])
        h0 = heading if math.isfinite(heading) else 0.0
        self.y = np.array([h0, 0.0])
        self.Py = np.diag([(self.p.heading_sigma if math.isfinite(heading) else math.pi) ** 2,
                           self.p.init_yaw_rate_sigma**2])

    def step(self, dt: float, xy: np.ndarray, heading: float) -> None:
        """Predict by dt [s], then update with the detection (skipped where it is NaN)."""
        f, qm, fy, qyy = _models(dt, self.p)
        self.x = f @ self.x
        self.P = f @ self.P @ f.T + qm
        self.y = fy @ self.y
        self.Py = fy @ self.Py @ fy.T + qyy
        self._update(xy, heading)

    def _update(self, xy: np.ndarray, heading: float) -> None:
        if np.all(np.isfinite(xy)):
            s = self.P[0, 0] + self.p.pos_sigma**2
            gain = self.P[:, 0] / s
            self.x = self.x + np.outer(gain, np.asarray(xy, dtype=float) - self.x[0])
            self.P = self.P - np.outer(gain, self.P[0])
        meas = []
        if math.isfinite(heading):
            meas.append((heading, self.p.heading_sigma**2))
        speed = float(np.hypot(*self.x[1]))
        if speed >= max(self.p.course_min_speed, 1e-6):
            meas.append((math.atan2(self.x[1, 1], self.x[1, 0]), float(self.P[1, 1]) / speed**2))
        for z, r in meas:
            s = self.Py[0, 0] + r
            gain = self.Py[:, 0] / s
            innov = (z - self.y[0] + math.pi) % (2 * math.pi) - math.pi
            self.y = self.y + gain * innov
            self.Py = self.Py - np.outer(gain, self.Py[0])

    def state(self) -> tuple[float, float, float, float, float]:
        """(x [m], y [m], yaw [rad], speed along the heading [m/s] (>= 0), longitudinal acceleration [m/s^2])."""
        yaw = float(self.y[0])
        u = np.array([math.cos(yaw), math.sin(yaw)])
        return (float(self.x[0, 0]), float(self.x[0, 1]), yaw, max(float(self.x[1] @ u), 0.0), float(self.x[2] @ u))


def filter_track(xy: np.ndarray, heading: np.ndarray, dt: float, params: TrackerParams | None = None) -> np.ndarray:
    """Filtered (x, y, yaw, v) rows (N, 4) of a track observed every dt [s] (NaN rows: missed; the first is seen)."""
    xy, heading = np.asarray(xy, dtype=float), np.asarray(heading, dtype=float)
    trk = KalmanTrack(xy[0], float(heading[0]), params)
    out = np.empty((len(xy), 4))
    out[0] = trk.state()[:4]
    for k in range(1, len(xy)):
        trk.step(dt, xy[k], float(heading[k]))
        out[k] = trk.state()[:4]
    out[:, 2] = np.unwrap(out[:, 2])
    return out


__all__ = ["KalmanTrack", "filter_track"]
