"""Model-free baselines: constant velocity ("cv"), constant turn rate and velocity ("ctrv"), polynomial fit ("poly").

The polynomial fit is the paper's naive method, least-squares polynomial regression with an
acceleration regulator. Exactly: with t_i = -(n-1-i) dt (t = 0 at the latest frame) over the last
n = `fit_frames` positions p_i, and the curve anchored at the latest position p_0,

    p(t) = p_0 + c_1 t + c_2 t^2,
    (c_1, c_2) = argmin  sum_i ||p(t_i) - p_i||^2 + lam * n * ||c_2||^2     (ridge on the quadratic term),

then the regulator: the implied acceleration a = 2 c_2 is scaled down to |a| <= a_max, and when the
fitted motion decelerates to a stop (c_1 . (c_1 + a t) reaches 0 at t_stop within the horizon) the
prediction holds the stop point p(t_stop) from then on, so the car never reverses.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from predictor.base import Modes, PredictContext, Prediction, SequentialPredictMany, check_horizon, validate_history
from predictor.features import wrap_angle
from predictor.interpreter import trajectory_along
from sim.types import Policy


def _times(horizon: int, dt: float) -> np.ndarray:
    return dt * np.arange(1, horizon + 1)


@dataclass(frozen=True)
class ConstantVelocity(SequentialPredictMany):
    """Predictor "cv": the latest speed along the latest heading."""

    name: str = "cv"

    def predict(self, history: np.ndarray, horizon: int, ctx: PredictContext) -> Prediction:
        """Straight-line extrapolation of the latest pose at its speed."""
        h = validate_history(history, min_frames=1)
        t = _times(check_horizon(horizon), ctx.dt)
        x, y, yaw, v = h[-1]
        return Prediction(self.name, np.stack([x + v * t * np.cos(yaw), y + v * t * np.sin(yaw)], axis=1))


@dataclass(frozen=True)
class CTRV(SequentialPredictMany):
    """Predictor "ctrv": constant turn rate (mean over the last `rate_frames` steps) and the latest speed."""

    name: str = "ctrv"
    rate_frames: int = 5  # frames over which the yaw rate is averaged
    min_rate: float = 1e-4  # [rad/s] below this the straight-line limit is used

    def __post_init__(self) -> None:
        if self.rate_frames < 1:
            raise ValueError(f"CTRV.rate_frames = {self.rate_frames!r}; expected >= 1")

    def predict(self, history: np.ndarray, horizon: int, ctx: PredictContext) -> Prediction:
        """Arc of the constant-turn-rate, constant-speed model from the latest pose."""
        h = validate_history(history)
        t = _times(check_horizon(horizon), ctx.dt)
        n = min(self.rate_frames, len(h) - 1)
        w = float(np.sum(wrap_angle(np.diff(h[-n - 1 :, 2])))) / (n * ctx.dt)
        x, y, yaw, v = h[-1]
        if abs(w) < self.min_rate:
            pts = np.stack([x + v * t * np.cos(yaw), y + v * t * np.sin(yaw)], axis=1)
        else:
            th = yaw + w * t
            pts = np.stack([x + v / w * (np.sin(th) - np.sin(yaw)), y - v / w * (np.cos(th) - np.cos(yaw))], axis=1)
        return Prediction(self.name, pts, info={"yaw_rate": w, "speed": float(v)})


@dataclass(frozen=True)
class PolyFit(SequentialPredictMany):
    """Predictor "poly": anchored quadratic least-squares fit with a ridge term and an acceleration regulator."""

    name: str = "poly"
    fit_frames: int = 20  # frames of history fitted (2 s)
    ridge: float = 0.01  # [s^4] lam, penalty on the quadratic coefficient (larger values bias c_1 to the window mean)
    a_max: float = 3.0  # [m/s^2] comfort limit of the implied acceleration

    def __post_init__(self) -> None:
        if self.fit_frames < 3:
            raise ValueError(f"PolyFit.fit_frames = {self.fit_frames!r}; expected >= 3")
        if self.ridge < 0 or self.a_max <= 0:
            raise ValueError(f"PolyFit ridge = {self.ridge!r}, a_max = {self.a_max!r}; expected ridge >= 0, a_max > 0")

    def coefficients(self, history: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p_0, c_1, c_2) of the fit (module docstring), after the acceleration limit."""
        h = validate_history(history, min_frames=3)[-self.fit_frames :]
        n = len(h)
        t = dt * (np.arange(n) - (n - 1))
        p0 = h[-1, :2]
        a_mat = np.stack([t, t**2], axis=1)
        lhs = a_mat.T @ a_mat + np.diag([0.0, self.ridge * n])
        c = np.linalg.solve(lhs, a_mat.T @ (h[:, :2] - p0))
        c1, c2 = c[0], c[1]
        acc = np.linalg.norm(2 * c2)
        if acc > self.a_max:
            c2 = c2 * (self.a_max / acc)
        return p0, c1, c2

    def predict(self, history: np.ndarray, horizon: int, ctx: PredictContext) -> Prediction:
        """Extrapolate the regulated fit; hold the stop point if the fit decelerates to rest."""
        p0, c1, c2 = self.coefficients(history, ctx.dt)
        t = _times(check_horizon(horizon), ctx.dt)
        along = float(c1 @ c2)
        t_stop = -float(c1 @ c1) / (2 * along) if along < 0 else np.inf
        tc = np.minimum(t, t_stop)
        pts = p0 + tc[:, None] * c1 + (tc**2)[:, None] * c2
        return Prediction(self.name, pts, info={"velocity": c1.tolist(), "accel": (2 * c2).tolist(),
                                                "t_stop": float(t_stop)})


