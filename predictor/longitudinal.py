"""Longitudinal context reasoning: the speed profile along a reference from the scene (leader, lights, pedestrians).

A vehicle's speed over the horizon is predicted with the Intelligent Driver Model (Treiber, Hennecke &
Helbing 2000) rolled out along its reference line, with every hazard of the scene entered as a leader:

    a = a_max [1 - (v / v_free(s))^4 - (s*(v, dv) / gap)^2],   s* = s0 + v T + v dv / (2 sqrt(a_max b)),

where v_free(s) is the desired speed at arc length s (a blend of the lane's speed limit times
`cruise_factor` and the fastest speed the vehicle was seen driving, which carries its own pace; capped by
the comfortable curve speed), and the gap is measured bumper to bumper to

- the vehicle ahead on the reference (its predicted positions, projected onto the reference),
- a stop line whose light is RED or AMBER, when the vehicle is expected to stop there (see `stops_at`:
  velocity dependent, as the paper's red-light term: a fast car close to the line goes through),
- a pedestrian who is, or within the look-ahead will be, in the corridor of the reference,
- the stop target of a YIELD policy.

The measured acceleration carries over at the start and fades with `accel_tau_s`, so a braking car
keeps braking and a car pulling away keeps pulling away. The parameters are a `DriverModel`; the
defaults are the values fitted on training towns (`trajpred fit-weights`, see the README).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from predictor.base import Tracks, stack_tracks
from sim.geometry import heading_gap
from sim.lanemap import LaneMap, Reference, arc_length
from sim.types import LightPhase

CAR_FRONT = 3.5  # [m] rear axle to front bumper of a car (length 4.5 m, rear overhang 1.0 m)
CAR_REAR = 1.0  # [m] rear axle to rear bumper
PED_CORRIDOR = 2.6  # [m] half-width of the corridor in which a walking pedestrian blocks the path
PED_STANDING_CLEARANCE = 1.3  # [m] a standing pedestrian blocks only the car body's own corridor
PED_LOOK_S = 3.0  # [s] how far ahead a pedestrian's walk is checked against the path
FREE_DECEL = 4.0  # [m/s^2] the hardest braking towards a lower desired speed (a curve, a lower limit)
ENVELOPE_TAU_S = 0.5  # [s] time constant with which a car above its desired speed comes down to it
LEADER_HALF_WIDTH = 1.7  # [m] a vehicle this close to the reference, heading along it, is followed
OVERLAP_M = 0.5  # [m] a vehicle overlapping the ego along the reference by more than this is beside it, not ahead
LEADER_EXTEND_M = 200.0  # [m] a leader's track is projected onto the reference extended straight this far past its end


@dataclass(frozen=True)
class DriverModel:
    """Parameters of the longitudinal model (units in the comments); fitted on training towns."""

    cruise_factor: float = 1.0  # [-] desired speed / speed limit
    limit_weight: float = 0.5  # [-] share of the limit-based desired speed; the rest is the fastest speed observed
    a_max: float = 1.5  # [m/s^2] IDM acceleration
    b_comf: float = 2.5  # [m/s^2] IDM comfortable deceleration
    headway_s: float = 1.5  # [s] desired time headway
    s0: float = 2.0  # [m] standstill bumper gap
    accel_tau_s: float = 1.0  # [s] the measured acceleration fades with this time constant
    run_decel: float = 2.5  # [m/s^2] a car not yet braking that would need more than this to stop runs the light
    run_prior: float = 0.0  # [-] prior chance that a car drives through a RED line or past a pedestrian on its path
    #                          (0: the hard `run_decel` rule at lights, always a stop for pedestrians)
    run_sigma: float = 1.0  # [m/s^2] spread of the measured acceleration about each hypothesis (stop / run)
    stop_decel_max: float = 6.0  # [m/s^2] a red light needing more than this to stop is always run
    yield_decel: float = 2.5  # [m/s^2] YIELD without a stop target: decelerate at this rate
    max_decel: float = 8.0  # [m/s^2] the hardest braking predicted
    free_headway_s: float = 0.0  # [s] a leader farther than this headway leaves the road free (0: always free)
    limit_accel: float = 0.0  # [m/s^2] in traffic, measured acceleration at which the limit fully pulls (0: never)
    standing_speed: float = 2.0  # [m/s] below this the limit pulls regardless (no own pace is measured)
    pace_accel: float = 0.0  # [m/s^2] a car measured speeding up at this rate is below its own pace: the limit
    #                          fully sets its desired speed (linear below; 0: the fitted blend regardless)
    gap_accept_s: float = 0.0  # [s] a left turn waits at the junction entry while oncoming traffic would reach the
    #                            junction within this time (the critical gap; 0: left turns never wait)
    headway_min_s: float = 0.0  # [s] a steady follower's headway is calibrated down to what it is measured to accept,
    #                             not below this (0: the fixed `headway_s`; see `accepted_headway`)
    reaction_s: float = 0.0  # [s] a stop target (a light's stop phase, a pedestrian reaching the road) younger than
    #                          this gives no evidence yet: the driver cannot have started braking (0: always evidence)
    approach_evidence: float = 0.0  # [-] weight of each earlier second of the approach to a RED/AMBER line in the
    #                                 run-or-stop evidence (`run_probability`'s `past`; 0: the current braking alone)
    hard_brake: float = 0.0  # [m/s^2] a car faster than `hard_brake_speed` braking harder than this with no leader and
    #                          no stop target in view keeps braking: its measured deceleration fades with
    #                          `hard_brake_tau_s` instead of `accel_tau_s` (at speed, a hard brake answers something
    #                          ahead out of view; a slow car braking hard is stopping or turning, which the modes
    #                          and stop targets explain; 0: off)
    hard_brake_tau_s: float = 2.0  # [s]
    hard_brake_speed: float = 0.0  # [m/s]
    stand_calibrate_speed: float = 0.0  # [m/s] a follower slower than this keeps the standstill gap it is measured to
    #                                     stand at (`standstill_gap`; 0: never calibrated)
    hold_speed: float = 0.0  # [m/s] a car slower than this, not speeding up, with nothing in view that explains its
    #                          pace (no leader; no stop line, junction or pedestrian within `yield_reach`) keeps it:
    #                          something out of view holds it (0: off; the limit pulls it up)
    hold_speed_fast: float = 0.0  # [m/s] `hold_speed` on a fast road (limit >= `hold_fast_limit`): there a car this
    #                               slow with nothing in view is in traffic that is out of view (a queue, congestion
    #                               downstream); in town a slow car with nothing in view is leaving a junction or a
    #                               turn, and speeds up (0: `hold_speed` everywhere)
    hold_fast_limit: float = 20.0  # [m/s] speed limit from which a road is fast (72 km/h: above every town street)
    pace_min_speed: float = 0.0  # [m/s] a car that has not been this fast in its whole history (a car waiting or
    #                              starting up) shows no pace of its own: the limit alone sets its desired speed (0: off)
    idm_pace: float = 0.0  # [-] a car speeding up shows its desired speed through the IDM's free-road law: a measured
    #                        a0 > 0 at speed v gives v / (1 - a0 / a_max)^(1/4), with a0 / a_max taken up to this
    #                        ratio (0: off; see `scene_speeds`)
    closing_scale_min: float = 0.0  # [-] on a fast road (limit >= `hold_fast_limit`) at free-flow speed (the car at
    #                                 least `hold_fast_limit` fast: in a slow queue a follower that has not braked yet
    #                                 has mostly not reacted yet), a follower closing in on its
    #                                 leader (faster by more than CALIBRATE_DV) that brakes less than the IDM asks at
    #                                 its gap accepts a shorter desired gap: the IDM's s* - s0 (headway and approach
    #                                 terms) is scaled down to what its measured acceleration shows, not below this
    #                                 factor (0: off; see `closing_scale`)
    follow_pace: float = 0.0  # [-] on a fast road (limit >= `hold_fast_limit`), a follower's desired speed is the one
    #                           with which the IDM reproduces its measured acceleration at its gap (`follower_pace`): a
    #                           car held back by a slower leader would drive faster; the IDM's share a0 / a_max +
    #                           (s* / gap)^2 is taken up to this ratio (0: off, its own pace as for a free car)
    green_start_s: float = 0.5  # [s] a car held at a RED line sets off this long after its light turns GREEN (with the
    #                             signal timing, `Scene.green_in`; a driver's reaction to the green)

    def __post_init__(self) -> None:
        for name, v in self.__dict__.items():
            if not (isinstance(v, (int, float)) and math.isfinite(v) and (v > 0 or (v == 0 and name in ("limit_accel", "free_headway_s", "run_prior", "reaction_s", "headway_min_s", "pace_accel", "gap_accept_s", "approach_evidence", "stand_calibrate_speed", "hard_brake", "hard_brake_speed", "hold_speed", "hold_speed_fast", "pace_min_speed", "idm_pace", "closing_scale_min", "follow_pace")))):
                raise ValueError(f"DriverModel.{name} = {v!r}; expected a finite value > 0")
        if self.run_prior >= 1:
            raise ValueError(f"DriverModel.run_prior = {self.run_prior!r}; expected a probability in [0, 1)")
        if self.closing_scale_min > 1:
            raise ValueError(f"DriverModel.closing_scale_min = {self.closing_scale_min!r}; expected a factor in [0, 1]")
        if self.follow_pace >= 1:
            raise ValueError(f"DriverModel.follow_pace = {self.follow_pace!r}; expected a ratio in [0, 1)")
        if self.idm_pace >= 1:
            raise ValueError(f"DriverModel.idm_pace = {self.idm_pace!r}; expected a ratio in [0, 1)")
        if self.limit_weight > 1:
            raise ValueError(f"DriverModel.limit_weight = {self.limit_weight!r}; expected a share in (0, 1]")


@dataclass(frozen=True)
class Leader:
    """A vehicle ahead on the reference: arc length of its rear axle (N,) [m] and speed (N,) [m/s] per step."""

    s: np.ndarray
    v: np.ndarray


def project_track(ref_points: np.ndarray, cs: np.ndarray, track: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Arc length (K,) [m] and unsigned lateral distance (K,) [m] of points (K, 2) on a reference polyline."""
    a = ref_points[:-1]
    ex, ey = ref_points[1:, 0] - a[:, 0], ref_points[1:, 1] - a[:, 1]
    ee = np.maximum(ex * ex + ey * ey, 1e-12)
    rx, ry = track[:, 0, None] - a[None, :, 0], track[:, 1, None] - a[None, :, 1]  # (K, segments), x and y apart
    t = np.clip((rx * ex + ry * ey) / ee, 0.0, 1.0)
    dx, dy = rx - t * ex, ry - t * ey
    d2 = dx * dx + dy * dy
    k = np.argmin(d2, axis=1)
    kk = np.arange(len(track))
    return cs[k] + t[kk, k] * np.sqrt(ee[k]), np.sqrt(d2[kk, k])


