"""Ours' multimodal forecast: its optimized policy modes and their longitudinal variants, the K most probable.

The point forecast of "ours" is the probability-weighted mean of its likely policy modes (`predictor.ours`);
`Prediction.modes` holds those modes themselves and, for each, variants that drive the same optimized path
with another speed profile: s'(t) = s(t) + a t^2 / 2 for each acceleration offset a of `ModeSpec.accels`
(monotone, never backwards; beyond the path's end it continues straight along the last step). The timing
along a path is the larger part of the error at 4 s (braking or not, the leader's pace), which one
speed profile per policy cannot cover. A variant of mode i gets probability p_i * share / len(accels), the
mode itself p_i * (1 - share); the `k` most probable are kept, renormalised. Each mode carries an isotropic
per-step position covariance sigma(t)^2 I, sigma(t) = sigma0 + sigma_rate * t (so the end point NLL is defined).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from predictor.base import Modes


@dataclass(frozen=True)
class ModeSpec:
    """How ours' multimodal forecast is formed (the defaults chosen on training towns 3000-3025, 620 predictions,
    by minFDE_6, Brier-minFDE_6 and the end point NLL; never on evaluation scenes).

    Attributes:
        k: the most modes of `Prediction.modes`.
        accels: [m/s^2] acceleration offsets of the longitudinal variants of each policy mode.
        share: probability share of a policy mode given to its variants (split evenly between them).
        sigma0, sigma_rate: the modes' isotropic position standard deviation sigma(t) = sigma0 + sigma_rate t.
    """

    k: int = 6
    accels: tuple[float, ...] = (-1.0, -0.4, 0.4, 0.9)  # [m/s^2]
    share: float = 0.5
    sigma0: float = 0.5  # [m] position standard deviation of a mode at t = 0
    sigma_rate: float = 0.6  # [m/s] its growth per second of look-ahead

    def __post_init__(self) -> None:
        if not (self.sigma0 > 0 and self.sigma_rate >= 0):
            raise ValueError(f"ModeSpec sigma0 = {self.sigma0!r}, sigma_rate = {self.sigma_rate!r}; expected > 0, >= 0 [m]")
        if isinstance(self.k, bool) or int(self.k) != self.k or not 1 <= self.k <= 16:
            raise ValueError(f"ModeSpec.k = {self.k!r}; expected an integer in 1..16")
        if not all(math.isfinite(a) and abs(a) <= 10.0 for a in self.accels):
            raise ValueError(f"ModeSpec.accels = {self.accels!r}; expected accelerations within +-10 m/s^2")
        if not 0.0 <= self.share < 1.0:
            raise ValueError(f"ModeSpec.share = {self.share!r}; expected a share in [0, 1)")


def speed_variant(points: np.ndarray, state: np.ndarray, accel: float, h: float) -> np.ndarray:
    """The path of `points` (H, 2) [m] from `state` (x, y, yaw, ...) driven with s'(t) = s(t) + accel t^2 / 2.

    Returns:
        (H, 2) [m] positions at t = h .. H h along the same path (continued straight beyond its end, along
        the current heading for a path that does not move).
    """
    pts = np.asarray(points, dtype=np.float64)
    x0 = np.asarray(state[:2], dtype=np.float64)
    path = np.concatenate([x0[None], pts])
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = h * np.arange(1, len(pts) + 1)
    s_new = np.maximum.accumulate(np.maximum(s[1:] + 0.5 * accel * t * t, 0.0))
    moving = np.nonzero(seg > 1e-6)[0]
    if not len(moving):
        u = np.array([math.cos(state[2]), math.sin(state[2])])
        return x0 + s_new[:, None] * u
    keep = np.concatenate([[0], moving + 1])  # strictly increasing arc lengths for the interpolation
    sk, pk = s[keep], path[keep]
    out = np.stack([np.interp(s_new, sk, pk[:, 0]), np.interp(s_new, sk, pk[:, 1])], axis=1)
    beyond = s_new > sk[-1]
    if beyond.any():
        u = (pk[-1] - pk[-2]) / max(np.linalg.norm(pk[-1] - pk[-2]), 1e-9)
        out[beyond] = pk[-1] + (s_new[beyond] - sk[-1])[:, None] * u
    return out


def multimodal_set(trajs: list[np.ndarray], weights: np.ndarray, labels: tuple[str, ...], state: np.ndarray,
                   h: float, spec: ModeSpec = ModeSpec()) -> Modes:
    """The `spec.k` most probable of the policy modes `trajs` (each (H, 2) [m], probability `weights`) and their
    longitudinal variants (module docstring), renormalised; mode labels "<policy>" and "<policy> a=<accel>"."""
    w = np.asarray(weights, dtype=np.float64)
    share = spec.share if spec.accels else 0.0
    # candidates (weight, trajectory index, acceleration or None, label); a variant is computed only when kept
    cand = [(float(wi) * (1.0 - share), j, None, q) for j, (wi, q) in enumerate(zip(w, labels))]
    for j, (wi, q) in enumerate(zip(w, labels)):
        cand += [(float(wi) * share / len(spec.accels), j, a, f"{q} a={a:+.1f}") for a in spec.accels]
    order = sorted(range(len(cand)), key=lambda i: -cand[i][0])[: spec.k]  # stable: policy modes win ties
    p = np.array([cand[i][0] for i in order])
    p = p / p.sum() if p.sum() > 0 else np.full(len(order), 1.0 / len(order))
    pts = np.stack([np.asarray(trajs[j], dtype=np.float64) if a is None else speed_variant(trajs[j], state, a, h)
                    for _, j, a, _ in (cand[i] for i in order)])
    sigma = spec.sigma0 + spec.sigma_rate * h * np.arange(1, pts.shape[1] + 1)
    cov = np.broadcast_to((sigma**2)[None, :, None, None] * np.eye(2), pts.shape + (2,))
    return Modes(pts, p, cov=cov, labels=tuple(cand[i][3] for i in order))