LANE_POLICIES = (Policy.FORWARD, Policy.TURN_LEFT, Policy.TURN_RIGHT, Policy.LANE_CHANGE_LEFT,
                 Policy.LANE_CHANGE_RIGHT)  # the lane sequences of lane_cv's modes (YIELD follows FORWARD's lanes)


@dataclass(frozen=True)
class LaneCV(SequentialPredictMany):
    """Predictor "lane_cv": the latest speed along the current lane's centre line and its straight successors.

    The map-aware constant-velocity baseline: the FORWARD reference of the lane map (the lateral offset
    from the centre line blended out as in the interpreter), at constant speed; without a map, "cv".
    Its modes (`Prediction.modes`) are the same constant speed along every reachable lane sequence (the
    reference line of each feasible policy of LANE_POLICIES: straight on, the next turns, the lane changes),
    weighted uniformly or, with `weighting = "curvature"`, by exp(-|heading change along the mode| /
    `turn_scale`) (a straight path more likely than a turn), renormalised.
    """

    name: str = "lane_cv"
    weighting: str = "curvature"  # "uniform" or "curvature"
    turn_scale: float = 1.0  # [rad] heading change that divides a mode's weight by e (not fitted)

    def __post_init__(self) -> None:
        if self.weighting not in ("uniform", "curvature"):
            raise ValueError(f"LaneCV.weighting = {self.weighting!r}; expected 'uniform' or 'curvature'")
        if not self.turn_scale > 0:
            raise ValueError(f"LaneCV.turn_scale = {self.turn_scale!r}; expected > 0 [rad]")

    def predict(self, history: np.ndarray, horizon: int, ctx: PredictContext) -> Prediction:
        """Constant speed along the lane (the point forecast) and along every reachable lane sequence (the modes)."""
        h = validate_history(history, min_frames=1)
        n = check_horizon(horizon)
        x, y, yaw, v = h[-1]
        v = max(float(v), 0.0)
        refs = {}
        if ctx.lanemap is not None:
            length = max(20.0, v * n * ctx.dt + 15.0)
            feasible = set(ctx.lanemap.feasible_policies(x, y, yaw))
            for q in LANE_POLICIES:
                ref = ctx.lanemap.reference_line(x, y, yaw, q, length, speed=v) if q in feasible else None
                if ref is not None and len(ref.points) >= 2:
                    refs[q] = ref
        if Policy.FORWARD not in refs:
            return replace(ConstantVelocity().predict(h, n, ctx), method=self.name)
        paths = {q: trajectory_along(r, h[-1, :3], np.full(n, v), v, ctx.dt)[0] for q, r in refs.items()}
        w = np.array([self._weight(pts, yaw) for pts in paths.values()])
        modes = Modes(np.stack(list(paths.values())), w / w.sum(), labels=tuple(q.name for q in paths))
        return Prediction(self.name, paths[Policy.FORWARD], modes=modes)

    def _weight(self, pts: np.ndarray, yaw0: float) -> float:
        if self.weighting == "uniform" or len(pts) < 2:
            return 1.0
        d = np.diff(pts, axis=0)
        moving = np.hypot(d[:, 0], d[:, 1]) > 1e-6
        if not moving.any():
            return 1.0
        heading = np.arctan2(d[moving, 1], d[moving, 0])
        turn = float(np.max(np.abs(wrap_angle(heading - yaw0))))
        return float(np.exp(-turn / self.turn_scale))


BASELINES = {"cv": ConstantVelocity, "ctrv": CTRV, "poly": PolyFit, "lane_cv": LaneCV}