def find_leader(reference: Reference, tracks: dict[int, np.ndarray] | Tracks, n: int, h: float) -> Leader | None:
    """The nearest vehicle ahead whose predicted track (row k at t + (k+1) h) runs along the reference.

    `tracks` is {id: track} or, for many references against the same vehicles, their `stack_tracks(tracks, n)`.
    """
    if len(reference.points) < 2:
        return None
    cs = arc_length(reference.points)
    # The reference extended straight beyond its end, so that a leader driving past the end keeps its speed (a
    # projection clamped to the end point would make it stand there, a phantom stop for the follower).
    tail = reference.points[-1] - reference.points[-2]
    pts = np.vstack([reference.points, reference.points[-1] + LEADER_EXTEND_M * tail / max(float(np.hypot(*tail)), 1e-9)])
    cs_ext = arc_length(pts)
    cands = (tracks if isinstance(tracks, Tracks) else stack_tracks(tracks, n)).points
    # Only a first point within LEADER_HALF_WIDTH of the line can lead; the line's bounding box, widened by more
    # than that, leaves out the vehicles farther away before any projection (the same leader, less work).
    lo, hi = pts.min(axis=0) - (LEADER_HALF_WIDTH + 0.5), pts.max(axis=0) + (LEADER_HALF_WIDTH + 0.5)
    first = cands[:, 0]
    cands = cands[np.all((first >= lo) & (first <= hi), axis=1)]
    if not len(cands):
        return None
    s0, lat0 = project_track(pts, cs_ext, cands[:, 0])  # every first point in one call (rows independent)
    # ahead of the ego and not overlapping it along the path (an overlapping car is beside it, in the next lane)
    ahead = (lat0 < LEADER_HALF_WIDTH) & (CAR_REAR + CAR_FRONT - OVERLAP_M <= s0) & (s0 < cs[-1] - 1.0)
    if not ahead.any():
        return None
    k, m = int(ahead.sum()), cands.shape[1]
    s_all, lat_all = (a.reshape(k, m) for a in project_track(pts, cs_ext, cands[ahead].reshape(-1, 2)))
    best = None
    for s_first, s_tr, lat_tr in zip(s0[ahead], s_all, lat_all):
        if s_tr[-1] < s_tr[0] - 1.0:  # moving against the reference: oncoming, not a leader
            continue
        if best is None or s_first < best[0]:
            on = lat_tr < LEADER_HALF_WIDTH + 1.0  # leaving the reference: it no longer leads
            s_led = np.where(on, np.maximum.accumulate(s_tr), np.inf)
            v = np.diff(np.concatenate([[s_tr[0]], s_tr])) / h
            v[0] = v[1] if len(v) > 1 else v[0]
            best = (float(s_first), Leader(s=s_led, v=np.maximum(v, 0.0)))
    return None if best is None else best[1]


