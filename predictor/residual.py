"""Online along-path residual correction: a predictor's own past errors on this scene, learned while it is observed.

How far a vehicle gets along its path is what every predictor gets most wrong (the errors are mostly
longitudinal), and how much of a measured acceleration persists differs between kinds of traffic: on a free
highway a car speeding up keeps speeding up for seconds, in town it answers the next leader or line. No fixed
model has it right everywhere, but every scene shows it: each vehicle's earlier predictions can be compared with
where the vehicle was then seen.

`ResidualCorrected(inner)` does that online. For every look-ahead step k it keeps the least-squares statistics of the
inner predictor's along-path error e_k (prediction minus observed position, along the predicted direction at
step k) on the regressors x_k = (1, a0, d_k): a0 the vehicle's measured acceleration at prediction time
(`interpreter.measured_accel` of the same history) and d_k = (s_k - v0 t_k) / t_k the inner predictor's own
predicted change of pace, s_k its predicted distance along the path at step k (time t_k) and v0 the measured
speed (how far the prediction is from holding the speed, per second of look-ahead: a predicted stop, a
predicted start-up; so the fit also learns how much of the inner predictor's longitudinal belief the scene's
drivers bear out):

    e_k ~ c_k . x_k,   c_k = (sum x_k x_k^T + prior I)^-1 sum x_k e_k

(ridge towards no correction; `prior` acts as that many windows of zero error at unit regressors), and moves
each predicted point back along its own path by c_k . x_k (never backwards past the previous point, never behind
the start: no reversal; the path's shape, and so its lane, is kept). A prediction is scored against the
vehicle's observed position (the row of its later history at that frame, the tracker's output: nothing a car
would not have), and the statistics learned from the observations of frame t are used from frame t + 1 on, so
a frame's predictions do not depend on the order of its vehicles. The statistics start empty on each scene (a
new map or an earlier frame than the last one seen). Only the inner predictor's own past predictions are
used, never a recorded future.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from predictor.base import PredictContext, Prediction, Predictor
from predictor.interpreter import measured_accel
from predictor.ours import no_reversal

# Ridge prior [windows]; chosen on simulated recordings of training seeds (highways 5010-5013, towns 5110-5113,
# 60 s at 0.1 s, every vehicle; offline replay with exact accelerations: 20 / 50 / 100 / 200 gave RMSE at 4 s
# 5.034 / 5.030 / 5.026 / 5.021 m in the towns and 3.08-3.13 on the highways, against 5.105 / 3.244 without;
# forgetting with a half-life of 10 or 30 s was no better), never on an evaluation scene or a real file.
RESIDUAL_PRIOR = 100.0
# [windows] the most one vehicle weighs in the fit at each step (2 s of its predictions at 10 Hz): the correction
# needs several drivers, not one driver's many alike windows (full online runs on training towns: see the README).
RESIDUAL_CAP = 20.0
N_REGRESSORS = 3  # (1, a0, d_k); d_k chosen on the same recordings (offline, towns 5.024 -> 4.936 m at 4 s)
_MIN_STEP = 1e-6  # [m] a step shorter than this keeps the previous direction


@dataclass
class _Pending:
    frame: int  # prediction time [frames]
    points: np.ndarray  # (H, 2) the inner prediction
    dirs: np.ndarray  # (H, 2) unit directions along it
    x: np.ndarray  # (H, N_REGRESSORS) regressors per step
    next_k: int = 1  # the first look-ahead step not yet scored


def path_directions(origin: np.ndarray, points: np.ndarray, heading: float) -> np.ndarray:
    """(H, 2) unit direction of travel at each predicted point: its step from the previous one (the previous
    direction where it does not move; `heading` [rad] before the first move)."""
    steps = np.diff(np.vstack([origin, points]), axis=0)
    norm = np.linalg.norm(steps, axis=1)
    moved = norm > _MIN_STEP
    dirs = np.vstack([[math.cos(heading), math.sin(heading)], steps / np.where(moved, norm, 1.0)[:, None]])
    last = np.maximum.accumulate(np.where(moved, np.arange(1, len(points) + 1), 0))  # forward fill, 0: the heading
    return dirs[last]


def shift_along(origin: np.ndarray, points: np.ndarray, back: np.ndarray, heading: float) -> np.ndarray:
    """Points moved back along their own path (origin, points[0], ...) by `back` [m] per step (negative: ahead),
    kept in order (none behind the previous one, none behind the origin); past the path's end it continues
    straight along its last direction. `points` (H, 2), or (K, H, 2) for K paths from the same origin."""
    pts = np.asarray(points, dtype=float)
    many = pts.reshape(-1, *pts.shape[-2:])
    k, h = many.shape[:2]
    poly = np.concatenate([np.broadcast_to(origin, (k, 1, 2)), many], axis=1)
    s = np.concatenate([np.zeros((k, 1)), np.cumsum(np.linalg.norm(np.diff(poly, axis=1), axis=2), axis=1)], axis=1)
    target = np.maximum.accumulate(np.maximum(s[:, 1:] - back, 0.0), axis=1)
    end = s[:, -1:]
    inside = np.minimum(target, end)
    span = end[:, 0].max() + 1.0  # one sorted axis for all paths: path i's arc lengths offset by i * span
    off = (np.arange(k) * span)[:, None]
    idx = np.clip(np.searchsorted((s + off).ravel(), (inside + off).ravel(), side="right") - 1, 0, None).reshape(k, h)
    idx = np.minimum(idx - np.arange(k)[:, None] * (h + 1), h - 1)
    rows = np.arange(k)[:, None]
    s0, s1 = s[rows, idx], s[rows, idx + 1]
    w = np.where(s1 - s0 > _MIN_STEP, (inside - s0) / np.where(s1 - s0 > _MIN_STEP, s1 - s0, 1.0), 0.0)
    out = poly[rows, idx] + w[..., None] * (poly[rows, idx + 1] - poly[rows, idx])
    ahead = target - inside
    if np.any(ahead > 0):
        step = np.diff(poly, axis=1)
        norm = np.linalg.norm(step, axis=2)
        moved = norm > _MIN_STEP
        last = h - 1 - np.argmax(moved[:, ::-1], axis=1)  # the last step that moves (none: the heading)
        end_dir = np.where(moved.any(axis=1)[:, None], step[np.arange(k), last] / np.maximum(norm[np.arange(k), last],
                           _MIN_STEP)[:, None], np.array([math.cos(heading), math.sin(heading)]))
        out = out + ahead[..., None] * end_dir[:, None, :]
    return out.reshape(pts.shape)


class AlongPathResidual:
    """The statistics of one scene: per vehicle and look-ahead step, sum x x^T, sum x e and the count of its scored
    predictions. In the fit each vehicle weighs at most `cap` windows per step (its windows are one driver's, much
    alike from one frame to the next), so a scene with few vehicles in view is corrected little."""

    def __init__(self, horizon: int, prior: float = RESIDUAL_PRIOR, cap: float = RESIDUAL_CAP) -> None:
        if not (math.isfinite(prior) and prior > 0):
            raise ValueError(f"AlongPathResidual.prior = {prior!r}; expected a finite value > 0 [windows]")
        if not (math.isfinite(cap) and cap > 0):
            raise ValueError(f"AlongPathResidual.cap = {cap!r}; expected a finite value > 0 [windows]")
        self.horizon, self.prior, self.cap = int(horizon), float(prior), float(cap)
        self.reset()

    def reset(self) -> None:
        """Forget everything (a new scene)."""
        self.stats: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}  # vehicle -> (sxx, sxe, n) per step
        self._new: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.pending: dict[int, list[_Pending]] = {}
        self._sxx = np.zeros((self.horizon, N_REGRESSORS, N_REGRESSORS))
        self._sxe = np.zeros((self.horizon, N_REGRESSORS))

    @property
    def n(self) -> np.ndarray:
        """(horizon,) scored predictions per step, all vehicles."""
        return sum((st[2] for st in self.stats.values()), np.zeros(self.horizon, dtype=int))

    def score(self, agent_id: int, frame: int, history: np.ndarray) -> None:
        """Score `agent_id`'s pending predictions at the frames its `history` (rows up to `frame`) covers; the
        result counts from the next `commit`."""
        kept, xs, es, ks = [], [], [], []
        n = len(history)
        for p in self.pending.get(agent_id, ()):
            last = min(frame - p.frame, len(p.points))
            for k in range(max(p.next_k, frame - p.frame - n + 1), last + 1):  # the steps whose frame the history covers
                xs.append(p.x[k - 1])
                es.append(float((p.points[k - 1] - history[n - 1 - (frame - (p.frame + k)), :2]) @ p.dirs[k - 1]))
                ks.append(k - 1)
            p.next_k = max(p.next_k, last + 1)
            if p.next_k <= len(p.points):
                kept.append(p)
        self.pending[agent_id] = kept
        if ks:
            x, e, k = np.array(xs), np.array(es), np.array(ks)
            new = self._new.setdefault(agent_id, (np.zeros((self.horizon, N_REGRESSORS, N_REGRESSORS)),
                                                  np.zeros((self.horizon, N_REGRESSORS)),
                                                  np.zeros(self.horizon, dtype=int)))
            np.add.at(new[0], k, x[:, :, None] * x[:, None, :])
            np.add.at(new[1], k, x * e[:, None])
            np.add.at(new[2], k, 1)

    def commit(self) -> None:
        """Fold the scores gathered since the last commit into the statistics (and the capped sums of the fit)."""
        if not self._new:
            return
        for aid in sorted(self._new):  # each changed vehicle's weighted share replaced (the others' unchanged)
            xx, xe, n = self._new[aid]
            if aid in self.stats:
                sxx, sxe, sn = self.stats[aid]
                w = np.minimum(1.0, self.cap / np.maximum(sn, 1))
                self._sxx -= w[:, None, None] * sxx
                self._sxe -= w[:, None] * sxe
                xx, xe, n = sxx + xx, sxe + xe, sn + n
            self.stats[aid] = (xx, xe, n)
            w = np.minimum(1.0, self.cap / np.maximum(n, 1))
            self._sxx += w[:, None, None] * xx
            self._sxe += w[:, None] * xe
        self._new = {}

    def drop_stale(self, frame: int) -> None:
        """Forget pending predictions that can no longer be scored (vehicles gone for a whole horizon)."""
        for aid in [a for a, ps in self.pending.items() if not ps or frame - ps[-1].frame > self.horizon]:
            del self.pending[aid]

    def coefficients(self, horizon: int) -> np.ndarray:
        """(horizon, N_REGRESSORS) c_k: the ridge solution per step (zeros where nothing was scored)."""
        h = min(horizon, self.horizon)
        a = self._sxx[:h] + self.prior * np.eye(N_REGRESSORS)
        out = np.zeros((horizon, N_REGRESSORS))
        out[:h] = np.linalg.solve(a, self._sxe[:h, :, None])[..., 0]
        return out

    def add(self, agent_id: int, frame: int, history: np.ndarray, points: np.ndarray, x: np.ndarray) -> None:
        """Remember a prediction (H, 2) with its regressors `x` (H, N_REGRESSORS) to score it later."""
        origin = np.asarray(history[-1, :2], dtype=float)
        dirs = path_directions(origin, points, float(history[-1, 2]))
        if np.shape(x) != (len(points), N_REGRESSORS):
            raise ValueError(f"AlongPathResidual.add: regressors of shape {np.shape(x)}; expected "
                             f"({len(points)}, {N_REGRESSORS}), one row per predicted point")
        h = self.horizon
        self.pending.setdefault(agent_id, []).append(_Pending(frame, points[:h].copy(), dirs[:h], np.array(x[:h])))


def regressors(history: np.ndarray, points: np.ndarray, dt: float) -> np.ndarray:
    """(H, 3) x_k = (1, a0, d_k) of a history and the inner prediction `points` (H, 2) from its last pose, steps
    `dt` [s] apart: a0 the measured acceleration [m/s^2], d_k = (s_k - v0 t_k) / t_k [m/s] the predicted change of
    pace, s_k the predicted distance along the path and v0 the history's last speed."""
    pts = np.asarray(points, dtype=float)
    s = np.cumsum(np.linalg.norm(np.diff(np.vstack([history[-1, :2], pts]), axis=0), axis=1))
    t = dt * np.arange(1, len(pts) + 1)
    v0 = float(history[-1, 3])
    if not math.isfinite(v0):  # no speed measured: the last step's
        v0 = float(np.linalg.norm(history[-1, :2] - history[-2, :2])) / dt if len(history) > 1 else 0.0
    v0 = max(v0, 0.0)
    return np.column_stack([np.ones(len(pts)), np.full(len(pts), measured_accel(history)), (s - v0 * t) / t])


