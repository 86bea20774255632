"""Prediction-accuracy and runtime metrics: errors against look-ahead, ADE/FDE, miss rate, improvement, timings.

Conventions (all pure functions on arrays, no I/O):

* A batch of N predictions of H steps is `pred`, `true` of shape (N, H, 2) [m]; step k (1-based) is the
  position at look-ahead t_k = k * dt.
* The displacement error of prediction i at step k is e_ik = ||pred_ik - true_ik|| [m].
* RMSE at look-ahead t_k (the paper's metric, Sec. VII-A, and the summary tables) is
  sqrt(mean_i e_ik^2) over the N predictions; its spread is the standard deviation of e_ik over i.
* The instantaneous average prediction error of one prediction (the paper's Fig. 5 bottom row) is the
  mean of e_ik over its horizon.
* The end-frame improvement of ours over the best baseline is 100 * (1 - RMSE_ours(T) / min_b RMSE_b(T)) %.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass

import numpy as np

from sim.types import FRAME_DT

BASELINES: tuple[str, ...] = ("poly", "rnn", "cv", "ctrv", "lane_cv")


def _check_pair(pred: np.ndarray, true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(pred, dtype=np.float64)
    t = np.asarray(true, dtype=np.float64)
    if p.ndim == 2:
        p = p[None]
    if t.ndim == 2:
        t = t[None]
    if p.ndim != 3 or p.shape[2] != 2:
        raise ValueError(f"pred has shape {np.shape(pred)}; expected (N, H, 2) or (H, 2)")
    if p.shape != t.shape:
        raise ValueError(f"pred shape {p.shape} != true shape {t.shape}; expected equal (N, H, 2)")
    return p, t


def displacement_errors(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """Euclidean error per prediction and step.

    Args:
        pred: (N, H, 2) or (H, 2) [m] predicted positions.
        true: same shape [m], the positions that actually followed.

    Returns:
        (N, H) [m] errors e_ik.
    """
    p, t = _check_pair(pred, true)
    return np.linalg.norm(p - t, axis=2)


def _as_errors(errors: np.ndarray) -> np.ndarray:
    e = np.asarray(errors, dtype=np.float64)
    if e.ndim != 2 or e.shape[0] == 0:
        raise ValueError(f"errors has shape {e.shape}; expected (N, H) with N >= 1")
    return e


@dataclass(frozen=True)
class LookaheadStats:
    """Error statistics per look-ahead step over a set of predictions.

    Attributes:
        t_ahead: (H,) [s] look-ahead times dt .. H*dt.
        rmse: (H,) [m] sqrt(mean_i e_ik^2).
        mean: (H,) [m] mean_i e_ik.
        std: (H,) [m] standard deviation of e_ik over predictions (the spread).
        count: number of predictions N.
    """

    t_ahead: np.ndarray  # (H,) [s]
    rmse: np.ndarray  # (H,) [m]
    mean: np.ndarray  # (H,) [m]
    std: np.ndarray  # (H,) [m]
    count: int

    def at(self, t: float) -> float:
        """RMSE [m] at look-ahead `t` [s] (the nearest step); ValueError if `t` is outside the horizon."""
        k = int(round(t / (self.t_ahead[0]))) - 1
        if not 0 <= k < len(self.t_ahead):
            raise ValueError(f"t = {t!r} s outside the horizon {self.t_ahead[0]:.1f}..{self.t_ahead[-1]:.1f} s")
        return float(self.rmse[k])


def lookahead_stats(errors: np.ndarray, dt: float = FRAME_DT) -> LookaheadStats:
    """RMSE, mean and spread of the error against look-ahead time.

    Args:
        errors: (N, H) [m] displacement errors (see `displacement_errors`).
        dt: step period [s].

    Returns:
        The per-step statistics.
    """
    e = _as_errors(errors)
    h = e.shape[1]
    return LookaheadStats(
        t_ahead=dt * np.arange(1, h + 1),
        rmse=np.sqrt(np.mean(e**2, axis=0)),
        mean=e.mean(axis=0),
        std=e.std(axis=0),
        count=int(e.shape[0]),
    )


def ade(errors: np.ndarray) -> float:
    """Average displacement error [m]: mean of e_ik over predictions and steps."""
    return float(_as_errors(errors).mean())


def fde(errors: np.ndarray) -> float:
    """Final displacement error [m]: mean over predictions of the last step's error."""
    return float(_as_errors(errors)[:, -1].mean())