def stop_lines_ahead(lanemap: LaneMap, reference: Reference) -> list[tuple[float, int, int]]:
    """(arc length [m] along the reference, stop_id, light_id) of every stop line on the reference's lanes."""
    cs = arc_length(reference.points)
    out = []
    for lid in reference.lane_ids:
        for sl in lanemap.stop_lines_on(lid):
            p = lanemap.frenet_to_xy(lid, np.array([sl.s]), np.array([0.0]))[0]
            k = int(np.argmin(np.linalg.norm(reference.points - p, axis=1)))
            if np.linalg.norm(reference.points[k] - p) < 2.0 and cs[k] > 0.5:
                out.append((float(cs[k]), int(sl.stop_id), int(sl.light_id)))
    return sorted(set(out))


def run_probability(gap: float, v: float, accel: float, phase: LightPhase, m: DriverModel,
                    age: float = math.inf, past: tuple = ()) -> float:
    """Chance [0, 1] that a car `gap` [m] (front bumper) before a RED/AMBER line at speed `v`, accelerating at
    `accel` [m/s^2], drives through it.

    Velocity dependent, as the paper's red-light term: the deceleration needed, need = v^2 / (2 gap), decides.
    On AMBER a car that cannot stop comfortably (need > b_comf) goes through; on RED one that would need more
    than `stop_decel_max`. Otherwise, with `m.run_prior` 0 the hard rules: AMBER stops, RED runs when it is not
    braking (accel > -need / 2) although it would already need more than `run_decel`. With a prior > 0, Bayes' rule on
    the measured acceleration: a stopping car brakes at about -need, a running one at about 0, both with spread
    `run_sigma`, so log odds(run) = logit(run_prior) + need (2 accel + need) / (2 run_sigma^2); far from the
    line (need ~ 0) the prior stays, a car that should be braking hard but is not is running. A stop phase seen
    for less than `m.reaction_s` (`age` [s], inf: unknown, taken as old) gives no evidence: the prior decides.
    `past` (`approach_samples`: (seconds back, metres driven since, speed, acceleration) per earlier second) adds the
    same log-likelihood ratio of each earlier moment of the approach at which the phase had already been seen for
    the reaction time, weighted by `m.approach_evidence`: a car that has kept its speed all along the approach
    to a red light is more surely running it than one measured once.
    """
    if v < 0.5:
        return 0.0
    need = needed_decel(gap, v)
    if phase == LightPhase.AMBER:
        if need > m.b_comf or m.run_prior <= 0.0:
            return float(need > m.b_comf)
        return go_probability(need, accel, m.run_prior, m.run_sigma, age >= m.reaction_s,
                              _approach_log_odds(gap, past, m, age))
    if need > m.stop_decel_max:
        return 1.0
    if m.run_prior <= 0.0:
        return float(need > m.run_decel and accel > -0.5 * need)
    return go_probability(need, accel, m.run_prior, m.run_sigma, age >= m.reaction_s, _approach_log_odds(gap, past, m, age))