class ResidualCorrected:
    """`inner` (under its own name) with its along-path error on this scene learned online and taken out
    (see the module doc). A context without `agent_id` is predicted as by `inner`, neither scored nor learned from.

    Attributes:
        inner: the predictor corrected.
        prior: the ridge prior [windows].
        horizon: the longest look-ahead learned [frames].
        cap: the most windows one vehicle weighs in the fit per step.
    """

    def __init__(self, inner: Predictor, prior: float = RESIDUAL_PRIOR, horizon: int = 40,
                 cap: float = RESIDUAL_CAP) -> None:
        self.inner, self.name = inner, inner.name
        self.calib = AlongPathResidual(horizon, prior, cap)
        self._frame: int | None = None
        self._lanemap = None

    def fresh(self) -> ResidualCorrected:
        """The same correction of the same inner predictor, with no statistics yet (e.g. for another sensor's
        predictions of the same scene, whose errors are its own)."""
        return ResidualCorrected(self.inner, self.calib.prior, self.calib.horizon, self.calib.cap)

    def __getattr__(self, name: str):
        """The inner predictor's attributes (its network, weights, driver model) read through."""
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)

    def _begin(self, ctx: PredictContext) -> None:
        if self._frame is not None and (ctx.frame < self._frame or ctx.lanemap is not self._lanemap):
            self.calib.reset()
            self._frame = None
        if self._frame is None or ctx.frame > self._frame:
            self.calib.commit()
            self.calib.drop_stale(ctx.frame)
        self._frame, self._lanemap = ctx.frame, ctx.lanemap

    def predict_many(self, histories: list[np.ndarray], horizon: int, ctxs: list[PredictContext]) -> list[Prediction]:
        """The inner predictions of one frame, each moved along its path by the learned correction."""
        if not ctxs:
            return []
        t0 = time.perf_counter()
        self._begin(ctxs[0])
        hists = [np.asarray(h, dtype=float) for h in histories]
        for h, c in zip(hists, ctxs):
            if c.agent_id is not None:
                self.calib.score(c.agent_id, c.frame, h)
        coef = self.calib.coefficients(horizon)
        t1 = time.perf_counter()
        inner = self.inner.predict_many(hists, horizon, ctxs)
        t2 = time.perf_counter()
        out = []
        for h, c, p in zip(hists, ctxs, inner):
            if c.agent_id is None:
                out.append(p)
                continue
            x = regressors(h, p.points, c.dt)
            self.calib.add(c.agent_id, c.frame, h, p.points, x)
            out.append(self.correct(p, h, np.einsum("kd,kd->k", coef, x), c.lanemap))
        ms = ((t1 - t0) + (time.perf_counter() - t2)) * 1e3 / len(ctxs)  # this wrapper's share per vehicle
        return [replace(p, info={**p.info, "residual_ms": ms}) if c.agent_id is not None else p
                for p, c in zip(out, ctxs)]

    def predict(self, history: np.ndarray, horizon: int, ctx: PredictContext) -> Prediction:
        """`predict_many` of one vehicle."""
        return self.predict_many([history], horizon, [ctx])[0]

    @staticmethod
    def correct(p: Prediction, history: np.ndarray, back: np.ndarray, lanemap=None) -> Prediction:
        """`p` with its point forecast and each mode moved back along its own path by `back` [m] per step; with a
        map the point forecast is then kept on the drivable area without stepping back, as ours' own
        (`LaneMap.into_drivable`, `predictor.ours.no_reversal`: a point moved ahead past a path's end goes on
        straight)."""
        origin, heading = history[-1, :2], float(history[-1, 2])
        paths = p.points[None] if p.modes is None else np.concatenate([p.points[None], p.modes.points])
        moved = shift_along(origin, paths, back, heading)
        if lanemap is not None and np.any(back < 0):
            moved[0] = no_reversal(lanemap.into_drivable(moved[0]), history[-1])
        modes = None if p.modes is None else replace(p.modes, points=moved[1:])
        info = {**p.info, "residual_back_m": float(back[-1])}
        return replace(p, points=moved[0], modes=modes, info=info)


__all__ = ["N_REGRESSORS", "RESIDUAL_CAP", "RESIDUAL_PRIOR", "AlongPathResidual", "ResidualCorrected", "path_directions", "regressors", "shift_along"]
