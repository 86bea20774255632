"""Lane-change probabilities from a vehicle's lateral motion relative to its lane, for vehicles the policy network
does not cover (roads faster than its training towns): the policy level of a highway car without a network.

Three hypotheses for the lateral speed `vy` towards the lane's left (the slope of the last LATERAL_WINDOW_S of the
tracked positions' offset `d` from the current lane's centre line): keeping the lane, vy anywhere between 0 and the
speeds -d / SETTLE_S and (when the car is nearer the centre now) -d_start / SETTLE_S that take it back to the centre
from its offset now and at the window's start (a car settling into its lane), with Gaussian edges of KEEP_SIGMA (lateral wander and tracking noise); or changing towards side +-1, vy ~ N(+-CHANGE_SPEED, CHANGE_SIGMA^2),
each with prior CHANGE_PRIOR. A change towards a side needs the car moving that way (side * vy > 0) and not yet past
the centre of a lane from that side (side * d > -CROSSED_M): a car that has just crossed into its new lane and still
moves towards its centre is keeping that lane. Every number is set from the geometry of a lane change (a 3.5 m lane in 3-6 s: a mean
lateral speed of 0.6-1.2 m/s), not fitted.
"""

from __future__ import annotations

import math

import numpy as np

from predictor.base import N_POLICIES
from sim.geometry import heading_gap
from sim.lanemap import LaneMap
from sim.types import Policy

LATERAL_WINDOW_S = 1.0  # [s] the lateral speed is the slope of the offset over this much history
KEEP_SIGMA = 0.2  # [m/s] lateral speed of a car keeping its lane (wander and tracking noise)
CHANGE_SPEED = 0.8  # [m/s] mean lateral speed of a lane change
CHANGE_SIGMA = 0.4  # [m/s]
CHANGE_PRIOR = 0.05  # [-] prior of a lane change towards each side
CROSSED_M = 0.5  # [m] a car this far on the far side of its lane's centre (seen from the side it moves to) has crossed
SETTLE_S = 1.0  # [s] a car keeping its lane returns to the centre line from its offset within about this time
MOVING = 2.0 * KEEP_SIGMA  # [m/s] a lateral speed beyond a lane keeper's wander: the car is moving sideways
# In a junction box, the spread of a car's lateral offset [m] and heading [rad] about the connector it drives: the
# sibling-connector gate (`sim.routes.SIBLING_OFFSET_M` 1.5 m, `SIBLING_HEADING` 0.5 rad) as a 1.5- and 2.5-sigma cut.
TURN_SIGMA = (1.0, 0.2)


def _normal(x: float, mu: float, sigma: float) -> float:
    return math.exp(-0.5 * ((x - mu) / sigma) ** 2) / sigma


def lateral_speed(lanemap: LaneMap, history: np.ndarray, h: float) -> tuple[float, float, float]:
    """(offset [m] of the latest pose from its lane's centre line, left positive; the offset from that same lane at
    the start of the last LATERAL_WINDOW_S; lateral speed [m/s] towards the left: the least-squares slope of the
    history's offsets from that lane over the window)."""
    pose = history[-1]
    lane, _, d = lanemap.project(pose[None, :2], np.array([pose[2]]))
    k = min(len(history), max(2, int(round(LATERAL_WINDOW_S / h)) + 1))
    if k < 2:
        return float(d[0]), float(d[0]), 0.0
    past = history[-k:]
    _, _, ds = lanemap.project(past[:, :2], past[:, 2], lane_id=int(lane[0]))
    t = np.arange(k) * h
    return float(d[0]), float(ds[0]), float(np.polyfit(t, ds, 1)[0])


def lane_change_probs(lanemap: LaneMap, history: np.ndarray, h: float) -> np.ndarray:
    """Policy probabilities (N_POLICIES,) of a vehicle from its lateral motion: FORWARD, LANE_CHANGE_LEFT and
    LANE_CHANGE_RIGHT (the others 0); whether a neighbour lane exists is left to the interpreter's feasibility."""
    d, d_start, vy = lateral_speed(lanemap, history, h)
    back = (-d / SETTLE_S,) + ((-d_start / SETTLE_S,) if abs(d) < abs(d_start) else ())  # settling: nearer the centre
    lo, hi = min(0.0, *back), max(0.0, *back)
    like = {Policy.FORWARD: (1.0 - 2.0 * CHANGE_PRIOR) * _normal(vy - min(max(vy, lo), hi), 0.0, KEEP_SIGMA)}
    for policy, side in ((Policy.LANE_CHANGE_LEFT, 1.0), (Policy.LANE_CHANGE_RIGHT, -1.0)):
        open_ = side * d > -CROSSED_M and side * vy > 0
        like[policy] = CHANGE_PRIOR * _normal(vy, side * CHANGE_SPEED, CHANGE_SIGMA) if open_ else 0.0
    out = np.zeros(N_POLICIES)
    total = sum(like.values())
    for policy, v in like.items():
        out[policy] = v / total if total > 0 else float(policy == Policy.FORWARD)
    return out