def _approach_log_odds(gap: float, past: tuple, m: DriverModel, age: float) -> float:
    """`m.approach_evidence` x the summed run-vs-stop log-likelihood ratios of the earlier moments of `past` at which
    the stop phase had been seen for at least the reaction time (`run_probability`)."""
    if m.approach_evidence <= 0.0 or not past:
        return 0.0
    total = 0.0
    for back, driven, v, a in past:
        if back + m.reaction_s > age or v < 0.5:
            continue
        total += _run_log_ratio(needed_decel(gap + driven, v), a, m.run_sigma)
    return m.approach_evidence * total


def needed_decel(gap: float, v: float) -> float:
    """[m/s^2] the constant deceleration that stops a car at speed `v` [m/s] within `gap` [m] (less a 0.5 m margin)."""
    return v * v / (2.0 * max(gap - 0.5, 0.1))


def go_probability(need: float, accel: float, prior: float, sigma: float, evidence: bool = True,
                   extra: float = 0.0) -> float:
    """Chance that a car does not stop at a target that needs `need` [m/s^2] of braking, measured accelerating at
    `accel` [m/s^2]: Bayes' rule with `prior`, a stopping car braking at about -need and a going one at about 0,
    both with spread `sigma`: log odds = logit(prior) + need (2 accel + need) / (2 sigma^2) (+ `extra`, earlier
    evidence). Without `evidence` (a target too new for the driver to have reacted) the prior alone."""
    z = math.log(prior / (1.0 - prior)) + (_run_log_ratio(need, accel, sigma) + extra if evidence else 0.0)
    return 1.0 / (1.0 + math.exp(-min(max(z, -50.0), 50.0)))


