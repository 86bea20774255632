"""Scoring camera perception against the ground truth: matching, recall, precision, pose errors, id switches.

Pure functions on plain arrays. A frame's ground-truth cars and the perceived objects (detections or
tracks, rear-axle poses) are matched one to one by `scipy.optimize.linear_sum_assignment` on their
distance, within a gate. A car counts for the recall when it is within range and at least
`min_visible` of its silhouette is seen: `visible_fraction` compares its segmentation pixels with the
area of its unoccluded silhouette (the union of the projected chassis and cabin boxes, unclipped by the
image border, so a truncated car counts its hidden part as hidden).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment
from shapely.geometry import MultiPoint

from sim.geometry import wrap_angle

# The simulator's car body (sim.car.CarParams and car_spec): rear-axle frame, z up from the ground.
_BODY_BOXES = (  # (x_lo, x_hi, half width, z_lo, z_hi) [m]
    (-0.9, 3.6, 0.9, 0.0, 0.925),  # chassis, with the wheels below it
    (-0.45, 2.25, 0.81, 0.925, 1.45),  # cabin
)


def silhouette_area(x: float, y: float, yaw: float, focal: float, cam_pos: np.ndarray, cam_rot: np.ndarray) -> float:
    """[px^2] the area a car at rear-axle pose (x, y, yaw) would cover unoccluded in an unbounded image (0 if
    any part is behind the camera)."""
    c, s = math.cos(yaw), math.sin(yaw)
    polys = []
    for x0, x1, hw, z0, z1 in _BODY_BOXES:
        local = np.array([[a, b, z] for a in (x0, x1) for b in (-hw, hw) for z in (z0, z1)])
        world = np.c_[x + c * local[:, 0] - s * local[:, 1], y + s * local[:, 0] + c * local[:, 1], local[:, 2]]
        cam = (world - cam_pos) @ cam_rot
        if np.any(cam[:, 2] > -0.2):
            return 0.0
        uv = focal * cam[:, :2] / -cam[:, 2:3]
        polys.append(MultiPoint([tuple(p) for p in uv]).convex_hull)
    return float(polys[0].union(polys[1]).area)


def visible_fraction(pixels: int, area: float) -> float:
    """Seen share of a silhouette: segmentation pixels over the unoccluded area (0 when the area is 0)."""
    return min(1.0, pixels / area) if area > 0 else 0.0


def match(truth_xy: np.ndarray, est_xy: np.ndarray, gate: float) -> list[tuple[int, int, float]]:
    """One-to-one matches (truth index, estimate index, distance [m]) within `gate` [m], least total distance."""
    truth_xy, est_xy = np.asarray(truth_xy, float).reshape(-1, 2), np.asarray(est_xy, float).reshape(-1, 2)
    if len(truth_xy) == 0 or len(est_xy) == 0:
        return []
    d = np.hypot(*(truth_xy[:, None] - est_xy[None]).transpose(2, 0, 1))
    rows, cols = linear_sum_assignment(np.where(d <= gate, d, 1e6))
    return [(int(i), int(j), float(d[i, j])) for i, j in zip(rows, cols) if d[i, j] <= gate]


@dataclass
class PerceptionScore:
    """Running counts of one perception run; `add_frame` per frame, `summary()` at the end."""

    gate: float = 2.0  # [m] match distance
    max_range: float = 40.0  # [m] scored range
    min_visible: float = 0.5  # share of the silhouette seen for a car to count in the recall
    recall_hits: int = 0
    recall_total: int = 0
    precision_hits: int = 0
    precision_total: int = 0
    pos_err: list = field(default_factory=list)  # [m]
    head_err: list = field(default_factory=list)  # [rad]
    seen_pos_err: list = field(default_factory=list)  # [m] of the cars at least min_visible seen
    seen_head_err: list = field(default_factory=list)  # [rad]
    id_switches: int = 0
    _last_id: dict = field(default_factory=dict)  # truth id -> estimate id of its last match

    def add_frame(self, truth: list[tuple], est: list[tuple], eye: tuple[float, float]) -> list[tuple[int, int]]:
        """Score one frame.

        Args:
            truth: (agent_id, x, y, yaw, visible fraction) of the true cars in view.
            est: (id, x, y, yaw) of the perceived cars (id: a track id, or -1 for untracked detections).
            eye: the camera's (x, y) [m].

        Returns:
            The matched (agent_id, estimate id) pairs.
        """
        t = np.array([r[1:3] for r in truth], float).reshape(-1, 2)
        e = np.array([r[1:3] for r in est], float).reshape(-1, 2)
        pairs = match(t, e, self.gate)
        near_t = np.hypot(*(t - eye).T) <= self.max_range if len(t) else np.zeros(0, bool)
        near_e = np.hypot(*(e - eye).T) <= self.max_range if len(e) else np.zeros(0, bool)
        matched_t = {i: j for i, j, _ in pairs}
        matched_e = {j for _, j, _ in pairs}
        for i, row in enumerate(truth):
            if near_t[i] and row[4] >= self.min_visible:
                self.recall_total += 1
                self.recall_hits += i in matched_t
        for j in range(len(est)):
            if near_e[j]:
                self.precision_total += 1
                self.precision_hits += j in matched_e
        out = []
        for i, j, dist in pairs:
            if not near_t[i]:
                continue
            seen = truth[i][4] >= self.min_visible
            self.pos_err.append(dist)
            if seen:
                self.seen_pos_err.append(dist)
            if math.isfinite(est[j][3]):
                self.head_err.append(abs(float(wrap_angle(est[j][3] - truth[i][3]))))
                if seen:
                    self.seen_head_err.append(self.head_err[-1])
            aid, eid = truth[i][0], est[j][0]
            if eid >= 0:
                prev = self._last_id.get(aid)
                self.id_switches += prev is not None and prev != eid
                self._last_id[aid] = eid
            out.append((aid, eid))
        return out

    def summary(self) -> dict:
        """recall, precision, position error [m] and heading error [deg] (median, p95; of every matched car in
        range, and `seen_*` of those at least min_visible seen), id switches, counts."""
        def pct(v, q, scale=1.0):
            return float(np.percentile(np.asarray(v) * scale, q)) if v else None

        return {
            "recall": self.recall_hits / self.recall_total if self.recall_total else None,
            "precision": self.precision_hits / self.precision_total if self.precision_total else None,
            "pos_err_median_m": pct(self.pos_err, 50),
            "pos_err_p95_m": pct(self.pos_err, 95),
            "heading_err_median_deg": pct(self.head_err, 50, 180 / math.pi),
            "heading_err_p95_deg": pct(self.head_err, 95, 180 / math.pi),
            "seen_pos_err_median_m": pct(self.seen_pos_err, 50),
            "seen_pos_err_p95_m": pct(self.seen_pos_err, 95),
            "seen_heading_err_median_deg": pct(self.seen_head_err, 50, 180 / math.pi),
            "seen_heading_err_p95_deg": pct(self.seen_head_err, 95, 180 / math.pi),
            "id_switches": self.id_switches,
            "n_truth": self.recall_total,
            "n_estimates": self.precision_total,
            "n_matched": len(self.pos_err),
            "range_m": self.max_range,
            "min_visible": self.min_visible,
        }


def paired_rmse(preds_a: dict, preds_b: dict, truth: dict, step: int = 40) -> dict:
    """RMSE at `step` of two methods on the predictions both made (same frame and agent): a fair ratio.

    Args:
        preds_a, preds_b: {(frame, agent_id): (H, 2) [m] points} of each method.
        truth: {(frame, agent_id): (2,) [m] true position `step` frames later}.
        step: compared step (40 = 4 s at 10 Hz).

    Returns:
        {"n": common predictions, "rmse_a", "rmse_b" [m], "ratio": rmse_b / rmse_a} (None where undefined).
    """
    keys = sorted(k for k in preds_a if k in preds_b and k in truth
                  and len(preds_a[k]) >= step and len(preds_b[k]) >= step)
    if not keys:
        return {"n": 0, "rmse_a": None, "rmse_b": None, "ratio": None}
    t = np.array([truth[k] for k in keys], float)
    ea = np.array([preds_a[k][step - 1] for k in keys], float) - t
    eb = np.array([preds_b[k][step - 1] for k in keys], float) - t
    ra, rb = float(np.sqrt((ea**2).sum(1).mean())), float(np.sqrt((eb**2).sum(1).mean()))
    return {"n": len(keys), "rmse_a": ra, "rmse_b": rb, "ratio": rb / ra if ra > 0 else None}


__all__ = ["PerceptionScore", "match", "paired_rmse", "silhouette_area", "visible_fraction"]
