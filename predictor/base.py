"""The shared predictor interface: the prediction record, the per-frame context and the Predictor protocol."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from sim.types import FRAME_DT, Policy

if TYPE_CHECKING:
    from sim.lanemap import LaneMap

N_POLICIES = len(Policy)


def validate_history(history: np.ndarray, min_frames: int = 2) -> np.ndarray:
    """Check an observed history and return it as a float64 (T_obs, 4) array.

    Args:
        history: (T_obs, 4) rows (x [m], y [m], yaw [rad], v [m/s]) at 0.1 s, oldest first, world frame.
        min_frames: the fewest rows accepted.

    Returns:
        The history as a contiguous float64 array.

    Raises:
        ValueError: on a wrong shape, too few rows, or a NaN/inf entry (naming the row and column).
    """
    arr = np.asarray(history, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise ValueError(f"history has shape {arr.shape}; expected (T_obs, 4) rows (x, y, yaw, v)")
    if arr.shape[0] < min_frames:
        raise ValueError(f"history has {arr.shape[0]} rows; expected at least {min_frames}")
    bad = ~np.isfinite(arr)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        col = ("x", "y", "yaw", "v")[c]
        raise ValueError(f"history[{r}, {c}] ({col}) = {arr[r, c]!r}; expected finite values (NaN/inf rejected)")
    return np.ascontiguousarray(arr)


@dataclass(frozen=True)
class Tracks:
    """Other agents' predicted tracks stacked once for all of a vehicle's references and modes (`stack_tracks`).

    Attributes:
        ids: the K vehicle ids, ascending.
        points: (K, n, 2) [m] row k at t + (k+1) h; a track shorter than n holds its last point.
    """

    ids: tuple
    points: np.ndarray


def stack_tracks(tracks: dict[int, np.ndarray], n: int, min_rows: int = 2) -> Tracks:
    """The finite (>= min_rows, 2) tracks of {id: track} in id order, cut or held to n rows; the others are left out."""
    order = sorted(tracks)
    vals = [tracks[aid] for aid in order]
    shapes = {v.shape if isinstance(v, np.ndarray) and v.dtype == np.float64 else None for v in vals}
    if len(shapes) == 1 and (shape := shapes.pop()) is not None and len(shape) == 2 and shape[1] == 2 \
            and shape[0] >= max(min_rows, 1):  # the usual case, tracks of one length: stacked in one call
        arr = np.stack(vals)
        ok = np.isfinite(arr).all(axis=(1, 2))
        arr = arr[ok, :n] if shape[0] >= n else np.concatenate([arr[ok], np.repeat(arr[ok, -1:], n - shape[0], 1)], 1)
        return Tracks(tuple(aid for aid, keep in zip(order, ok) if keep), arr)
    ids, rows = [], []
    for aid in order:
        tr = np.asarray(tracks[aid], dtype=float)
        if tr.ndim != 2 or tr.shape[1] != 2 or len(tr) < max(min_rows, 1) or not np.isfinite(tr).all():
            continue
        ids.append(aid)
        rows.append(tr[:n] if len(tr) >= n else np.concatenate([tr, np.repeat(tr[-1:], n - len(tr), 0)]))
    return Tracks(tuple(ids), np.stack(rows) if rows else np.zeros((0, n, 2)))


@dataclass(frozen=True)
class Modes:
    """K alternative future trajectories of one vehicle with their probabilities (a multimodal forecast).

    Attributes:
        points: (K, H, 2) [m] world frame, at t+0.1 .. t+H*0.1, mode k = points[k].
        probs: (K,) probabilities, non-negative, summing to 1 (within 1e-6; stored renormalised exactly).
        cov: optional (K, H, 2, 2) [m^2] per-step position covariance of each mode, or None.
        labels: optional names of the modes (e.g. the policy of each), empty or K strings.
    """

    points: np.ndarray  # (K, H, 2) [m]
    probs: np.ndarray  # (K,)
    cov: np.ndarray | None = None  # (K, H, 2, 2) [m^2]
    labels: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, dtype=np.float64)
        if pts.ndim != 3 or pts.shape[0] < 1 or pts.shape[2] != 2 or not np.isfinite(pts).all():
            raise ValueError(f"Modes.points has shape {pts.shape}; expected finite (K, H, 2) with K >= 1")
        probs = np.asarray(self.probs, dtype=np.float64).ravel()
        if probs.shape != (pts.shape[0],) or not np.isfinite(probs).all() or (probs < 0).any() \
                or abs(probs.sum() - 1.0) > 1e-6:
            raise ValueError(f"Modes.probs = {probs.tolist()}; expected {pts.shape[0]} non-negative values summing to 1")
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "probs", probs / probs.sum())
        if self.cov is not None:
            cov = np.asarray(self.cov, dtype=np.float64)
            if cov.shape != pts.shape + (2,) or not np.isfinite(cov).all() \
                    or (cov[..., 0, 0] <= 0).any() or (cov[..., 1, 1] <= 0).any():
                raise ValueError(f"Modes.cov has shape {cov.shape}; expected finite {pts.shape + (2,)} covariances "
                                 "with positive variances [m^2]")
            object.__setattr__(self, "cov", cov)
        if self.labels and len(self.labels) != pts.shape[0]:
            raise ValueError(f"Modes.labels has {len(self.labels)} names; expected none or {pts.shape[0]}")
        object.__setattr__(self, "labels", tuple(str(x) for x in self.labels))

    def __len__(self) -> int:
        return int(self.points.shape[0])

    def top(self, k: int) -> Modes:
        """The `k` most probable modes (ties: the earlier first), probabilities renormalised over them."""
        if isinstance(k, bool) or int(k) != k or k < 1:
            raise ValueError(f"Modes.top k = {k!r}; expected a positive integer")
        order = np.argsort(-self.probs, kind="stable")[: int(k)]
        p = self.probs[order]
        p = p / p.sum() if p.sum() > 0 else np.full(len(order), 1.0 / len(order))
        return Modes(self.points[order], p, None if self.cov is None else self.cov[order],
                     tuple(self.labels[i] for i in order) if self.labels else ())


@dataclass(frozen=True)
class Prediction:
    """One predicted future trajectory of one vehicle.

    Attributes:
        method: the predictor's name ("ours", "poly", "rnn", "cv", "ctrv", ...).
        points: (H, 2) [m] world frame, at t+0.1 .. t+H*0.1.
        policy: the chosen high-level policy, or None for policy-free methods.
        policy_probs: (6,) probabilities indexed by Policy, or None.
        info: free-form diagnostics (costs, iterations, status, ...).
        modes: the multimodal forecast (K trajectories of the same horizon, with probabilities), or None for a
            single-trajectory method; `points` stays the point forecast the top-1 tables score.
    """

    method: str
    points: np.ndarray  # (H, 2) [m], world frame
    policy: Policy | None = None
    policy_probs: np.ndarray | None = None  # (6,)
    info: dict = field(default_factory=dict)
    modes: Modes | None = None

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise ValueError(f"Prediction.points has shape {pts.shape}; expected (H, 2)")
        object.__setattr__(self, "points", pts)
        if self.modes is not None and (not isinstance(self.modes, Modes) or self.modes.points.shape[1] != len(pts)):
            raise ValueError(f"Prediction.modes = {type(self.modes).__name__}; expected Modes of horizon {len(pts)}")
        if self.policy_probs is not None:
            probs = np.asarray(self.policy_probs, dtype=np.float64)
            if probs.shape != (N_POLICIES,):
                raise ValueError(f"Prediction.policy_probs has shape {probs.shape}; expected ({N_POLICIES},)")
            object.__setattr__(self, "policy_probs", probs)
        if self.policy is not None and not isinstance(self.policy, Policy):
            raise ValueError(f"Prediction.policy = {self.policy!r}; expected a Policy or None")


@dataclass(frozen=True)
class PredictContext:
    """What a predictor may know at one frame besides the vehicle's own history.

    Attributes:
        lanemap: the road map, or None where none is known.
        frame: the snapshot frame index.
        light_phases: LightPhase per TrafficLight.light_id.
        obstacles: static obstacle footprints, each a (4, 2) [m] world polygon.
        others: other agents' previous-round predictions {agent_id: (H, 2) [m] world}.
        others_pos: other agents' current positions {agent_id: (2,) [m] world}.
        pedestrians: detected pedestrians' predicted positions {id: (H + 1, 2) [m] world}, row 0 now.
        dt: the frame period [s].
        light_ages: [s] per light id, how long its current stop phase (AMBER, then RED) has been observed; inf
            where its start was not seen (empty: unknown).
        pedestrian_ages: [s] per pedestrian id, how long its predicted walk has reached the road (missing: unknown).
        agent_id: the predicted vehicle's id (its track id), None where unknown (an online residual correction,
            `predictor.residual`, learns only from identified vehicles).
    """

    lanemap: LaneMap | None = None
    frame: int = 0
    light_phases: tuple = ()
    obstacles: tuple = ()
    others: dict = field(default_factory=dict)
    others_pos: dict = field(default_factory=dict)
    pedestrians: dict = field(default_factory=dict)
    dt: float = FRAME_DT  # [s]
    light_ages: tuple = ()
    pedestrian_ages: dict = field(default_factory=dict)
    agent_id: int | None = None

    def __post_init__(self) -> None:
        if not self.dt > 0:
            raise ValueError(f"PredictContext.dt = {self.dt!r}; expected a positive period [s]")
        for i, poly in enumerate(self.obstacles):
            if np.shape(poly) != (4, 2):
                raise ValueError(f"PredictContext.obstacles[{i}] has shape {np.shape(poly)}; expected (4, 2)")


@runtime_checkable
class Predictor(Protocol):
    """A trajectory predictor: observed history in, world-frame future points out.

    `predict_many` predicts the vehicles of one frame together (`ctxs[i]` belongs to `histories[i]`);
    a method without a batched path inherits `SequentialPredictMany`'s one-by-one loop.
    """

    name: str

    def predict(self, history: np.ndarray, horizon: int, ctx: PredictContext) -> Prediction:
        """Predict `horizon` future points (t+dt .. t+horizon*dt) from a (T_obs, 4) world-frame history."""
        ...

    def predict_many(self, histories: list[np.ndarray], horizon: int, ctxs: list[PredictContext]) -> list[Prediction]:
        """`predict` of every (history, context) pair of one frame, in order."""
        ...


class SequentialPredictMany:
    """Mixin: the `Predictor.predict_many` of a method that predicts one vehicle at a time."""

    def predict_many(self, histories: list[np.ndarray], horizon: int, ctxs: list[PredictContext]) -> list[Prediction]:
        """`self.predict` of each (history, context) pair, in order."""
        return [self.predict(h, horizon, c) for h, c in zip(histories, ctxs)]


def check_horizon(horizon: int) -> int:
    """Return `horizon` as an int, raising ValueError unless it is a positive integer."""
    if isinstance(horizon, bool) or int(horizon) != horizon or horizon < 1:
        raise ValueError(f"horizon = {horizon!r}; expected a positive integer number of frames")
    return int(horizon)