def _run_log_ratio(need: float, accel: float, sigma: float) -> float:
    """log p(accel | going, ~0) - log p(accel | stopping, ~-need), both Gaussian with spread `sigma` [m/s^2]."""
    return need * (2.0 * accel + need) / (2.0 * sigma ** 2)


def pedestrian_go_probability(gap: float, v: float, accel: float, m: DriverModel, age: float = math.inf) -> float:
    """Chance that a car `gap` [m] (front bumper) before a pedestrian predicted on its path drives on instead of
    stopping (`go_probability` with `m.run_prior` and `m.run_sigma`, no evidence while the pedestrian has reached
    the road for less than `m.reaction_s`, `age` [s]; prior 0: it stops)."""
    if v < 0.5 or m.run_prior <= 0.0:
        return 0.0
    return go_probability(needed_decel(gap, v), accel, m.run_prior, m.run_sigma, age >= m.reaction_s)


def stops_at(gap: float, v: float, accel: float, phase: LightPhase, m: DriverModel) -> bool:
    """Whether a car `gap` [m] before a RED/AMBER line at speed `v`, accelerating at `accel`, is more likely to stop
    there than to drive through (`run_probability` < 1/2)."""
    return run_probability(gap, v, accel, phase, m) < 0.5


def pedestrian_stop(reference: Reference, pedestrians: dict[int, np.ndarray], h: float) -> float:
    """Arc length [m] of the first point of the reference that a pedestrian occupies within PED_LOOK_S; inf if none.

    `pedestrians[j]` is pedestrian j's predicted positions (K, 2), row k at t + (k + 1) h, and row -1 now.
    """
    return pedestrian_hit(reference, pedestrians, h)[0]


def pedestrian_hit(reference: Reference, pedestrians: dict[int, np.ndarray], h: float) -> tuple[float, int]:
    """(`pedestrian_stop`'s arc length [m], the id of that pedestrian); (inf, -1) if none."""
    pts = reference.points
    best, who = math.inf, -1
    if not pedestrians or len(pts) < 2:
        return best, who
    cs = arc_length(pts)
    k_look = max(1, int(round(PED_LOOK_S / h)))
    for aid in sorted(pedestrians):
        tr = np.asarray(pedestrians[aid], dtype=float)
        if tr.ndim != 2 or tr.shape[1] != 2 or not np.isfinite(tr).all():
            continue
        s, lat = project_track(pts, cs, tr[: k_look + 1])
        walking = np.linalg.norm(tr[min(k_look, len(tr) - 1)] - tr[0]) > 0.3 * PED_LOOK_S
        corridor = PED_CORRIDOR if walking else PED_STANDING_CLEARANCE  # one waiting at the kerb blocks no one
        on = (lat < corridor) & (s > 0.0) & (s < cs[-1] - 1.0)
        if on.any() and float(s[on].min()) < best:
            best, who = float(s[on].min()), int(aid)
    return best, who


JUNCTION_NEAR_M = 9.0  # [m] an oncoming car this close to the junction centre blocks a left turn
ONCOMING_RANGE_M = 60.0  # [m] oncoming cars farther from the junction centre are not considered
ONCOMING_HEADING = 2.4  # [rad] a car heading at least this far from the approach's heading is oncoming
LEFT_WAIT_REACH_M = 30.0  # [m] a junction entry farther ahead than this is not waited at yet


def _junction_centres(lanemap: LaneMap) -> dict[int, np.ndarray]:
    """Centre [m] (2,) of each junction: the mean of its connector lanes' centre-line points (kept by the map)."""
    def build(lm: LaneMap) -> dict[int, np.ndarray]:
        pts: dict[int, list] = {}
        for ln in lm.lanes:
            if ln.intersection_id != -1:
                pts.setdefault(ln.intersection_id, []).append(ln.centerline)
        return {k: np.concatenate(v).mean(axis=0) for k, v in pts.items()}
    return lanemap.derived(("longitudinal", "junction_centres"), build)


