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
* Multimodal forecasts (Argoverse 2 / Waymo Open Motion conventions): prediction i has modes j with
  probabilities p_ij; at k only its k most probable modes count, their probabilities renormalised over them.
  minADE_k = mean_i min_j mean_t e_ijt, minFDE_k = mean_i min_j e_ijT, miss rate at k = share of i with
  min_j e_ijT > 2 m, Brier-minFDE_k = mean_i (e_ij*T + (1 - p_ij*)^2) with j* the minFDE mode, and the NLL
  of the true end point under the mixture of the modes' Gaussians at T (where a covariance is given)
  -mean_i log sum_j p_ij N(y_iT; mu_ijT, S_ijT) [nats, positions in m].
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


MODE_KS: tuple[int, ...] = (1, 3, 6)  # the k of the multimodal metrics


def gaussian_log_pdf(diff: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """log N(diff; 0, cov) of 2-D offsets: diff (..., 2) [m], cov (..., 2, 2) [m^2]; returns (...,) [nats]."""
    d = np.asarray(diff, dtype=np.float64)
    c = np.asarray(cov, dtype=np.float64)
    a, b, dd = c[..., 0, 0], 0.5 * (c[..., 0, 1] + c[..., 1, 0]), c[..., 1, 1]
    det = a * dd - b * b
    if (det <= 0).any() or (a <= 0).any():
        raise ValueError("cov holds a matrix that is not positive definite; expected covariances [m^2]")
    maha = (dd * d[..., 0] ** 2 - 2 * b * d[..., 0] * d[..., 1] + a * d[..., 1] ** 2) / det
    return -0.5 * maha - 0.5 * np.log(det) - np.log(2 * np.pi)


def multimodal_scores(errors: np.ndarray, probs: np.ndarray, k: int, threshold: float = 2.0,
                      end_log_lik: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Per-prediction multimodal scores at `k` (module docstring).

    Args:
        errors: (N, K, H) [m] error of mode j at step t; a mode a prediction does not have is NaN throughout.
        probs: (N, K) the modes' probabilities (each row's present modes summing to 1).
        k: how many of the most probable modes count (ties: the earlier mode first).
        threshold: [m] the miss distance.
        end_log_lik: optional (N, K) log N(y_T; mu_jT, S_jT) [nats] of each mode's end point Gaussian.

    Returns:
        {"min_ade", "min_fde", "miss", "brier_min_fde"} (N,) arrays, and "nll" (N,) [nats] with `end_log_lik`.
    """
    e = np.asarray(errors, dtype=np.float64)
    p = np.asarray(probs, dtype=np.float64)
    if e.ndim != 3 or e.shape[0] == 0 or p.shape != e.shape[:2]:
        raise ValueError(f"errors {e.shape}, probs {p.shape}; expected (N, K, H) and (N, K) with N >= 1")
    if isinstance(k, bool) or int(k) != k or k < 1:
        raise ValueError(f"k = {k!r}; expected a positive integer")
    if not threshold > 0:
        raise ValueError(f"threshold = {threshold!r}; expected a positive distance [m]")
    present = ~np.isnan(e).all(axis=2)
    if not present.any(axis=1).all():
        raise ValueError("a prediction has no mode; expected at least one per row")
    order = np.argsort(np.where(present, -np.nan_to_num(p), np.inf), axis=1, kind="stable")[:, : int(k)]
    rows = np.arange(len(e))[:, None]
    sel_p = np.where(present[rows, order], p[rows, order], 0.0)
    tot = sel_p.sum(axis=1, keepdims=True)
    n_sel = np.maximum(present[rows, order].sum(axis=1, keepdims=True), 1)
    sel_p = np.where(tot > 0, sel_p / np.where(tot > 0, tot, 1.0), present[rows, order] / n_sel)
    sel_e = e[rows, order]  # (N, k', H)
    ade_j = np.where(present[rows, order], np.nan_to_num(sel_e).mean(axis=2), np.inf)
    fde_j = np.where(present[rows, order], sel_e[:, :, -1], np.inf)
    best = np.argmin(fde_j, axis=1)
    min_fde = fde_j[np.arange(len(e)), best]
    out = {"min_ade": ade_j.min(axis=1), "min_fde": min_fde, "miss": (min_fde > threshold).astype(float),
           "brier_min_fde": min_fde + (1.0 - sel_p[np.arange(len(e)), best]) ** 2}
    if end_log_lik is not None:
        ll = np.asarray(end_log_lik, dtype=np.float64)[rows, order]
        with np.errstate(divide="ignore"):
            terms = np.where(present[rows, order] & (sel_p > 0), np.log(sel_p) + np.nan_to_num(ll, nan=-np.inf),
                             -np.inf)
        m = terms.max(axis=1, keepdims=True)
        out["nll"] = -(m[:, 0] + np.log(np.exp(terms - m).sum(axis=1)))
    return out


def multimodal_summary(scores: list[dict[str, np.ndarray]]) -> dict[str, float]:
    """Means of `multimodal_scores` outputs (one per batch, pooled over all predictions): min_ade, min_fde,
    miss_rate, brier_min_fde, and nll where every batch has it; {} without a prediction."""
    if not scores or sum(len(s["min_fde"]) for s in scores) == 0:
        return {}
    cat = {key: np.concatenate([s[key] for s in scores]) for key in ("min_ade", "min_fde", "miss", "brier_min_fde")}
    out = {"min_ade": float(cat["min_ade"].mean()), "min_fde": float(cat["min_fde"].mean()),
           "miss_rate": float(cat["miss"].mean()), "brier_min_fde": float(cat["brier_min_fde"].mean())}
    if all("nll" in s for s in scores):
        nll = np.concatenate([s["nll"] for s in scores])
        out["nll"] = float(nll.mean()) if np.isfinite(nll).all() else float("inf")
    return out
