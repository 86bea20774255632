"""Automatic policy labels of each frame's future window (paper Sec. VI-B), from motion statistics and the lane graph.

The label of frame ``t`` describes the policy an agent follows in the look-ahead window
``W(t) = (t, t + T_pred]`` (T_pred = 40 frames = 4 s). It is -1 when the window runs past the end of
the recording. The rules, first match wins:

1. **Turn left / turn right** (lane graph, confirmed by heading). The lane-id sequence is first
   debounced (runs shorter than ``min_dwell`` frames and off-lane frames, id -1, take the previous
   stable lane). A *turn manoeuvre* is a run of frames on a connector lane that some lane enters
   with the policy TURN_LEFT (or TURN_RIGHT), during which the heading turns by at least
   ``turn_min_yaw`` in that direction. Frame ``t`` is labelled with the turn when ``W(t)`` contains a
   frame of a turn manoeuvre, so the label starts up to 4 s before the wheel turns and lasts while the
   car is on the connector. Without a lane map, a turn manoeuvre is a run of same-signed yaw rate above
   ``turn_yaw_rate`` whose heading change exceeds ``turn_min_yaw_no_map``.
2. **Lane change left / right** (lane graph, extended by heading statistics). A lane change is a
   debounced transition from lane ``a`` to a same-direction neighbour ``b`` of ``a`` (or to a
   successor of that neighbour); the side comes from the graph. The manoeuvre extends around the
   crossing frame ``c`` while the heading relative to the lane points towards the new lane by more
   than ``lc_heading``. Frame ``t`` is labelled with the lane change when ``c`` lies in ``W(t)`` or
   ``t`` lies inside the manoeuvre.
3. **Yield** (speed and acceleration statistics): in ``W(t)`` the speed falls below ``stop_speed``
   after having been at or above it (decelerating to a stop), or it stays below ``stop_speed`` for at
   least half of the window (standing, giving way), or the mean longitudinal acceleration over the
   window is at most ``-yield_decel`` (strong sustained deceleration).
4. **Forward** otherwise (lane following, including curves and straight through intersections).

Pedestrians get -1 everywhere (the caller decides; see `sim.recording`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.lanemap import LaneMap
from sim.types import Policy

T_PRED = 40  # [frames] look-ahead window of a label (4 s at 10 Hz)


@dataclass(frozen=True)
class LabelParams:
    """Thresholds of the labelling rules (see the module docstring)."""

    horizon: int = T_PRED  # [frames]
    min_dwell: int = 3  # [frames] shorter lane-id runs are treated as localisation noise
    turn_min_yaw: float = math.radians(30.0)  # [rad] heading change on a turn connector
    turn_yaw_rate: float = 0.12  # [rad/s] no-map fallback: yaw rate of a turn
    turn_min_yaw_no_map: float = math.radians(60.0)  # [rad] no-map fallback: heading change of a turn
    lc_heading: float = math.radians(1.5)  # [rad] heading towards the new lane during a lane change
    lc_max_extent: int = 50  # [frames] longest half-manoeuvre around the lane crossing
    stop_speed: float = 1.0  # [m/s]
    yield_decel: float = 1.0  # [m/s^2] mean deceleration over the window that counts as yielding
    frame_dt: float = 0.1  # [s]

    def __post_init__(self) -> None:
        for name in ("horizon", "min_dwell", "lc_max_extent"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"LabelParams.{name} = {v!r}; expected an integer >= 1 [frames]")
        for name in (
            "turn_min_yaw",
            "turn_yaw_rate",
            "turn_min_yaw_no_map",
            "lc_heading",
            "stop_speed",
            "yield_decel",
            "frame_dt",
        ):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"LabelParams.{name} = {v!r}; expected a finite number > 0")


def debounce_lanes(lane_ids: np.ndarray, min_dwell: int) -> np.ndarray:
    """Lane ids with off-lane frames (-1) and runs shorter than `min_dwell` replaced by the previous stable lane.

    Leading unstable frames take the first stable lane; a sequence without a stable lane is returned as is.
    """
    ids = np.asarray(lane_ids, dtype=np.int64)
    out = ids.copy()
    stable = -1
    for value, s, e in _runs(ids):
        if value != -1 and (e - s >= min_dwell or (s == 0 and e == len(ids))):
            if stable == -1:
                out[:s] = value
            stable = value
        elif stable != -1:
            out[s:e] = stable
    return out


def _runs(values: np.ndarray) -> list[tuple[int, int, int]]:
    """(value, start, end_exclusive) of each maximal run of equal values."""
    if len(values) == 0:
        return []
    edges = np.flatnonzero(np.diff(values)) + 1
    starts = np.concatenate([[0], edges])
    ends = np.concatenate([edges, [len(values)]])
    return [(int(values[s]), int(s), int(e)) for s, e in zip(starts, ends)]


def _turn_entry_policies(lanemap: LaneMap) -> dict[int, Policy]:
    """Connector lane id -> TURN_LEFT / TURN_RIGHT, the policy with which some lane enters it."""
    out: dict[int, Policy] = {}
    for ln in lanemap.lanes:
        for sid, pol in zip(ln.successors, ln.successor_policies):
            if pol in (Policy.TURN_LEFT, Policy.TURN_RIGHT):
                out[sid] = Policy(pol)
    return out


def _lane_change_side(lanemap: LaneMap, a: int, b: int) -> Policy | None:
    """LANE_CHANGE_LEFT / _RIGHT when `b` is a same-direction neighbour of `a` (or its successor), else None."""
    la = lanemap.lane(a)
    for nb, pol in ((la.left_neighbor, Policy.LANE_CHANGE_LEFT), (la.right_neighbor, Policy.LANE_CHANGE_RIGHT)):
        if nb is not None and (b == nb or b in lanemap.lane(nb).successors or nb in lanemap.lane(b).successors):
            return pol
    lb = lanemap.lane(b)
    if lb.right_neighbor == a:
        return Policy.LANE_CHANGE_LEFT
    if lb.left_neighbor == a:
        return Policy.LANE_CHANGE_RIGHT
    return None


def _window_hits(events: np.ndarray, horizon: int) -> np.ndarray:
    """(T,) bool: some frame in (t, t + horizon] is an event frame."""
    csum = np.concatenate([[0], np.cumsum(events.astype(np.int64))])
    t = np.arange(len(events))
    lo = np.minimum(t + 1, len(events))
    hi = np.minimum(t + horizon + 1, len(events))
    return csum[hi] - csum[lo] > 0


def _relative_heading(lanemap: LaneMap, lane: int, x: np.ndarray, y: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    _, s, _ = lanemap.project(np.stack([x, y], axis=1), lane_id=lane)
    return np.angle(np.exp(1j * (yaw - lanemap.lane_heading(lane, s))))


def label_agent(
    x: np.ndarray,
    y: np.ndarray,
    yaw: np.ndarray,
    speed: np.ndarray,
    accel: np.ndarray,
    lane_id: np.ndarray,
    lanemap: LaneMap | None,
    params: LabelParams = LabelParams(),
) -> np.ndarray:
    """Policy label of every frame of one agent's consecutive frames.

    Args:
        x, y: (T,) [m] rear-axle position, world frame.
        yaw: (T,) [rad] heading.
        speed: (T,) [m/s] body speed.
        accel: (T,) [m/s^2] longitudinal acceleration.
        lane_id: (T,) int lane ids from the snapshot (-1 off every lane).
        lanemap: the map the lane ids refer to, or None (no-map fallback for turns, no lane changes).
        params: rule thresholds.

    Returns:
        (T,) int64: `Policy` values, -1 where the window (t, t + horizon] is incomplete.
    """
    x, y, yaw, speed, accel = (np.asarray(a, dtype=float) for a in (x, y, yaw, speed, accel))
    n = len(x)
    if any(len(a) != n for a in (y, yaw, speed, accel, lane_id)):
        raise ValueError("label_agent: x, y, yaw, speed, accel and lane_id must have the same length")
    h = params.horizon
    labels = np.full(n, int(Policy.FORWARD), dtype=np.int64)
    uyaw = np.unwrap(yaw)
    turn = {Policy.TURN_LEFT: np.zeros(n, bool), Policy.TURN_RIGHT: np.zeros(n, bool)}
    lc_cross = {Policy.LANE_CHANGE_LEFT: np.zeros(n, bool), Policy.LANE_CHANGE_RIGHT: np.zeros(n, bool)}
    lc_during = {Policy.LANE_CHANGE_LEFT: np.zeros(n, bool), Policy.LANE_CHANGE_RIGHT: np.zeros(n, bool)}
    lanes = debounce_lanes(np.asarray(lane_id), params.min_dwell) if n else np.zeros(0, np.int64)
    has_map = lanemap is not None and n > 0 and lanes[0] != -1
    if has_map:
        entry = _turn_entry_policies(lanemap)
        runs = _runs(lanes)
        for value, s, e in runs:
            pol = entry.get(value)
            if pol is not None:
                dyaw = uyaw[e - 1] - uyaw[max(s - 1, 0)]
                sign = 1.0 if pol == Policy.TURN_LEFT else -1.0
                if sign * dyaw >= params.turn_min_yaw:
                    turn[pol][s:e] = True
        for (a, _, _), (b, c, _) in zip(runs[:-1], runs[1:]):
            side = _lane_change_side(lanemap, a, b)
            if side is None:
                continue
            lc_cross[side][c] = True
            sign = 1.0 if side == Policy.LANE_CHANGE_LEFT else -1.0
            lo, hi = max(0, c - params.lc_max_extent), min(n, c + params.lc_max_extent)
            before = sign * _relative_heading(lanemap, a, x[lo:c], y[lo:c], yaw[lo:c]) > params.lc_heading
            after = sign * _relative_heading(lanemap, b, x[c:hi], y[c:hi], yaw[c:hi]) > params.lc_heading
            k0 = c - (len(before) - (np.flatnonzero(~before)[-1] + 1) if (~before).any() else len(before))
            k1 = c + (np.flatnonzero(~after)[0] if (~after).any() else len(after))
            lc_during[side][k0:k1] = True
    else:
        rate = np.gradient(uyaw) / params.frame_dt if n > 1 else np.zeros(n)
        for sign, pol in ((1.0, Policy.TURN_LEFT), (-1.0, Policy.TURN_RIGHT)):
            active = (sign * rate > params.turn_yaw_rate).astype(np.int64)
            for value, s, e in _runs(active):
                if value and sign * (uyaw[e - 1] - uyaw[max(s - 1, 0)]) >= params.turn_min_yaw_no_map:
                    turn[pol][s:e] = True

    # Yield statistics over (t, t + h], vectorised over the complete windows t = 0 .. n - h - 1.
    m = n - h
    if m > 0:
        win = np.lib.stride_tricks.sliding_window_view(speed[1:], h)[:m]
        low = win < params.stop_speed
        first_low = np.where(low.any(axis=1), np.argmax(low, axis=1), h)
        fast = np.maximum.accumulate(np.concatenate([speed[:m, None], win], axis=1) >= params.stop_speed, axis=1)
        decel_stop = (first_low < h) & fast[np.arange(m), np.minimum(first_low, h - 1)]
        standing = low.sum(axis=1) * 2 >= h
        braking = np.lib.stride_tricks.sliding_window_view(accel[1:], h)[:m].mean(axis=1) <= -params.yield_decel
        labels[:m][decel_stop | standing | braking] = int(Policy.YIELD)
    for side in (Policy.LANE_CHANGE_RIGHT, Policy.LANE_CHANGE_LEFT):
        labels[_window_hits(lc_cross[side], h) | lc_during[side]] = int(side)
    for pol in (Policy.TURN_RIGHT, Policy.TURN_LEFT):
        labels[_window_hits(turn[pol], h)] = int(pol)
    labels[max(0, n - h) :] = -1
    return labels