def left_turn_wait(lanemap: LaneMap | None, reference: Reference, vehicles: dict[int, np.ndarray], n: int, h: float,
                   m: DriverModel) -> Leader | None:
    """A standing virtual leader at the entry of the left-turn connector ahead for the steps while oncoming traffic
    blocks the turn (gap acceptance): an oncoming car (heading at least ONCOMING_HEADING from the approach) within
    JUNCTION_NEAR_M of the junction centre, or approaching it from within ONCOMING_RANGE_M and arriving in less than
    `m.gap_accept_s`; its predicted track (row k at t + (k + 1) h) says when. None when the reference makes no left
    turn within LEFT_WAIT_REACH_M, the car is already on the connector, the model's gap_accept_s is 0 or nothing
    blocks the turn within the horizon."""
    if lanemap is None or m.gap_accept_s <= 0 or not vehicles or len(reference.points) < 2:
        return None
    conn = next((lanemap.lane(i) for i in reference.lane_ids if lanemap.lane(i).intersection_id != -1), None)
    if conn is None:
        return None
    cs = arc_length(reference.points)
    k_in = int(np.argmin(np.linalg.norm(reference.points - conn.centerline[0], axis=1)))
    s_entry = float(cs[k_in])
    if not CAR_FRONT - 0.5 < s_entry < LEFT_WAIT_REACH_M + CAR_FRONT:
        return None
    d = reference.points[k_in] - reference.points[max(k_in - 2, 0)]
    approach = math.atan2(d[1], d[0])
    centre = _junction_centres(lanemap)[conn.intersection_id]
    blocked = np.zeros(n, dtype=bool)
    full, short = [], []  # tracks of the whole horizon are judged together, (rare) shorter ones on their own
    for aid in sorted(vehicles):
        tr = np.asarray(vehicles[aid], dtype=float)[:n]
        if tr.ndim != 2 or len(tr) < 2 or not np.isfinite(tr).all():
            continue
        (full if len(tr) == n else short).append(tr)
    for tr in ([np.stack(full)] if full else []) + [t[None] for t in short]:  # (V, steps, 2)
        vel = np.gradient(tr, h, axis=1)
        speed = np.linalg.norm(vel, axis=-1)
        yaw = np.arctan2(vel[..., 1], vel[..., 0])
        rel = centre - tr
        dist = np.linalg.norm(rel, axis=-1)
        oncoming = (heading_gap(yaw, approach) >= ONCOMING_HEADING) & (speed > 0.5)
        arriving = (dist < ONCOMING_RANGE_M) & (np.sum(rel * vel, axis=-1) > 0) & (
            (dist - JUNCTION_NEAR_M) / np.maximum(speed, 0.5) < m.gap_accept_s)
        blocked[: tr.shape[1]] |= (oncoming & ((dist < JUNCTION_NEAR_M) | arriving)).any(axis=0)
    if not blocked.any():
        return None
    s = np.where(blocked, s_entry + CAR_REAR, math.inf)
    return Leader(s=s, v=np.zeros(n))


def nearer_leader(a: Leader | None, b: Leader | None) -> Leader | None:
    """Per step, the nearer of two leaders (either may be None; inf arc lengths are no leader at that step)."""
    if a is None or b is None:
        return a if b is None else b
    near = b.s < a.s
    return Leader(s=np.where(near, b.s, a.s), v=np.where(near, b.v, a.v))


CALIBRATE_DV = 1.5  # [m/s] a follower within this speed of its leader is steady: its gap is what it accepts
STANDSTILL_GAP_MAX = 10.0  # [m] longest standstill gap calibrated (a queue's gaps, lengths of unknown vehicles included)


def standstill_gap(v: float, accel: float, gap: float, m: DriverModel) -> float:
    """[m] the IDM standstill gap a follower keeps to its leader: `m.s0`, or, for a follower slower than
    `m.stand_calibrate_speed` at bumper gap `gap`, the one it is measured to accept.

    A car standing (or creeping) behind its leader shows where it chose to stand: IDM at v = 0 gives
    a = a_max [1 - (s0 / gap)^2], so the measured acceleration `accel` at `gap` gives s0 = gap sqrt(1 - a / a_max)
    (the gap itself for a car at rest), at most STANDSTILL_GAP_MAX. Real queues stand at gaps of their own (and a
    truck's length is unknown to a tracker's point); a fixed s0 predicts every standing car to close up to it.
    """
    if v >= m.stand_calibrate_speed or not math.isfinite(gap) or gap <= 0:
        return m.s0
    return min(gap * math.sqrt(max(1.0 - accel / m.a_max, 0.0)), STANDSTILL_GAP_MAX)


