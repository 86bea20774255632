"""The tracking front end in `trajpred evaluate-real`: every method's history from the same smoothed track.

`predictor.evaluation.run_windows` hands each method the recorded states of the window's vehicle, linearly
interpolated to 0.1 s. With a tracker, `Tracked` replaces that history, for every method alike, by
`predictor.tracking.smooth_track` (with the simulated sensor's noise model; `kalman-auto`: the position noise
estimated from the file's own tracks by `predictor.tracking.position_noise_sigma`, a calibration without ground
truth) of the vehicle's recorded positions (at the file's own time step, never
interpolated) inside the same observation window, ending at the current step, so nothing later than the
prediction time is used. The recorded orientations and speeds are not used: in the CommonRoad NGSIM files
they are derived from the positions, the orientation at step k being the direction from position k to
position k+1 (median difference 0.003 deg over all three files), so the recorded yaw of the current step
carries the next position, and as a measurement it would count the positions twice. (The interpolated
recorded history, `--tracker none`, keeps that 0.1 s look-ahead.) The window's vehicle is the one recorded
at the current step at the history's last position.
"""

from __future__ import annotations

import math

import numpy as np

from predictor.base import PredictContext, Prediction, Predictor, SequentialPredictMany
from predictor.tracking import TrackerParams, position_noise_sigma, smooth_track
from sim.types import FRAME_DT

TRACKERS = ("kalman", "kalman-auto", "none")  # --tracker choices
_MATCH_M = 1e-6  # [m] the history's last row is the recorded position (np.interp at a sample time)


class TrackedScene:
    """One scenario's recorded observations, and the smoothed histories made from them (cached)."""

    def __init__(self, sc, obs_s: float, params: TrackerParams | None = None) -> None:
        self.sc, self.params = sc, params or TrackerParams()
        self.n_obs = round(obs_s / FRAME_DT)
        self.ratio = sc.dt / FRAME_DT
        self.at: dict[int, list[tuple[object, int]]] = {}
        for tr in sc.tracks:
            for k, ts in enumerate(tr.time_steps):
                self.at.setdefault(int(ts), []).append((tr, k))
        self.cache: dict[tuple, np.ndarray] = {}
        self.unmatched = 0

    def _find(self, history: np.ndarray, frame: int):
        base = frame / self.ratio
        for ts in dict.fromkeys((math.floor(base), math.ceil(base), math.floor(base) - 1, math.ceil(base) + 1)):
            for tr, k in self.at.get(int(ts), ()):
                if np.max(np.abs(tr.xy[k] - history[-1, :2])) < _MATCH_M:
                    return tr, k
        return None

    def history(self, history: np.ndarray, frame: int) -> np.ndarray:
        """The smoothed (n_obs, 4) history of the vehicle whose recorded window `history` is (itself if none)."""
        key = (frame, float(history[-1, 0]), float(history[-1, 1]), len(history))
        if key in self.cache:
            return self.cache[key]
        found = self._find(np.asarray(history, dtype=float), frame)
        if found is None:
            self.unmatched += 1
            return history
        tr, k = found
        t = tr.time_steps * self.sc.dt
        t_out = t[k] - FRAME_DT * np.arange(len(history) - 1, -1, -1)
        keep = (t >= t_out[0] - 1e-9) & (t <= t[k] + 1e-9)
        est = smooth_track(t[keep], tr.xy[keep], None, t_out=t_out, params=self.params)
        out = est.history()
        self.cache[key] = out
        return out


class Tracked(SequentialPredictMany):
    """`inner` (under its own name) fed the smoothed history of `scene` instead of the recorded one."""

    def __init__(self, inner: Predictor, scene: TrackedScene) -> None:
        self.inner, self.scene, self.name = inner, scene, inner.name

    def predict(self, history, horizon: int, ctx: PredictContext) -> Prediction:
        """The inner prediction from the tracked history."""
        return self.inner.predict(self.scene.history(np.asarray(history, dtype=float), ctx.frame), horizon, ctx)


def tracked(predictors, sc, obs_s: float, tracker: str) -> tuple[list, TrackedScene | None]:
    """The predictors of one scenario under `tracker` ("kalman" wraps each in `Tracked` with the simulated sensor's
    noise model, "kalman-auto" with the file's own position noise, "none" keeps them)."""
    if tracker not in TRACKERS:
        raise ValueError(f"--tracker = {tracker!r}; expected one of {TRACKERS}")
    if tracker == "none":
        return list(predictors), None
    sigma = file_pos_sigma(sc) if tracker == "kalman-auto" else None
    scene = TrackedScene(sc, obs_s, None if sigma is None else TrackerParams(pos_sigma=sigma))
    return [Tracked(p, scene) for p in predictors], scene


def file_pos_sigma(sc) -> float | None:
    """[m] the position noise of a recording's tracks (`position_noise_sigma`), for `--tracker kalman-auto`."""
    return position_noise_sigma([tr.xy for tr in sc.tracks])