def miss_rate(errors: np.ndarray, threshold: float = 2.0) -> float:
    """Fraction of predictions whose final-step error exceeds `threshold` [m]."""
    if not threshold > 0:
        raise ValueError(f"threshold = {threshold!r}; expected a positive distance [m]")
    return float(np.mean(_as_errors(errors)[:, -1] > threshold))


def instantaneous_error(errors: np.ndarray) -> np.ndarray:
    """Instantaneous average prediction error [m] per prediction: the mean of e_ik over its horizon, (N,)."""
    return _as_errors(errors).mean(axis=1)


def end_frame_improvement(
    end_rmse: Mapping[str, float], ours: str = "ours", baselines: tuple[str, ...] = BASELINES
) -> tuple[float, str]:
    """Improvement [%] of `ours` over the best baseline at the end frame.

    Args:
        end_rmse: RMSE [m] at the last look-ahead step per method name.
        ours: the method compared.
        baselines: candidate baselines; those absent from `end_rmse` are skipped.

    Returns:
        (100 * (1 - ours / best), best baseline's name). Negative when ours is worse.

    Raises:
        ValueError: when `ours` or every baseline is missing, or the best baseline's RMSE is not positive.
    """
    if ours not in end_rmse:
        raise ValueError(f"method {ours!r} not in {sorted(end_rmse)}")
    present = [b for b in baselines if b in end_rmse]
    if not present:
        raise ValueError(f"no baseline of {baselines} in {sorted(end_rmse)}")
    best = min(present, key=lambda b: end_rmse[b])
    if not end_rmse[best] > 0:
        raise ValueError(f"best baseline {best!r} has RMSE {end_rmse[best]!r}; expected > 0")
    return 100.0 * (1.0 - end_rmse[ours] / end_rmse[best]), best


@dataclass(frozen=True)
class RuntimeStats:
    """Summary of a series of timings, as in the paper's Table I.

    Attributes:
        count: number of samples.
        avg: mean [ms].
        std: standard deviation [ms].
        max: maximum [ms].
        median: median [ms].
    """

    count: int
    avg: float  # [ms]
    std: float  # [ms]
    max: float  # [ms]
    median: float  # [ms]


def runtime_stats(samples_ms: np.ndarray) -> RuntimeStats:
    """Avg, std, max and median of timings [ms]; ValueError on an empty or non-finite series."""
    s = np.asarray(samples_ms, dtype=np.float64).ravel()
    if s.size == 0:
        raise ValueError("samples_ms is empty; expected at least one timing")
    if not np.isfinite(s).all():
        raise ValueError("samples_ms holds NaN/inf; expected finite timings [ms]")
    return RuntimeStats(int(s.size), float(s.mean()), float(s.std()), float(s.max()), float(np.median(s)))


def runtime_summary(episodes: list, names: tuple[str, ...]) -> dict | None:
    """Per-stage `runtime_stats` over every timing row of every episode, and "steady" without each episode's
    first row (which builds the map's static layer); None without any row.

    Args:
        episodes: per episode, rows of len(names) stage timings [ms].
        names: the stage names, in row order.
    """
    timings = np.array([t for ep in episodes for t in ep]).reshape(-1, len(names))
    steady = np.array([t for ep in episodes for t in ep[1:]]).reshape(-1, len(names))
    if not len(timings):
        return None
    out = {"count": int(len(timings)),
           "stages": {k: asdict(runtime_stats(timings[:, i])) for i, k in enumerate(names)}}
    if len(steady):
        out["steady"] = {"count": int(len(steady)),
                         "stages": {k: asdict(runtime_stats(steady[:, i])) for i, k in enumerate(names)}}
    return out


def event_window(frames: np.ndarray, event_frame: int, half_width_s: float = 2.0, dt: float = FRAME_DT) -> np.ndarray:
    """Boolean mask of `frames` within +-`half_width_s` of `event_frame` (the paper's ~4 s region of interest)."""
    f = np.asarray(frames)
    return np.abs(f - event_frame) * dt <= half_width_s + 1e-9