def measured_desired_gap(v: float, accel: float, gap: float, v_des: float, m: DriverModel) -> float:
    """[m] the IDM desired gap s* that a follower `gap` [m] behind its leader at speed `v` [m/s], accelerating at
    `accel` [m/s^2], shows: a = a_max [1 - (v / v_des)^4 - (s* / gap)^2] solved for s* (0 when it accelerates at
    least as on a free road)."""
    free = 1.0 - (v / max(v_des, 0.1)) ** 4 - accel / m.a_max
    return gap * math.sqrt(max(free, 0.0))


def accepted_headway(v: float, accel: float, gap: float, dv: float, v_des: float, m: DriverModel) -> float:
    """[s] the IDM time headway that reproduces a steady follower's measured acceleration at its current gap.

    A car `gap` [m] (bumpers) behind its leader at speed `v` [m/s], `dv` [m/s] faster than it, accelerating at
    `accel` [m/s^2], tells which gap it accepts: solving a = a_max [1 - (v / v_des)^4 - (s* / gap)^2] for the
    headway in s* = s0 + v T + v dv / (2 sqrt(a_max b_comf)) (s0: `standstill_gap`). Only ever shortens `m.headway_s` (a car seen keeping
    a shorter gap accepts it), never below `m.headway_min_s`; `m.headway_s` when off (headway_min_s 0), when
    the car is slow or closing in / falling back (|dv| > CALIBRATE_DV), or when there is no leader.
    """
    if m.headway_min_s <= 0 or v < 2.0 or abs(dv) > CALIBRATE_DV or not math.isfinite(gap) or gap <= 0:
        return m.headway_s
    s_star = measured_desired_gap(v, accel, gap, v_des, m)
    t = (s_star - standstill_gap(v, accel, gap, m) - v * dv / (2.0 * math.sqrt(m.a_max * m.b_comf))) / v
    return min(max(t, m.headway_min_s), m.headway_s)


def closing_scale(v: float, accel: float, gap: float, dv: float, v_des: float, m: DriverModel) -> float:
    """[-] the factor on the IDM's s* - s0 = v T + v dv / (2 sqrt(a_max b_comf)) that reproduces a closing-in
    follower's measured acceleration at its current gap (1: the model's own desired gap).

    A car `gap` [m] (bumpers) behind a slower leader, `dv` [m/s] faster than it, that brakes less than the IDM
    predicts (or not at all) accepts a shorter gap than the model's headway and approach terms ask: solving
    a = a_max [1 - (v / v_des)^4 - (s* / gap)^2] for s* and dividing s* - s0 by the model's terms gives the factor.
    Only ever shrinks the desired gap (a car braking harder than the model has its own reason, which the measured
    acceleration already carries), never below `m.closing_scale_min`; 1 when off (closing_scale_min 0), when the car
    is slow, not closing in (dv <= CALIBRATE_DV: `accepted_headway` calibrates steady followers), or has no leader.
    The late braker that closes in on slower traffic is then predicted to brake later and harder, at the gap its own
    measured pace implies, instead of at once.
    """
    if m.closing_scale_min <= 0 or v < 2.0 or dv <= CALIBRATE_DV or not math.isfinite(gap) or gap <= 0:
        return 1.0
    s_star = measured_desired_gap(v, accel, gap, v_des, m)
    return min(max((s_star - standstill_gap(v, accel, gap, m)) / _gap_terms(v, dv, m), m.closing_scale_min), 1.0)


def _gap_terms(v: float, dv: float, m: DriverModel) -> float:
    """[m] the IDM's s* - s0 with the model's headway: v T + v dv / (2 sqrt(a_max b_comf))."""
    return v * m.headway_s + v * dv / (2.0 * math.sqrt(m.a_max * m.b_comf))


def follower_pace(v: float, accel: float, gap: float, dv: float, limit: float, m: DriverModel) -> float:
    """[m/s] the desired speed with which the IDM reproduces a follower's measured acceleration at its gap (0: none).

    A car `gap` [m] (bumpers) behind its leader at speed `v` [m/s], `dv` [m/s] faster than it, accelerating at
    `accel` [m/s^2]: a = a_max [1 - (v / v_des)^4 - (s* / gap)^2] with the model's s* (headway `m.headway_s`, s0
    `standstill_gap`) solved for v_des = v / (1 - x)^(1/4), x = a / a_max + (s* / gap)^2 taken in [0, m.follow_pace],
    at most max(`limit`, v). A follower's own pace (its speed) as the desired speed makes the IDM brake it for any
    leader in reach; held back by a slower car, it would drive faster, and its acceleration shows how much. 0 when
    off (follow_pace 0), when the car is slow (< 2 m/s) or there is no gap.
    """
    if m.follow_pace <= 0 or v < 2.0 or not math.isfinite(gap) or gap <= 0:
        return 0.0
    s_star = standstill_gap(v, accel, gap, m) + max(0.0, _gap_terms(v, dv, m))
    x = min(max(accel / m.a_max + (s_star / gap) ** 2, 0.0), m.follow_pace)
    return min(v / (1.0 - x) ** 0.25, max(limit, v))


