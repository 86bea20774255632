"""The one feature function of the predictor: a history window in the vehicle's current frame, plus map context."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from predictor.base import validate_history
from sim.types import FRAME_DT, BoundaryType, Policy

if TYPE_CHECKING:
    from sim.lanemap import LaneMap

KINEMATIC_FEATURES = ("x", "y", "cos_dyaw", "sin_dyaw", "v", "yaw_rate", "accel")
CONTEXT_FEATURES = (
    "stop_dist",  # distance to the next stop line / intersection entry, divided by STOP_CAP_M (1 = none)
    "in_intersection",  # 1 on a connector lane
    "lc_left",  # lane change left available (broken boundary + neighbour)
    "lc_right",
    "turn_left",  # a left turn whose connector starts within TURN_SEARCH_M along the lane graph (or is in progress)
    "turn_right",
    "lane_d",  # lateral offset from the lane centre [m], left positive
    "lane_dyaw",  # heading relative to the lane [rad]
)
N_KIN = len(KINEMATIC_FEATURES)
N_CONTEXT = len(CONTEXT_FEATURES)
STOP_CAP_M = 60.0  # [m] distances beyond this read as "none ahead"
TURN_SEARCH_M = 80.0  # [m] a turn counts as available when its connector starts within this distance
PROJECT_CELL_M = 50.0  # [m] poses within one such square are projected onto the lanes together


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


def _lane_table(lanemap: LaneMap) -> dict:
    """Per-lane facts of a map (filled lazily, kept by the map: `LaneMap.derived`)."""
    return lanemap.derived(("features", "lane_table"), lambda _m: {})


def _turn_gap(lanemap: LaneMap, table: dict, lane_id: int, policy: Policy) -> float:
    """Length [m] of the lanes between the end of `lane_id` and the first successor realising `policy`,
    along FORWARD successors and never past a straight intersection connector (inf when none)."""
    key = ("turn", lane_id, policy)
    if key not in table:
        table[key] = np.inf  # guards against cycles while recursing
        ln = lanemap.lane(lane_id)
        if policy in ln.successor_policies:
            val = 0.0
        else:
            fwd = lanemap.forward_successor(lane_id, straight_only=True)
            nxt = lanemap.lane(fwd) if fwd is not None else None
            if nxt is None or nxt.intersection_id != -1:
                val = np.inf
            else:
                val = nxt.length + _turn_gap(lanemap, table, nxt.lane_id, policy)
        table[key] = val
    return table[key]


def _lane_info(lanemap: LaneMap, table: dict, lane_id: int) -> dict:
    if lane_id not in table:
        lane = lanemap.lane(lane_id)
        entered = {pol for p in lanemap.predecessors(lane_id)
                   for sid, pol in zip(lanemap.lane(p).successors, lanemap.lane(p).successor_policies) if sid == lane_id}
        table[lane_id] = {
            "length": lane.length,
            "stops": sorted(sl.s for sl in lanemap.stop_lines_on(lane_id)),
            "in_int": float(lane.intersection_id != -1),
            "lc": [float(lane.left_neighbor is not None and lane.left_type == BoundaryType.BROKEN),
                   float(lane.right_neighbor is not None and lane.right_type == BoundaryType.BROKEN)],
            "turn": [(pol in entered, _turn_gap(lanemap, table, lane_id, pol))
                     for pol in (Policy.TURN_LEFT, Policy.TURN_RIGHT)],
        }
    return table[lane_id]


def _beyond_end(lanemap: LaneMap, table: dict, lane_id: int, cap: float) -> float:
    """Distance [m] from the end of `lane_id` along first successors to a stop line or a connector (<= cap)."""
    key = ("end", lane_id)
    if key not in table:
        table[key] = cap  # guards against cycles while recursing
        succ = lanemap.lane(lane_id).successors
        if not succ:
            val = cap
        elif lanemap.lane(succ[0]).intersection_id != -1:
            val = 0.0
        else:
            nxt = lanemap.lane(succ[0])
            stops = [sl.s for sl in lanemap.stop_lines_on(nxt.lane_id)]
            val = min(stops) if stops else min(cap, nxt.length + _beyond_end(lanemap, table, nxt.lane_id, cap))
        table[key] = min(val, cap)
    return table[key]


def project_local(lanemap: LaneMap, poses: np.ndarray, cell: float = PROJECT_CELL_M) -> tuple[np.ndarray, ...]:
    """`lanemap.project` of poses (N, 3), querying the poses of each `cell` x `cell` [m] square together.

    One query box around poses spread over a town would test every lane segment against every pose;
    per square, each query sees only nearby segments. The result equals one `project` call: a segment
    the search accepts for a pose lies within the search radius of that pose, so it is found from any
    box that contains the pose (and ties still go to the lowest segment index).
    """
    if len(poses) <= 1:
        return lanemap.project(poses[:, :2], poses[:, 2])
    lid, s, d = np.empty(len(poses), int), np.empty(len(poses)), np.empty(len(poses))
    group = np.unique(np.floor(poses[:, :2] / cell), axis=0, return_inverse=True)[1].ravel()
    for g in range(int(group.max()) + 1):
        on = np.flatnonzero(group == g)
        lid[on], s[on], d[on] = lanemap.project(poses[on, :2], poses[on, 2])
    return lid, s, d


def map_contexts(lanemap: LaneMap, poses: np.ndarray, cap: float = STOP_CAP_M) -> np.ndarray:
    """Map context (N, 8) of many poses (N, 3) rows (x [m], y [m], yaw [rad]); see CONTEXT_FEATURES.

    `stop_dist` is the distance along the lane and its first successors to the next stop line or
    intersection connector (0 inside an intersection), divided by `cap` [m] and capped at 1. Lane
    facts are cached per map, so repeated calls cost one projection plus table look-ups.
    """
    poses = np.atleast_2d(np.asarray(poses, dtype=np.float64))
    if poses.ndim != 2 or poses.shape[1] != 3 or not np.all(np.isfinite(poses)):
        raise ValueError(f"poses have shape {poses.shape}; expected finite (N, 3) rows (x, y, yaw)")
    lid, s, d = project_local(lanemap, poses)
    table = _lane_table(lanemap)
    out = np.empty((len(poses), N_CONTEXT))
    heading = np.empty(len(poses))
    for lane_id in np.unique(lid).tolist():
        on = lid == lane_id
        heading[on] = lanemap.lane_heading(lane_id, s[on])
    for i, (lane_id, s0) in enumerate(zip(lid.tolist(), s.tolist())):
        info = _lane_info(lanemap, table, lane_id)
        turns = [float(ent or info["length"] - s0 + gap <= TURN_SEARCH_M) for ent, gap in info["turn"]]
        ahead = [q - s0 for q in info["stops"] if q >= s0 - 1e-6]
        if info["in_int"]:
            stop = 0.0
        elif ahead:
            stop = min(ahead[0], cap)
        else:
            stop = min(cap, info["length"] - s0 + _beyond_end(lanemap, table, lane_id, cap))
        out[i, :6] = [max(stop, 0.0) / cap, info["in_int"], *info["lc"], *turns]
    out[:, 6] = d
    out[:, 7] = wrap_angle(poses[:, 2] - heading)
    return out


def map_context(lanemap: LaneMap, x: float, y: float, yaw: float, cap: float = STOP_CAP_M) -> np.ndarray:
    """Map context (8,) of one pose; see `map_contexts`."""
    return map_contexts(lanemap, np.array([[x, y, yaw]]), cap)[0]