def lateral_consistent(lanemap: LaneMap, history: np.ndarray, h: float, probs: np.ndarray) -> np.ndarray:
    """Policy probabilities (N_POLICIES,) made consistent with the measured lateral motion (`lateral_speed`): a car
    moving sideways faster than MOVING does not change lanes towards the other side (that share goes to FORWARD), and
    one that is also at least CROSSED_M off its lane's centre on the side it moves to, with a lane change open that way
    (`LaneMap.lane_options`), is changing lanes: FORWARD's share goes to that change. Unchanged without such motion,
    so a change anticipated before the car moves sideways keeps its probability."""
    out = np.asarray(probs, dtype=float).copy()
    d, _, vy = lateral_speed(lanemap, history, h)
    if abs(vy) <= MOVING:
        return out
    toward, away = ((Policy.LANE_CHANGE_LEFT, Policy.LANE_CHANGE_RIGHT) if vy > 0
                    else (Policy.LANE_CHANGE_RIGHT, Policy.LANE_CHANGE_LEFT))
    out[Policy.FORWARD] += out[away]
    out[away] = 0.0
    pose = history[-1]
    lane = int(lanemap.project(pose[None, :2], np.array([pose[2]]))[0][0])
    if math.copysign(1.0, vy) * d >= CROSSED_M and any(p == toward for _, p in lanemap.lane_options(lane)):
        out[toward] += out[Policy.FORWARD]
        out[Policy.FORWARD] = 0.0
    return out


def turn_consistent(lanemap: LaneMap, pose: np.ndarray, probs: np.ndarray,
                    sigma: tuple[float, float] = TURN_SIGMA) -> np.ndarray:
    """Policy probabilities (N_POLICIES,) made consistent with where a car in a junction box is: on a connector, the
    junction's ways out from the car's approach lane (FORWARD and YIELD the straight connector, TURN_LEFT, TURN_RIGHT)
    are weighted by the likelihood of the pose (x, y, yaw) on each, exp(-(d / sigma_d)^2 / 2 - (psi / sigma_psi)^2 / 2)
    of its lateral offset d and heading gap psi there; their summed probability is kept. Unchanged off connectors
    (a turn anticipated before the box keeps its probability) and where the connectors still coincide."""
    out = np.asarray(probs, dtype=float).copy()
    xy, yaw = np.asarray(pose[:2], dtype=float)[None], float(pose[2])
    lane = int(lanemap.project(xy, np.array([yaw]))[0][0])
    if lanemap.lane(lane).intersection_id == -1:
        return out
    ways: dict[Policy, int] = {}
    for pred in sorted(lanemap.predecessors(lane)):
        ln = lanemap.lane(pred)
        for sid, pol in zip(ln.successors, ln.successor_policies):
            if pol in (Policy.FORWARD, Policy.TURN_LEFT, Policy.TURN_RIGHT) and lanemap.lane(sid).intersection_id != -1:
                ways.setdefault(Policy(pol), sid)
    if len(ways) < 2:
        return out
    like = {}
    for pol, sid in ways.items():
        _, s_on, d_on = lanemap.project(xy, lane_id=sid)
        psi = float(heading_gap(yaw, float(lanemap.lane_heading(sid, s_on)[0])))
        like[pol] = math.exp(-0.5 * ((float(d_on[0]) / sigma[0]) ** 2 + (psi / sigma[1]) ** 2))
    if Policy.FORWARD in like:
        like[Policy.YIELD] = like[Policy.FORWARD]
    mass = sum(out[q] for q in like)
    weighted = sum(out[q] * v for q, v in like.items())
    if weighted <= 0.0:
        return out
    for q, v in like.items():
        out[q] = mass * out[q] * v / weighted
    return out


__all__ = ["TURN_SIGMA", "lane_change_probs", "lateral_consistent", "lateral_speed", "turn_consistent"]