def idm_rollout(v0: float, a0: float, n: int, h: float, v_free, targets: list[float], leader: Leader | None,
                m: DriverModel, leader_headway: float | None = None, leader_s0: float | None = None,
                releases: list[float] | None = None, leader_scale: float = 1.0) -> np.ndarray:
    """Speeds (n,) [m/s] at t + h .. t + n h of the IDM along the reference.

    Args:
        v0: current speed [m/s]; a0: measured acceleration [m/s^2] (fades with m.accel_tau_s; a hard brake at speed
            with nothing in view to explain it with m.hard_brake_tau_s).
        v_free: callable arc length (array) -> desired speed [m/s].
        targets: arc lengths [m] of the vehicle's front-bumper stop targets (standing leaders).
        leader: the vehicle ahead, or None.
        leader_headway: [s] the time headway kept to the leader (None: m.headway_s; stop targets always use it).
        leader_s0: [m] the standstill bumper gap kept to the leader (None: `m.s0`, which stop targets always use).
        releases: [s] per target, the time from now after which it no longer holds (a RED light's stop line once the
            light has turned green and the driver has reacted); None or inf: it holds all along.
        leader_scale: [-] factor on the leader gap's headway and approach terms (`closing_scale`; stop targets: 1).
    """
    v, s = max(v0, 0.0), 0.0
    sq = 2.0 * math.sqrt(m.a_max * m.b_comf)
    s0_lead = m.s0 if leader_s0 is None else leader_s0
    held = list(zip(targets, releases if releases is not None else [math.inf] * len(targets)))
    stop = min(targets) if targets else math.inf
    hard = m.hard_brake > 0 and a0 < -m.hard_brake and v0 > m.hard_brake_speed and leader is None and not targets
    tau = m.hard_brake_tau_s if hard else m.accel_tau_s
    out = np.empty(n)
    for k in range(n):
        if releases is not None:
            stop = min((t for t, r in held if k * h < r), default=math.inf)
        vd = max(float(v_free(s)), 0.1)
        a = m.a_max * (1.0 - (v / vd) ** 4)
        if v > vd:  # above the desired speed (the curve envelope already brakes ahead): track it from above
            a = max(min(a, (vd - v) / ENVELOPE_TAU_S), -FREE_DECEL)
        gaps = []
        if math.isfinite(stop):
            gaps.append((stop - s - CAR_FRONT, v, m.headway_s, m.s0, 1.0))
            if stop - s - CAR_FRONT < m.s0 + 1.5 and v < 2.0:  # a firm stop instead of IDM's slow creep
                a = min(a, -2.0)
        if leader is not None and math.isfinite(leader.s[k]):
            gaps.append((leader.s[k] - CAR_REAR - s - CAR_FRONT, v - leader.v[k],
                         m.headway_s if leader_headway is None else leader_headway, s0_lead, leader_scale))
        for gap, dv, t_gap, s0, c in gaps:
            s_star = s0 + max(0.0, c * (v * t_gap + v * dv / sq))
            a = min(a, m.a_max * (1.0 - (v / vd) ** 4 - (s_star / max(gap, 0.1)) ** 2))
        w = math.exp(-k * h / tau)
        a_model = a
        a = a if a < a0 - 2.0 else w * a0 + (1.0 - w) * a  # urgent braking is not delayed by the blend
        if a > a_model and v + a * h > vd:  # the carried-over acceleration never overshoots the desired speed
            a = max(a_model, (vd - v) / h)
        a = max(a, -m.max_decel)
        v_next = max(0.0, v + a * h)
        s += 0.5 * (v + v_next) * h
        v = v_next
        out[k] = v
    return out


__all__ = [
    "CAR_FRONT", "CAR_REAR", "DriverModel", "Leader", "accepted_headway", "closing_scale", "find_leader", "follower_pace",
    "go_probability", "idm_rollout", "left_turn_wait", "nearer_leader", "pedestrian_go_probability", "pedestrian_hit",
    "pedestrian_stop", "project_track", "run_probability", "standstill_gap", "stop_lines_ahead", "stops_at",
]
