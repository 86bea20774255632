"""The one feature function of the predictor: a history window in the vehicle's current frame, plus map context."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from predictor.base import validate_history
from sim.types import FRAME_DT, Policy

if TYPE_CHECKING:
    from sim.lanemap import LaneMap

KINEMATIC_FEATURES = ("x", "y", "cos_dyaw", "sin_dyaw", "v", "yaw_rate", "accel")
CONTEXT_FEATURES = (
    "stop_dist",  # distance to the next stop line / intersection entry, divided by STOP_CAP_M (1 = none)
    "in_intersection",  # 1 on a connector lane
    "lc_left",  # lane change left available (broken boundary + neighbour)
    "lc_right",
    "turn_left",  # a left turn reachable ahead
    "turn_right",
    "lane_d",  # lateral offset from the lane centre [m], left positive
    "lane_dyaw",  # heading relative to the lane [rad]
)
N_KIN = len(KINEMATIC_FEATURES)
N_CONTEXT = len(CONTEXT_FEATURES)
STOP_CAP_M = 60.0  # [m] distances beyond this read as "none ahead"


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def to_local(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """World points (..., 2) [m] into the frame at pose (x, y, yaw): origin at (x, y), +x along yaw."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    d = np.asarray(points, dtype=np.float64) - np.asarray(pose[:2], dtype=np.float64)
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


def to_world(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Inverse of `to_local`: local points (..., 2) [m] at pose (x, y, yaw) into the world frame."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    p = np.asarray(points, dtype=np.float64)
    return np.stack([c * p[..., 0] - s * p[..., 1] + pose[0], s * p[..., 0] + c * p[..., 1] + pose[1]], axis=-1)


def window_features(history: np.ndarray, context: np.ndarray | None = None, dt: float = FRAME_DT) -> np.ndarray:
    """Features of one observation window (or a batch of them), in the vehicle's current frame.

    Each row k holds: the position relative to the latest pose, rotated so the latest heading is +x
    (x, y [m]); cos/sin of the heading relative to the latest heading; speed v [m/s]; yaw rate
    [rad/s] and longitudinal acceleration [m/s^2] by backward differences (row 0 copies row 1).
    A map `context` (C,) from `map_context` is appended to every row. The result is invariant to a
    rigid motion of the world frame. Training (`predictor.dataset`) and the online predictors both
    call this function.

    Args:
        history: (T_obs, 4) rows (x [m], y [m], yaw [rad], v [m/s]) at `dt`, oldest first, world
            frame; or a batch (B, T_obs, 4).
        context: optional (C,) map context of the latest pose; (B, C) for a batch.
        dt: frame period [s].

    Returns:
        (T_obs, 7 + C) float32, or (B, T_obs, 7 + C) for a batch.

    Raises:
        ValueError: on NaN/inf, a wrong shape (naming the batch index), or a non-finite context.
    """
    h = np.asarray(history, dtype=np.float64)
    single = h.ndim == 2
    if single:
        h = validate_history(h)[None]
    elif h.ndim != 3 or h.shape[-1] != 4 or h.shape[1] < 2:
        raise ValueError(f"history has shape {h.shape}; expected (T_obs, 4) or (B, T_obs, 4) with T_obs >= 2")
    elif not np.all(np.isfinite(h)):
        i = int(np.flatnonzero(~np.isfinite(h).all(axis=(1, 2)))[0])
        try:
            validate_history(h[i])
        except ValueError as exc:
            raise ValueError(f"batch item {i}: {exc}") from None
    pose = h[:, -1, :3]
    c, s = np.cos(pose[:, 2:3]), np.sin(pose[:, 2:3])
    dx, dy = h[:, :, 0] - pose[:, 0:1], h[:, :, 1] - pose[:, 1:2]
    dyaw = h[:, :, 2] - pose[:, 2:3]
    rate = wrap_angle(np.diff(h[:, :, 2], axis=1)) / dt
    acc = np.diff(h[:, :, 3], axis=1) / dt
    cols = [c * dx + s * dy, -s * dx + c * dy, np.cos(dyaw), np.sin(dyaw), h[:, :, 3],
            np.concatenate([rate[:, :1], rate], axis=1), np.concatenate([acc[:, :1], acc], axis=1)]
    out = np.stack(cols, axis=-1)
    if context is not None:
        ctx = np.asarray(context, dtype=np.float64)
        ctx = ctx.reshape(1, -1) if single else ctx
        if ctx.ndim != 2 or len(ctx) != len(h):
            raise ValueError(f"context has shape {np.shape(context)}; expected (C,) or ({len(h)}, C)")
        if not np.all(np.isfinite(ctx)):
            raise ValueError(f"context = {ctx!r}; expected finite values")
        out = np.concatenate([out, np.broadcast_to(ctx[:, None, :], (*out.shape[:2], ctx.shape[1]))], axis=-1)
    out = out.astype(np.float32)
    return out[0] if single else out


def _stop_distance(lanemap: LaneMap, lane_id: int, s: float, cap: float) -> float:
    """Distance [m] along forward successors to the next stop line or intersection entry (capped)."""
    best = cap
    nxt = lanemap.next_stop_line(lane_id, s, search_m=cap)
    if nxt is not None:
        best = min(best, nxt[1])
    dist, cur, s_on = 0.0, lane_id, s
    while dist < best:
        ln = lanemap.lane(cur)
        dist += ln.length - s_on
        if not ln.successors:
            break
        cur, s_on = ln.successors[0], 0.0
        if lanemap.lane(cur).intersection_id != -1:
            best = min(best, dist)
            break
    return max(0.0, best)


def map_context(lanemap: LaneMap, x: float, y: float, yaw: float, cap: float = STOP_CAP_M) -> np.ndarray:
    """Map context (8,) of a pose; see CONTEXT_FEATURES for the entries.

    Args:
        lanemap: the road map.
        x, y: position [m], world frame.
        yaw: heading [rad].
        cap: distances beyond this [m] read as none ahead (stop_dist = 1).

    Returns:
        (8,) float64.
    """
    lid, s, d = lanemap.project(np.array([[x, y]]), np.array([yaw]))
    lane_id, s0, d0 = int(lid[0]), float(s[0]), float(d[0])
    lane = lanemap.lane(lane_id)
    feas = set(lanemap.feasible_policies(x, y, yaw))
    in_int = lane.intersection_id != -1
    stop = 0.0 if in_int else _stop_distance(lanemap, lane_id, s0, cap)
    dyaw = float(wrap_angle(yaw - lanemap.lane_heading(lane_id, np.array([s0]))[0]))
    return np.array(
        [
            stop / cap,
            float(in_int),
            float(Policy.LANE_CHANGE_LEFT in feas),
            float(Policy.LANE_CHANGE_RIGHT in feas),
            float(Policy.TURN_LEFT in feas),
            float(Policy.TURN_RIGHT in feas),
            d0,
            dyaw,
        ]
    )
