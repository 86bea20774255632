"""The policy interpreter: policy probabilities + map -> reference line and initial trajectory guess (Sec. IV-C)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from predictor.base import N_POLICIES, stack_tracks, validate_history
from predictor.longitudinal import (
    CAR_FRONT,
    CAR_REAR,
    DriverModel,
    Leader,
    accepted_headway,
    closing_scale,
    find_leader,
    follower_pace,
    idm_rollout,
    left_turn_wait,
    nearer_leader,
    pedestrian_go_probability,
    pedestrian_hit,
    pedestrian_stop,
    run_probability,
    standstill_gap,
    stop_lines_ahead,
)
from sim.lanemap import LaneMap, Reference, arc_length
from sim.types import FRAME_DT, LightPhase, Policy

TREND_WINDOW = 10  # frames of speed history fitted for the velocity trend (1 s)
APPROACH_LOOKBACK_S = 3  # [s] how far back the approach to a red light is evidence of running it (`approach_samples`)
# A non-forward policy is taken only above this share of the feasible probability, else FORWARD: a wrong
# maneuver costs far more than a late one. Chosen on training towns (seeds 0-7, `trajpred reproduce
# --town-seed0 0 --seeds 8`), never on the evaluation seeds; YIELD (a predicted stop) needs the most.
MIN_POLICY_PROB: dict[Policy, float] = {
    Policy.YIELD: 0.95,
    Policy.TURN_LEFT: 0.8,
    Policy.TURN_RIGHT: 0.8,
    Policy.LANE_CHANGE_LEFT: 0.8,
    Policy.LANE_CHANGE_RIGHT: 0.8,
}
MEASURED_ACCEL_RANGE = (-8.0, 3.0)  # [m/s^2] the measured acceleration is clipped to what cars do
TREND_TAU = 2.0  # [s] time constant with which the trend's acceleration fades
ACCEL_RANGE = (-3.0, 2.0)  # [m/s^2] the trend's acceleration is clipped to a comfortable range
A_LAT = 2.5  # [m/s^2] comfortable lateral acceleration in curves and turns (training towns 4000-4015: 2.5 < 3.0, 2.0)
CURVE_DECEL = 2.5  # [m/s^2] braking ahead of a curve to its comfortable speed
# [s] the lateral offset from the reference is blended out over this much travel: drivers keep an offset of their own
# for seconds (the simulated drivers' lateral wander has a 4 s correlation time). Chosen on simulated highways
# (random_highway 4000-4023, 480 problems: J 46.06 / 45.54 / 44.36 / 43.10 m^2 at 1.5 / 3 / 6 / 12 s, RMSE at 1 s
# 1.95 -> 1.71 m); flat on the training towns (J summed over 4000-7000, four sets of 16: 45.648 / 45.634 / 45.646 at
# 1.5 / 6 / 12 s; 12 s better on two sets, worse on two).
OFFSET_BLEND_S = 12.0
CURVE_SMOOTH_S = 1.0  # [s] curvature is smoothed over the distance driven in this time (at least 4 m): a kink is no curve
FREE_GAP_MIN = 30.0  # [m] a vehicle ahead within this bumper gap (at least) puts a car in traffic
# YIELD (a predicted stop) needs a reason in the context: a stop line, a vehicle or a pedestrian within twice its
# stopping reach, or a car that is standing or braking. Without one its probability goes to FORWARD (a network's
# unexplained stop is not a mode). Chosen on training towns (see ours_params.json's revisions).
YIELD_NEEDS_REASON = True
# On a junction connector the policy picks among the overlapping connectors the pose is on (`LaneMap.sibling_connector`).
SIBLINGS = True
RUN_SPLIT_MIN = 0.05  # a RED-light branch less likely than this is dropped (the other one taken)
BRAKE_FLOOR_S = 2.0  # [s] a car braking at a (< -0.5 m/s^2) keeps a desired speed >= v + (a + 0.5) x this
BRAKING_ACCEL = -1.0  # [m/s^2] a measured acceleration at or below this is braking (a reason to yield)


@dataclass(frozen=True)
class Scene:
    """What the interpreter knows of a vehicle's surroundings at prediction time.

    Attributes:
        light_phases: LightPhase per light id (the current phases; assumed to hold over the horizon).
        vehicles: other vehicles' predicted positions {id: (H, 2) [m]}, row k at t + (k + 1) h.
        pedestrians: pedestrians' predicted positions {id: (H + 1, 2) [m]}, row 0 now, row k at t + k h.
        model: the longitudinal driver model.
        light_ages: [s] per light id, how long its current stop phase (AMBER then RED) has been seen; missing or
            inf: not seen to begin (taken as old).
        pedestrian_ages: [s] per pedestrian id, how long its predicted walk has reached the road; missing: old.
        green_in: [s] per light id, the time until it turns GREEN (the signal timing, SPaT); missing or inf: unknown
            (a RED line then holds over the whole horizon).
        yield_release: a YIELD's stop at (or, standing, just over) a signalised line is released as the light's own
            stop is (`scene_speeds`); off: it holds over the whole horizon.
        lane_change_leader: a lane-change mode follows the nearest vehicle ahead on its target lane's line
            (`LaneMap.target_lane_line`); off: on its blended reference, whose first metres are the old lane's.
        turn_speed: the turn beliefs are weighed by whether the car slows enough for the turn (`turn_speed_likelihood`);
            off: the network's (tempered) beliefs as they are.
        turn_run_speed: a turn mode's branch that runs a RED / AMBER line ahead is weighed by whether the car slows
            enough for the turn (`turn_speed_likelihood`); its stopping branch and every other mode as they are.
    """

    light_phases: tuple = ()
    vehicles: dict = field(default_factory=dict)
    pedestrians: dict = field(default_factory=dict)
    model: DriverModel = field(default_factory=DriverModel)
    light_ages: tuple = ()
    pedestrian_ages: dict = field(default_factory=dict)
    green_in: tuple = ()
    yield_release: bool = False
    lane_change_leader: bool = False
    turn_speed: bool = False
    turn_run_speed: bool = False


@dataclass(frozen=True)
class InterpretedPolicy:
    """A feasible policy, its probability renormalised over the feasible ones, and its reference (if built)."""

    policy: Policy
    probability: float
    reference: Reference | None


@dataclass(frozen=True)
class Interpretation:
    """The interpreter's output for one vehicle.

    Attributes:
        policy: the most likely feasible policy.
        reference: its reference line.
        guess: (N, 2) [m] initial trajectory at t + h .. t + N h, world frame.
        speeds: (N,) [m/s] speed profile of the guess: the longitudinal model's rollout along the reference
            (`scene_speeds`; curve envelope sqrt(A_LAT / kappa) braked for at CURVE_DECEL, except for lane
            changes).
        v_des: (N, 2) [m/s] desired velocity: `speeds` along the reference direction.
        v_trend: (N,) [m/s] the velocity trend extrapolated from the history.
        candidates: every feasible policy, most likely first.
        stop_ids: the RED/AMBER stop lines the vehicle is predicted to stop at (their cost-map term repels).
        stop_release: [s] per stop id, when that line stops holding (its light turned GREEN and the driver reacted;
            inf: over the whole horizon).
        weight: the policy's probability renormalised over the feasible policies (a mode's weight).
    """

    policy: Policy
    reference: Reference
    guess: np.ndarray
    speeds: np.ndarray
    v_des: np.ndarray
    v_trend: np.ndarray
    candidates: tuple[InterpretedPolicy, ...]
    stop_ids: tuple[int, ...] = ()
    weight: float = 1.0
    stop_release: tuple[float, ...] = ()


def velocity_trend(history: np.ndarray, n: int, h: float = FRAME_DT, dt: float = FRAME_DT) -> np.ndarray:
    """Speed trend (n,) [m/s] at t + h .. t + n h from the recent observed speeds.

    A least-squares line over the last TREND_WINDOW frames gives the current speed v0 and acceleration a
    (clipped to ACCEL_RANGE); the acceleration then fades with time constant TREND_TAU, since drivers
    accelerate or brake towards a target speed rather than forever:
    v(t) = max(0, v0 + a TREND_TAU (1 - exp(-t / TREND_TAU))). A decelerating vehicle still reaches 0 when
    v0 < |a| TREND_TAU (a jam, a stop), a vehicle that has just braked is not extrapolated to a stop.
    """
    v = history[-TREND_WINDOW:, 3]
    if len(v) >= 3:  # least-squares line v(t) = v0 + a t, t = 0 now (closed form)
        t = (np.arange(len(v)) - (len(v) - 1)) * dt
        tc = t - t.mean()
        a = float(tc @ (v - v.mean()) / (tc @ tc))
        v0 = float(v.mean() - a * t.mean())
    else:
        a, v0 = 0.0, float(v[-1])
    a = float(np.clip(a, *ACCEL_RANGE))
    t_ahead = h * np.arange(1, n + 1)
    return np.maximum(0.0, max(float(v0), 0.0) + a * TREND_TAU * (1.0 - np.exp(-t_ahead / TREND_TAU)))


def curve_envelope(points: np.ndarray, smooth_m: float = 4.0) -> tuple[np.ndarray, np.ndarray]:
    """Arc lengths (K,) of a reference polyline and the speed envelope (K,) [m/s] of its curves.

    The cap sqrt(A_LAT / |kappa|) (curvature smoothed over about `smooth_m` [m]) with braking at CURVE_DECEL
    ahead of it: env(s) = min over s' >= s of sqrt(cap(s')^2 + 2 CURVE_DECEL (s' - s)).
    """
    cs, cap2 = curve_caps(points, smooth_m)
    if len(points) < 3:
        return cs, np.full(len(cs), np.inf)
    reach = np.minimum.accumulate((cap2 + 2.0 * CURVE_DECEL * cs)[::-1])[::-1]
    return cs, np.sqrt(np.maximum(reach - 2.0 * CURVE_DECEL * cs, 0.0))


def curve_caps(points: np.ndarray, smooth_m: float = 4.0) -> tuple[np.ndarray, np.ndarray]:
    """Arc lengths (K,) of a reference polyline and the square of its comfortable curve speed (K,) [m^2/s^2],
    A_LAT / |kappa| with the curvature smoothed over about `smooth_m` [m] (inf on a polyline of < 3 points)."""
    cs = arc_length(points)
    if len(points) < 3:
        return cs, np.full(len(cs), np.inf)
    seg = np.diff(points, axis=0)
    heading = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
    ds = np.diff(cs)
    kappa = np.zeros(len(points))
    kappa[1:-1] = np.abs(np.diff(heading)) / np.maximum(0.5 * (ds[1:] + ds[:-1]), 1e-6)
    k = min(len(points), max(1, int(round(smooth_m / max(float(np.median(ds)), 1e-3)))))  # 'same' keeps len <= points
    kappa = np.convolve(kappa, np.ones(k) / k, mode="same")
    return cs, A_LAT / np.maximum(kappa, 1e-9)


def turn_speed_likelihood(reference: Reference, v0: float, a0: float, m: DriverModel) -> float:
    """How well a car at `v0` [m/s], measured accelerating at `a0` [m/s^2], fits a turn along `reference`: the turn
    needs the constant deceleration need = max over its points ahead of (v0^2 - cap^2) / (2 s) to reach each point's
    comfortable curve speed cap (`curve_caps`, smoothed as `scene_speeds` smooths); a driver brakes about that hard,
    so the braking still missing, max(need + a0, 0), is weighed as the red-light model weighs a stop:
    exp(-(missing / run_sigma)^2 / 2) (1 where the car already slows enough, or the turn needs no braking)."""
    cs, cap2 = curve_caps(reference.points, max(4.0, CURVE_SMOOTH_S * v0))
    ahead = cs > 0.5
    if not np.any(ahead):
        return 1.0
    need = float(np.max((v0 * v0 - cap2[ahead]) / (2.0 * cs[ahead]), initial=0.0))
    missing = max(need + a0, 0.0)
    return math.exp(-0.5 * (missing / m.run_sigma) ** 2)


def _sample(points: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions (n, 2) and unit tangents (n, 2) of a polyline at arc lengths s (clamped to its ends)."""
    seg_len = np.hypot(*np.diff(points, axis=0).T)
    cs = np.concatenate([[0.0], np.cumsum(seg_len)])
    xy = np.stack([np.interp(s, cs, points[:, 0]), np.interp(s, cs, points[:, 1])], axis=1)
    k = np.clip(np.searchsorted(cs, s, side="right") - 1, 0, len(points) - 2)
    seg = points[k + 1] - points[k]
    return xy, seg / np.maximum(seg_len[k], 1e-9)[:, None]


def trajectory_along(reference: Reference, pose: np.ndarray, speeds: np.ndarray, v0: float, h: float):
    """Sample a trajectory along a reference at the given speeds, blending out the pose's lateral offset.

    Returns:
        positions (n, 2) [m] and unit reference tangents (n, 2) at those positions.
    """
    v = np.concatenate([[v0], speeds])
    s = np.cumsum(0.5 * (v[1:] + v[:-1]) * h)
    xy, tangent = _sample(reference.points, s)
    offset = np.asarray(pose[:2], dtype=float) - reference.points[0]
    blend = max(10.0, OFFSET_BLEND_S * max(v0, float(speeds.max(initial=0.0))))
    w = np.clip(1.0 - s / blend, 0.0, 1.0)
    w = w * w * (3.0 - 2.0 * w)
    return xy + w[:, None] * offset, tangent


def straight_reference(pose: np.ndarray, length: float, step: float = 0.5) -> Reference:
    """A straight reference line along the heading, for a vehicle with no map."""
    t = np.arange(0.0, length + step, step)
    u = np.array([math.cos(pose[2]), math.sin(pose[2])])
    return Reference(policy=Policy.FORWARD, points=pose[:2] + t[:, None] * u, lane_ids=(), speed_limit=math.inf)


def measured_accel(history: np.ndarray, h: float = FRAME_DT) -> float:
    """Current longitudinal acceleration [m/s^2]: least-squares slope of the last TREND_WINDOW speeds, clipped."""
    v = history[-TREND_WINDOW:, 3]
    if len(v) < 3:
        return 0.0
    t = (np.arange(len(v)) - (len(v) - 1)) * h
    tc = t - t.mean()
    return float(np.clip(tc @ (v - v.mean()) / (tc @ tc), *MEASURED_ACCEL_RANGE))


def approach_samples(history: np.ndarray, h: float = FRAME_DT) -> tuple[tuple[float, float, float, float], ...]:
    """The earlier moments of a history, one per whole second back up to APPROACH_LOOKBACK_S where the history
    still has a full TREND_WINDOW before them: (seconds back, metres driven since, speed [m/s], acceleration
    [m/s^2] measured then), the evidence `run_probability` adds for an approach to a red light."""
    out = []
    steps = np.hypot(*np.diff(history[:, :2], axis=0).T)
    for back in range(1, APPROACH_LOOKBACK_S + 1):
        k = int(round(back / h))
        if len(history) < k + TREND_WINDOW:
            break
        out.append((float(back), float(steps[len(steps) - k:].sum()), max(float(history[-1 - k, 3]), 0.0),
                    measured_accel(history[:-k], h)))
    return tuple(out)


def limit_evidence(v0: float, a0: float, leader_gap: float, m: DriverModel) -> float:
    """How far [0, 1] the speed limit is evidence of where a vehicle's speed is heading.

    In traffic (a vehicle ahead within `m.free_headway_s` at the current speed, at least FREE_GAP_MIN)
    the car's speed is set by the traffic, which the leader term models; its own pace is the desired
    speed, so a queue of predictions cannot pull itself up to the limit. On a free road the limit pulls,
    as it does for a car that is measured to accelerate (fully at `m.limit_accel`, 0: off) or that is
    (nearly) standing, for which no own pace is measured.
    """
    if m.free_headway_s <= 0 or v0 < m.standing_speed or leader_gap > max(FREE_GAP_MIN, m.free_headway_s * v0):
        return 1.0
    return min(max(a0, 0.0) / m.limit_accel, 1.0) if m.limit_accel > 0 else 0.0


def stop_reach(v0: float, m: DriverModel) -> float:
    """[m] where a YIELD without a stop target stops: front bumper, standstill gap and braking at `m.yield_decel`."""
    return CAR_FRONT + m.s0 + v0 * v0 / (2.0 * m.yield_decel)


def yield_reach(v0: float, m: DriverModel) -> float:
    """[m] how far ahead a stop line or an obstacle can explain a YIELD: twice the comfortable stopping reach + 10 m."""
    return 2.0 * stop_reach(v0, m) + 10.0


def yield_spot(lanemap: LaneMap, pose: np.ndarray, light_phases=(), reach_m: float = 60.0) -> str:
    """What a YIELD of a car at `pose` (x, y, yaw) would be: "give_way" to others with right of way (on a junction-box
    lane, or within `reach_m` [m] of the first stop line ahead on its lane when that line is unsignalised or its light,
    `light_phases[light_id]`, is GREEN), "red" (that line's light is RED or AMBER: the stop its light explains), or ""
    (no line within reach, or off the map)."""
    lane = lanemap.locate(float(pose[0]), float(pose[1]), float(pose[2]))
    if lane < 0:
        return ""
    if lanemap.lane(lane).intersection_id >= 0:
        return "give_way"
    _, s, _ = lanemap.project(np.asarray(pose[:2], dtype=float)[None], lane_id=lane)
    ahead = sorted((sl.s - float(s[0]), sl.light_id) for sl in lanemap.stop_lines_on(lane) if sl.s > float(s[0]))
    if not ahead or ahead[0][0] >= reach_m:
        return ""
    light = ahead[0][1]
    if not 0 <= light < len(light_phases):
        return "give_way"
    phase = LightPhase(int(light_phases[light]))
    return "red" if phase in (LightPhase.RED, LightPhase.AMBER) else "give_way" if phase == LightPhase.GREEN else ""


def yield_has_reason(lanemap: LaneMap | None, reference: Reference, v0: float, a0: float, h: float,
                     scene: Scene, leader=None) -> bool:
    """Whether the context explains a stop (YIELD) on `reference`: the car is standing or braking, or a stop line,
    a vehicle ahead (`leader`, from `find_leader`) or a pedestrian in its corridor lies within `yield_reach`."""
    m = scene.model
    if v0 < m.standing_speed or a0 <= BRAKING_ACCEL:
        return True
    reach = yield_reach(v0, m)
    if leader is not None and math.isfinite(leader.s[0]) and float(leader.s[0]) - CAR_REAR - CAR_FRONT < reach:
        return True
    return _line_or_pedestrian_within(lanemap, reference, 0.5 + CAR_FRONT, reach, h, scene)


def _line_or_pedestrian_within(lanemap: LaneMap | None, reference: Reference, near: float, reach: float, h: float,
                               scene: Scene) -> bool:
    """Whether a stop line lies between `near` and `reach` [m] along `reference`, or a pedestrian in its corridor
    within `reach`."""
    if lanemap is not None and any(near < s_line < reach for s_line, _, _ in stop_lines_ahead(lanemap, reference)):
        return True
    return float(pedestrian_stop(reference, scene.pedestrians, h)) < reach


HOLD_ACCEL = 0.5  # [m/s^2] a slow car measured speeding up faster than this is starting up, not held (`hold_speed`)


def _pace_explained(lanemap: LaneMap | None, reference: Reference, v0: float, h: float, scene: Scene) -> bool:
    """Whether a stop line, a junction or a pedestrian in the car's corridor lies within `yield_reach` (a slow car's
    pace has a reason in view: a light or junction it waits at, starts from or turns in, a pedestrian it lets pass)."""
    reach = yield_reach(v0, scene.model)
    if lanemap is not None:
        cs = None
        for k, lid in enumerate(reference.lane_ids):
            ln = lanemap.lane(lid)
            if ln.intersection_id == -1:
                continue
            if k == 0:
                return True
            cs = arc_length(reference.points) if cs is None else cs
            if cs[int(np.argmin(np.linalg.norm(reference.points - ln.centerline[0], axis=1)))] < reach:
                return True
    return _line_or_pedestrian_within(lanemap, reference, 0.0, reach, h, scene)


def _shares(p_go: float, split: bool) -> tuple[float, float]:
    """(stopping, going) shares of a stop target the car drives through with chance `p_go`: both when `split` and
    neither is below RUN_SPLIT_MIN, else all to the likelier side."""
    if split and RUN_SPLIT_MIN <= p_go <= 1 - RUN_SPLIT_MIN:
        return 1.0 - p_go, p_go
    return (0.0, 1.0) if p_go >= 0.5 else (1.0, 0.0)


STAND_PAST_M = 1.0  # [m] a car whose front bumper is at most this far over a stop line is standing at it


def _light_release(light: int, scene: Scene) -> float:
    """[s] when a stop at a line of light `light` stops holding (the light's own stop, and a YIELD's there with
    `yield_release`): RED/AMBER when it turns GREEN (`scene.green_in`) plus `green_start_s` (inf without the timing);
    GREEN at once (the light gives no reason to stop there); inf at an unsignalised line."""
    if not 0 <= light < len(scene.light_phases):
        return math.inf
    if LightPhase(int(scene.light_phases[light])) == LightPhase.GREEN:
        return 0.0
    green = scene.green_in[light] if light < len(scene.green_in) else math.inf
    return green + scene.model.green_start_s if math.isfinite(green) else math.inf


def scene_speeds(lanemap: LaneMap | None, reference: Reference, policy: Policy, v0: float, a0: float, n: int,
                 h: float, scene: Scene, leader: Leader | None, speed_limit: bool = True, v_seen: float = 0.0,
                 split: bool = False, past: tuple = ()
                 ) -> list[tuple[float, np.ndarray, tuple[int, ...], tuple[float, ...]]]:
    """Branches (weight, speeds (n,) [m/s] along `reference` from the longitudinal model, the stop ids of the lights
    it stops at, [s] when each of them stops holding: its light turns GREEN (`scene.green_in`) and `green_start_s`
    later the car sets off; inf without the signal timing); one branch, weight 1, unless `split` and the car may
    run a RED line ahead (not for YIELD): then a stopping branch (weight 1 - p_run, `run_probability`) and a running
    one (p_run); likewise each branch splits when a pedestrian is predicted on the path and the car may not stop for
    it (`pedestrian_go_probability`).
    Without `split` every such choice goes to its likelier side. `past` (`approach_samples`) is the earlier
    evidence of the approach to a RED/AMBER line.

    The desired speed blends (`limit_weight` times `limit_evidence`: on a free road, or accelerating, or
    standing) the reference's limit times the model's cruise factor with the vehicle's own pace,
    max(v0 + max(a0, 0) accel_tau_s, `v_seen` the fastest speed of its history, and for a car speeding up the desired
    speed its acceleration shows by the IDM, v0 / (1 - min(a0 / a_max, idm_pace))^(1/4)) (without a limit, or with
    `speed_limit` off: the own pace alone); a car that is not braking is never pulled below its current speed
    by the limit (drivers exceed limits; a file's defaulted limit may be far too low); on a fast road a follower's
    desired speed is at least the one its acceleration at its gap shows through the IDM (`follower_pace`); the curve
    envelope (curvature smoothed over CURVE_SMOOTH_S of travel) caps it except for lane changes; stop
    targets are the RED/AMBER lines the vehicle is expected to stop at, pedestrians in its corridor, and
    for YIELD the next stop line (else a comfortable stop); the vehicle ahead (`leader`, from `find_leader`; None: none) is followed.
    """
    m = scene.model
    limit = reference.speed_limit if speed_limit and math.isfinite(reference.speed_limit) else math.nan
    own = max(v0 + max(a0, 0.0) * m.accel_tau_s, v_seen, 1.0)  # the vehicle's own pace
    if m.idm_pace > 0 and a0 > 0:  # a car speeding up is below its desired speed: invert the IDM's free-road law
        own = max(own, v0 / (1.0 - min(a0 / m.a_max, m.idm_pace)) ** 0.25)
    gap = math.inf if leader is None or not math.isfinite(leader.s[0]) else float(leader.s[0]) - CAR_REAR - CAR_FRONT
    share = m.limit_weight * limit_evidence(v0, a0, gap, m)
    if m.pace_accel > 0 and a0 > 0:  # a car still speeding up has not reached its pace: the limit is the better target
        share += (1.0 - share) * min(a0 / m.pace_accel, 1.0)
    if max(v0, v_seen) < m.pace_min_speed:  # no own pace measured yet: the limit is the only evidence
        share = 1.0
    cruise = share * limit * m.cruise_factor + (1.0 - share) * own if math.isfinite(limit) else own
    # A car at or above its limit target is not pulled down by it (nor by an unknown limit) unless it is measured to
    # brake: the floor comes down with the braking beyond 0.5 m/s^2 (continuously: a measured acceleration near
    # -0.5 is often the tracker's noise at highway speeds, and a hard switch there dropped the target by 8 m/s).
    cruise = max(cruise, v0 + min(a0 + 0.5, 0.0) * BRAKE_FLOOR_S)
    if leader is not None and limit >= m.hold_fast_limit:  # a follower on a fast road (nan: an unknown limit is not)
        cruise = max(cruise, follower_pace(v0, a0, gap, v0 - float(leader.v[0]), limit, m))
    hold = m.hold_speed_fast if m.hold_speed_fast > 0 and limit >= m.hold_fast_limit else m.hold_speed  # nan: not fast
    if hold > 0 and v0 < hold and a0 < HOLD_ACCEL and leader is None and policy != Policy.YIELD \
            and not _pace_explained(lanemap, reference, v0, h, scene):
        cruise = v0
    if policy in (Policy.LANE_CHANGE_LEFT, Policy.LANE_CHANGE_RIGHT):  # a blend's curvature is not a road's
        def v_free(s):
            return cruise
    else:
        cs, env = curve_envelope(reference.points, max(4.0, CURVE_SMOOTH_S * v0))

        def v_free(s):
            return min(cruise, float(np.interp(s, cs, env)))
    # Light branches (weight, stop targets, stop ids): a RED line the car may run or stop at splits it in two.
    branches: list[tuple[float, list[float], list[int], list[float]]] = [(1.0, [], [], [])]
    if lanemap is not None:
        lines = stop_lines_ahead(lanemap, reference)
        runs = False  # the kinematics say the car goes through a RED/AMBER line ahead
        going = True  # the branch that has run every line so far is still open
        for s_line, sid, light in lines:
            if not going or not 0 <= light < len(scene.light_phases):
                continue
            phase = LightPhase(int(scene.light_phases[light]))
            if phase not in (LightPhase.RED, LightPhase.AMBER):
                continue
            w_go = branches[-1][0]
            age = scene.light_ages[light] if light < len(scene.light_ages) else math.inf
            p_stop, p_run = _shares(run_probability(s_line - CAR_FRONT, v0, a0, phase, m, age, past),
                                    split and policy != Policy.YIELD and len(branches) == 1)
            runs = runs or p_run > 0
            if scene.turn_run_speed and split and p_run and policy in (Policy.TURN_LEFT, Policy.TURN_RIGHT):
                # running the line into a turn still needs the braking for the turn: the run branch is weighed by it
                p_run *= max(turn_speed_likelihood(reference, v0, a0, m), 1e-9)  # never 0: the branches keep their shares
                if not p_stop:  # the whole mode runs the line
                    branches[-1] = (w_go * p_run, *branches[-1][1:])
            release = _light_release(light, scene)  # SPaT: it turns GREEN then
            if p_stop and p_run:
                branches = [(w_go * p_stop, [s_line], [sid], [release]), (w_go * p_run, [], [], [])]
            elif p_stop:
                branches[-1] = (w_go, [s_line], [sid], [release])
                going = False
        # A YIELD guess from the network stops at the next line, unless the car is measured to be running the
        # light there (no braking although it would already need more than run_decel): the kinematic evidence
        # about that stop outweighs a network that has learned "red light ahead -> stop".
        if policy == Policy.YIELD and not (runs and not branches[0][1]):
            ahead = [s_line for s_line, _, _ in lines if s_line > CAR_FRONT + 0.5]
            reach = yield_reach(v0, m)
            branches[0][1].append(ahead[0] if ahead and ahead[0] < reach else stop_reach(v0, m))
            # the line it stops at, or stands at (front bumper at most STAND_PAST_M over it), decides the release
            at = [light for s_line, _, light in lines if CAR_FRONT - STAND_PAST_M < s_line < reach]
            branches[0][3].append(_light_release(at[0], scene) if at and scene.yield_release else math.inf)
    s_ped, who = pedestrian_hit(reference, scene.pedestrians, h)
    if math.isfinite(s_ped):  # a pedestrian on the path: stop for it, or (weighed on the braking) drive on
        age = scene.pedestrian_ages.get(who, math.inf)
        p_stop, p_go = _shares(0.0 if policy == Policy.YIELD else
                               pedestrian_go_probability(s_ped - 1.0 - CAR_FRONT, v0, a0, m, age), split)
        branches = ([(w * p_stop, t + [s_ped - 1.0], ids, r + [math.inf]) for w, t, ids, r in branches] if p_stop
                    else []) + ([(w * p_go, t, ids, r) for w, t, ids, r in branches] if p_go else [])
    t_gap = s0_lead = None
    scale = 1.0
    if leader is not None:
        dv, v_des = v0 - float(leader.v[0]), v_free(0.0)
        t_gap, s0_lead = accepted_headway(v0, a0, gap, dv, v_des, m), standstill_gap(v0, a0, gap, m)
        if limit >= m.hold_fast_limit and v0 >= m.hold_fast_limit:  # a fast road at free-flow speed (nan: not fast)
            scale = closing_scale(v0, a0, gap, dv, v_des, m)
    if policy == Policy.TURN_LEFT:  # a left turn gives way to oncoming traffic
        leader = nearer_leader(leader, left_turn_wait(lanemap, reference, scene.vehicles, n, h, m))
    return [(w, idm_rollout(v0, a0, n, h, v_free, targets, leader, m, t_gap, s0_lead,
                            rel if any(math.isfinite(x) for x in rel) else None, scale), tuple(ids),
             tuple(rel[:len(ids)]))
            for w, targets, ids, rel in branches]


def interpret(
    lanemap: LaneMap | None,
    history: np.ndarray,
    probs: np.ndarray | None,
    n: int = 40,
    h: float = FRAME_DT,
    all_references: bool = False,
    speed_limit: bool = True,
    scene: Scene | None = None,
) -> Interpretation:
    """Turn the policy distribution into the initial guess of the optimization.

    Prunes the policies the map does not offer at the pose, takes the most likely remaining one,
    and samples N points along its reference line with the velocity-trend speed profile (YIELD:
    decelerating to a stop at the next stop line, or at a comfortable rate).

    Args:
        lanemap: the road map, or None (a straight reference along the heading, FORWARD only).
        history: (T_obs, 4) rows (x, y, yaw, v), oldest first.
        probs: (6,) policy probabilities indexed by Policy, or None for FORWARD.
        n: number of trajectory points N.
        h: step between points [s].
        all_references: also build the reference line of every feasible policy (multimodal output).
        speed_limit: cap the speeds at the reference's speed limit (off: the velocity trend alone).
        scene: lights, other vehicles and pedestrians for the longitudinal model (None: an empty road).

    Raises:
        ValueError: on a bad history or probability vector.
    """
    it = interpret_modes(lanemap, history, probs, n, h, all_references, speed_limit, scene, gate=True, max_modes=1)
    return it[0]


def interpret_modes(
    lanemap: LaneMap | None,
    history: np.ndarray,
    probs: np.ndarray | None,
    n: int = 40,
    h: float = FRAME_DT,
    all_references: bool = False,
    speed_limit: bool = True,
    scene: Scene | None = None,
    gate: bool = False,
    max_modes: int = 3,
    min_prob: float = 0.1,
) -> list[Interpretation]:
    """One interpretation per likely feasible policy (the modes), most likely first; without `gate`, a mode whose car
    may run a RED line ahead comes as two, stopping (weight x (1 - p_run)) then running (weight x p_run).

    With `gate` the single most likely policy must clear MIN_POLICY_PROB (else FORWARD), as `interpret`;
    without it every feasible policy of at least `min_prob` (renormalised) becomes a mode, up to
    `max_modes`, and `Interpretation.candidates[k].probability` of mode k is its weight. Arguments as
    `interpret`.
    """
    hist = validate_history(history, min_frames=1)
    if probs is None:
        probs = np.eye(N_POLICIES)[Policy.FORWARD]
    probs = np.asarray(probs, dtype=float)
    if probs.shape != (N_POLICIES,) or not np.all(np.isfinite(probs)) or np.any(probs < 0):
        raise ValueError(f"probs = {probs!r}; expected ({N_POLICIES},) finite non-negative probabilities")
    pose = hist[-1, :3]
    v_trend = velocity_trend(hist, n, h)
    v0 = max(float(hist[-1, 3]), 0.0)
    a0 = measured_accel(hist, h)
    length = max(20.0, float(v_trend.max(initial=0.0)) * n * h + 15.0, v0 * n * h + 15.0)
    feasible = [Policy.FORWARD] if lanemap is None else lanemap.feasible_policies(*pose, siblings=SIBLINGS)
    refs: dict[Policy, Reference | None] = {}
    leaders: dict[int, object] = {}
    scene = scene or Scene()
    past = approach_samples(hist, h) if scene.model.approach_evidence > 0 else ()

    def ref_of(q: Policy) -> Reference | None:
        if q not in refs:
            same = {Policy.FORWARD: Policy.YIELD, Policy.YIELD: Policy.FORWARD}.get(q)  # one lane-following line
            if same in refs and refs[same] is not None:
                refs[q] = replace(refs[same], policy=q)
            else:
                refs[q] = straight_reference(pose, length) if lanemap is None else lanemap.reference_line(
                    *pose, q, length, speed=v0, siblings=SIBLINGS)
        return refs[q]

    stacked: list = []  # the other vehicles stacked once for all references (`stack_tracks`)

    def leader_of(ref: Reference):
        if id(ref.points) not in leaders:  # keyed by the line itself: FORWARD and YIELD share it
            if not stacked:
                stacked.append(stack_tracks(scene.vehicles, n))
            leaders[id(ref.points)] = find_leader(ref, stacked[0], n, h)
        return leaders[id(ref.points)]

    if YIELD_NEEDS_REASON and Policy.YIELD in feasible and probs[Policy.YIELD] > 0:
        ref = ref_of(Policy.YIELD) or ref_of(Policy.FORWARD) or straight_reference(pose, length)
        if not yield_has_reason(lanemap, ref, v0, a0, h, scene, leader_of(ref)):
            if Policy.FORWARD in feasible:  # the same lane at its pace; else renormalised over the others
                probs = probs.copy()
                probs[Policy.FORWARD] += probs[Policy.YIELD]
            feasible = [q for q in feasible if q != Policy.YIELD]
    if scene.turn_speed and lanemap is not None:
        turns = [q for q in (Policy.TURN_LEFT, Policy.TURN_RIGHT) if q in feasible and probs[q] > 0]
        if turns:
            probs = probs.copy()
            for q in turns:
                if (ref := ref_of(q)) is not None:
                    probs[q] *= turn_speed_likelihood(ref, v0, a0, scene.model)
    order = sorted(feasible, key=lambda q: (-probs[q], int(q)))

    usable = [q for q in order if ref_of(q) is not None] if not gate else []
    chosen = usable[0] if usable else next((q for q in order if ref_of(q) is not None), Policy.FORWARD)
    if gate and chosen != Policy.FORWARD and probs[chosen] < MIN_POLICY_PROB.get(chosen, 0.0) * float(sum(probs[q] for q in feasible)):
        chosen = Policy.FORWARD  # a weakly anticipated maneuver: keep the lane
    if all_references:
        for q in order:
            ref_of(q)
    kept = [q for q in order if not (q in refs and refs[q] is None)]  # built and empty: pruned too
    total = float(sum(probs[q] for q in kept))
    candidates = tuple(
        InterpretedPolicy(q, float(probs[q] / total) if total > 0 else 1.0 / len(kept), refs.get(q)) for q in kept
    )
    weight = {c.policy: c.probability for c in candidates}
    modes = [chosen] + [q for q in usable[1:] if weight.get(q, 0.0) >= min_prob][: max_modes - 1]
    out = []
    for q in modes:
        reference = ref_of(q)
        if reference is None:  # no lane at all: drive straight
            reference = straight_reference(pose, length)
        lead = reference
        if scene.lane_change_leader and lanemap is not None and q in (Policy.LANE_CHANGE_LEFT, Policy.LANE_CHANGE_RIGHT):
            lead = lanemap.target_lane_line(*pose, q, length) or reference  # not the car it pulls out to pass
        branches = scene_speeds(lanemap, reference, q, v0, a0, n, h, scene, leader_of(lead), speed_limit,
                                v_seen=float(np.max(hist[:, 3])), split=not gate, past=past)
        for share, speeds, stop_ids, stop_release in branches:
            guess, tangent = trajectory_along(reference, pose, speeds, v0, h)
            step = np.hypot(*np.diff(np.concatenate([pose[None, :2], guess]), axis=0).T) / h
            v_des = step[:, None] * tangent  # the guess's own finite-difference speed: f_v(guess) ~ 0
            out.append(Interpretation(policy=q, reference=reference, guess=guess, speeds=speeds, v_des=v_des,
                                      v_trend=v_trend, candidates=candidates, stop_ids=stop_ids,
                                      weight=weight.get(q, 1.0) * share, stop_release=stop_release))
    return out
