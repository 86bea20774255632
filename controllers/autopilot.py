"""The autopilot: lane following, IDM car following, lights, pedestrians, curves, yielding left turns, random routes.

`Autopilot` is also the driving core of the scripted human driver (`controllers.human`), which overrides
its hooks (`_choose`, `_perceive`, `_runs_red`, `_lateral_offset`, `_shape_steer`, `_cruise_speed`).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from shapely.geometry import LineString, Point

from controllers.base import (
    DEFAULT_CAR,
    FRONT_OFFSET,
    MAX_DECEL,
    LanePlan,
    Observation,
    dead_ends,
    idm_accel,
    nearest_points,
    pure_pursuit,
    snapshot_arrays,
)
from controllers.traffic import act_many
from sim.driver_spec import AutopilotParams
from sim.geometry import heading_gap
from sim.lanemap import Lane, LaneMap, StopLine
from sim.types import FRAME_DT, AgentState, BoundaryType, Command, LightPhase, Policy, Snapshot

_LEADER_REAR = DEFAULT_CAR.rear_overhang  # [m] leader rear axle to its rear bumper
DEFAULT_PARAMS = AutopilotParams()
Traffic = tuple[list[tuple[float, float, AgentState]], float, float]  # see Autopilot._accel
INTENT_POLICY = {"left": Policy.TURN_LEFT, "straight": Policy.FORWARD, "right": Policy.TURN_RIGHT}
OVERTAKE_DV = 2.0  # [m/s] a leader this much slower than the cruise speed is worth passing (`overtake_s` > 0)
OVERTAKE_MIN_SPEED = 8.0  # [m/s] slower than this the driver is in a queue, where nobody passes
PASS_GAP_M = 10.0  # [m] bumper room kept to cars in the target lane of a pass or a return to the right
PASS_GAP_S = 3.0  # [s] plus this long at the closing speed of a car ahead slower, or behind faster, than the driver
LAG_BYPASS_DECEL = 4.0  # [m/s^2] braking this hard is applied at once even by a lagged driver (`accel_lag_s`)


class Autopilot:
    """Rule-abiding traffic driver.

    Args:
        params: driving parameters.
        route: intentions at the next branches in order ("left" | "straight" | "right"); after them (or where
            one does not fit) the successor is drawn at random from the seeded Generator.
    """

    def __init__(self, params: AutopilotParams = DEFAULT_PARAMS, route: tuple[str, ...] = ()) -> None:
        for i, r in enumerate(route):
            if r not in INTENT_POLICY:
                raise ValueError(f"{type(self).__name__}.route[{i}] = {r!r}; expected one of {list(INTENT_POLICY)}")
        self.params = params
        self.route = tuple(route)
        self.map: LaneMap | None = None

    # ------------------------------------------------------------------ hooks
    def _choose(self, lane: Lane) -> int | None:
        """Successor of `lane`: at a branch the next intention of the route, else (or when none fits) random."""
        if len(lane.successors) < 2:
            return int(lane.successors[0]) if lane.successors else None
        intent = self.queue.pop(0) if self.queue else None
        self.consumed.append(intent)
        dead = dead_ends(self.map)
        live = [s for s in lane.successors if s not in dead] or list(lane.successors)  # avoid dead-end roads
        if intent is not None:
            for sid, pol in zip(lane.successors, lane.successor_policies):
                if pol == INTENT_POLICY[intent] and sid in live:
                    return int(sid)
        return int(live[int(self.rng.integers(len(live)))])

    def _branches(self, index: int) -> int:
        """Branch decisions taken at plan.lanes[index:] (the last planned lane has none yet)."""
        return sum(len(self.map.lane(lid).successors) > 1 for lid in self.plan.lanes[max(index, 0) : -1])

    def _forget_plan(self, index: int) -> None:
        """Re-queue the route intentions used at the branches of plan.lanes[index:] before they are re-planned."""
        n = self._branches(index)
        if n:
            undone, self.consumed = self.consumed[-n:], self.consumed[:-n]
            self.queue[:0] = [i for i in undone if i is not None]

    def intend_at_next(self, intent: str) -> None:
        """Replace the decision at the next branch not yet driven through by `intent` (left/straight/right)."""
        for i, lid in enumerate(self.plan.lanes[:-1]):
            if len(self.map.lane(lid).successors) > 1:
                n = self._branches(i)
                undone, self.consumed = self.consumed[-n:], self.consumed[:-n]
                self.queue[:0] = [intent] + [u for u in undone[1:] if u is not None]
                self.plan.truncate_after(i)
                return
        self.queue.insert(0, intent)  # no branch planned yet: it is the next one chosen

    def _perceive(self, snapshot: Snapshot) -> Snapshot:
        """The snapshot the driver reacts to (no lag for the autopilot)."""
        return snapshot

    def _runs_red(self, stop: StopLine) -> bool:
        """Whether to drive through this red light (never for the autopilot)."""
        return False

    def _lateral_offset(self, obs: Observation) -> float:
        """Extra lateral offset [m] of the aim point (0 for the autopilot)."""
        return 0.0

    def _shape_steer(self, steer: float) -> float:
        """Final steering shaping (none for the autopilot)."""
        return steer

    def _cruise_speed(self, limit: float) -> float:
        """Desired speed [m/s] on a lane with speed limit `limit` [m/s]."""
        return self.params.speed_factor * limit

    def _events(self, obs: Observation) -> None:
        """Per-frame script events (none for the autopilot)."""

    # --------------------------------------------------------------- interface
    def reset(self, lanemap: LaneMap, agent_id: int, seed: int) -> None:
        """Start a new episode; all randomness comes from `numpy.random.default_rng(seed)`."""
        self.map = lanemap
        self.agent_id = agent_id
        self.queue: list[str] = list(self.route)
        self.consumed: list[str | None] = []  # intention used at each branch decision of the plan, in order
        self.rng = np.random.default_rng(seed)
        self.plan = LanePlan(lanemap, self._choose)
        self.started = False
        self.go_through: set[int] = set()  # stop-line ids this driver will not stop at
        self.red_memo: dict[int, bool] = {}  # stop-line id -> decided to run this red
        self.lane_change: tuple[float, float, float] | None = None  # (start time [s], d0 [m], duration [s])
        self.pending_change: tuple[Policy, float] | None = None  # (direction, expiry time [s])
        self.passing = 0.0  # [s] > 0: the pending change is a pass or a return to the right, and the target lane must
        #                     be free of slower cars this long ahead (`_lane_free`)
        self.widths: dict[int, float] = {}  # lane id -> mean width [m] (`_width`)
        self.decided: deque[float] = deque(maxlen=max(1, round(self.params.accel_lag_s / FRAME_DT) + 1))
        self.v_override: float | None = None  # [m/s] scripted cruise speed
        self.brake_until = -1.0  # [s] scripted hard brake
        self.stop_lines = {}
        for sl in lanemap.stop_lines:
            self.stop_lines.setdefault(sl.lane_id, []).append(sl)
        self.centres: dict[int, np.ndarray] = {}
        for ln in lanemap.lanes:
            if ln.intersection_id != -1:
                self.centres.setdefault(ln.intersection_id, []).append(ln.centerline)
        self.centres = {k: np.concatenate(v).mean(axis=0) for k, v in self.centres.items()}
        self.end_heading: dict[int, float] = {}  # lane id -> heading at its end [rad], computed on first use
        self._obstacles: tuple = (None, np.zeros((0, 2)))  # (the observation's obstacle points, as an array)

    def request_lane_change(self, direction: Policy, now: float, patience_s: float = 10.0) -> None:
        """Change lanes (LANE_CHANGE_LEFT or _RIGHT) as soon as the marking allows, within `patience_s` [s]."""
        self.pending_change = (direction, now + patience_s)
        self.passing = 0.0

    def act(self, obs: Observation) -> Command:
        """One frame of driving."""
        return act_many([self], [obs])[0]

    act_many = staticmethod(act_many)  # `act` of many drivers of this family at once (`controllers.traffic`)

    def _begin(self, obs: Observation) -> tuple[AgentState, float, np.ndarray, np.ndarray, float, bool]:
        """Plan and steer: (state, speed [m/s], path points, arc lengths, steer [rad], braking hard)."""
        me, p, now = obs.me, self.params, obs.snapshot.time_s
        if not self.started:
            self.plan.start(me)
            self.started = True
        self.plan.update(me.x, me.y)
        self._events(obs)
        self._lane_for_route(now)
        self._try_lane_change(obs, me, now)
        v = max(me.speed, 0.0)
        look = max(40.0, v * v / (2 * p.comfort_decel) + 30.0)
        pts, q = self.plan.path(look)
        steer = self._steer(obs, me, pts, q, now)
        return me, v, pts, q, steer, now < self.brake_until

    # ---------------------------------------------------------------- lateral
    def _lane_for_route(self, now: float) -> None:
        """On a multi-lane approach, move to the neighbour lane that offers the turn the route wants next."""
        ln = self.map.lane(self.plan.lanes[0])
        n = self._branches(0)
        if len(ln.successors) < 2 or not 0 < n <= len(self.consumed) or self.pending_change or self.lane_change:
            return
        intent = self.consumed[-n]
        if intent is None or INTENT_POLICY[intent] in ln.successor_policies:
            return
        for nb, direction in ((ln.left_neighbor, Policy.LANE_CHANGE_LEFT), (ln.right_neighbor, Policy.LANE_CHANGE_RIGHT)):
            if nb is not None and INTENT_POLICY[intent] in self.map.lane(nb).successor_policies:
                self.request_lane_change(direction, now)
                return

    def _try_lane_change(self, obs: Observation, me: AgentState, now: float) -> None:
        """Start a requested lane change once the marking, the room left on the lane and the target lane allow."""
        if self.pending_change is None:
            return
        direction, expiry = self.pending_change
        if now > expiry:
            self.pending_change = None
            return
        ln = self.map.lane(self.plan.lanes[0])
        left = direction == Policy.LANE_CHANGE_LEFT
        nb = ln.left_neighbor if left else ln.right_neighbor
        btype = ln.left_type if left else ln.right_type
        if nb is None or btype != BoundaryType.BROKEN or ln.intersection_id != -1 or self.lane_change is not None:
            return
        dead = dead_ends(self.map)
        if nb in dead and ln.lane_id not in dead:
            return  # the neighbour only leads out of the map
        room = self.plan.geoms[ln.lane_id].length - self.plan.s
        if room < max(25.0, 0.8 * me.speed * self.params.lane_change_s):
            return  # too close to the end of the lane to finish the manoeuvre
        for a in obs.snapshot.agents:  # a car alongside in the target lane: wait for a gap
            if a.lane_id == nb and a.agent_id != me.agent_id and (a.x - me.x) ** 2 + (a.y - me.y) ** 2 < 12.0**2:
                return
        if self.passing and not self._lane_free(obs, me, 1.0 if left else -1.0, self._width(ln), self.passing):
            return
        self._forget_plan(0)
        self.plan.switch_to(nb, me.x, me.y)
        self.lane_change = (now, self.plan.d, self.params.lane_change_s)
        self.pending_change = None

    def _lane_free(self, obs: Observation, me: AgentState, side: float, width: float, ahead_s: float) -> bool:
        """Whether the neighbour lane on `side` (+1 left, -1 right; lane `width` [m]) has room to move into: no car
        within PASS_GAP_M + PASS_GAP_S at the closing speed of it, and no car slower than the cruise speed less
        OVERTAKE_DV within `ahead_s` [s] at the driver's speed ahead (a lane to keep right in must stay free)."""
        v = max(me.speed, 0.0)
        limit = self.map.lane(self.plan.lanes[0]).speed_limit
        slow = self._cruise_speed(limit) - OVERTAKE_DV
        c, s = math.cos(me.yaw), math.sin(me.yaw)
        for a in obs.snapshot.agents:
            if a.agent_id == me.agent_id:
                continue
            dx, dy = a.x - me.x, a.y - me.y
            lon, lat = dx * c + dy * s, -dx * s + dy * c
            if abs(lat - side * width) > 0.5 * width or abs(lon) > 250.0:
                continue
            closing = v - a.speed if lon > 0 else a.speed - v
            if abs(lon) < PASS_GAP_M + PASS_GAP_S * max(closing, 0.0) + DEFAULT_CAR.length:
                return False
            if lon > 0 and a.speed < slow and lon < ahead_s * v:
                return False
        return True

    def _width(self, ln: Lane) -> float:
        """[m] the lane's width at the middle of its centre line: twice the distance to the left bound (computed once
        per lane; cheaper than `Lane.width`, the mean along the whole lane)."""
        if ln.lane_id not in self.widths:
            mid = ln.centerline[len(ln.centerline) // 2]
            self.widths[ln.lane_id] = 2.0 * float(LineString(ln.left).distance(Point(mid)))
        return self.widths[ln.lane_id]

    def _consider_overtake(self, obs: Observation, me: AgentState, v0: float, cars: list) -> None:
        """Pass a slower leader within `overtake_s` ahead in a neighbour lane free of slower cars as far (left lane
        first), or keep right once the right lane is free for twice that long ahead; the lane change itself starts in
        `_try_lane_change` once the target lane has room."""
        p, v, now = self.params, max(me.speed, 0.0), obs.snapshot.time_s
        if p.overtake_s <= 0 or v < OVERTAKE_MIN_SPEED or self.pending_change or self.lane_change is not None:
            return
        ln = self.map.lane(self.plan.lanes[0])
        if ln.intersection_id != -1:
            return
        lanes = [(ln.left_neighbor, ln.left_type, Policy.LANE_CHANGE_LEFT, 1.0),
                 (ln.right_neighbor, ln.right_type, Policy.LANE_CHANGE_RIGHT, -1.0)]
        free = [(d, side) for nb, btype, d, side in lanes if nb is not None and btype == BoundaryType.BROKEN]
        ahead = [(s, along) for s, along, _ in cars if s > 0]
        s_lead, v_lead = min(ahead) if ahead else (math.inf, math.inf)
        w = self._width(ln)
        if s_lead < p.overtake_s * v + DEFAULT_CAR.length and v_lead < v0 - OVERTAKE_DV:
            sides = [d for d, side in free if self._lane_free(obs, me, side, w, p.overtake_s)]
            reach = p.overtake_s
        else:
            reach = 2.0 * p.overtake_s
            sides = [d for d, side in free[-1:] if side < 0 and self._lane_free(obs, me, side, w, reach)]
        if sides:
            self.request_lane_change(sides[0], now, patience_s=2.0)
            self.passing = reach

    def _change_offset(self, t: float) -> float:
        if self.lane_change is None:
            return 0.0
        t0, d0, dur = self.lane_change
        w = min(max((t - t0) / dur, 0.0), 1.0)
        if w >= 1.0 and t > t0 + dur + self.params.preview_s:
            self.lane_change = None
        return d0 * (1.0 - w * w * (3 - 2 * w))

    def _steer(self, obs: Observation, me: AgentState, pts: np.ndarray, q: np.ndarray, now: float) -> float:
        p = self.params
        ld = max(p.min_preview, p.preview_s * me.speed)
        j = min(int(ld / max(q[1] - q[0], 1e-6)) if len(q) > 1 else 0, len(pts) - 2)
        if len(pts) < 2:
            return 0.0
        (ax, ay), (bx, by) = pts[j : j + 2].tolist()
        tx, ty = bx - ax, by - ay
        n = max(float(np.hypot(tx, ty)), 1e-9)
        offset = self._change_offset(now + p.preview_s) + self._lateral_offset(obs)
        offset += self._obstacle_nudge(obs, pts, q, ld + 8.0)
        steer = pure_pursuit(me, (ax + offset * (-ty / n), ay + offset * (tx / n)))
        steer = self._shape_steer(steer)
        return min(max(steer, -DEFAULT_CAR.max_steer), DEFAULT_CAR.max_steer)

    def _obstacle_nudge(self, obs: Observation, pts: np.ndarray, q: np.ndarray, reach: float) -> float:
        """Lateral shift [m] that keeps the car body clear of static obstacles near its path."""
        if not obs.obstacles:
            return 0.0
        clear = 0.5 * DEFAULT_CAR.width + 1.1  # [m] centre-line distance a driver keeps from a cone
        if self._obstacles[0] is not obs.obstacles:
            self._obstacles = (obs.obstacles, np.asarray(obs.obstacles, float).reshape(-1, 2))
        o = self._obstacles[1]
        o = o[np.hypot(o[:, 0] - pts[0, 0], o[:, 1] - pts[0, 1]) < reach + clear]
        if not len(o):
            return 0.0
        lo, hi = 0.0, 0.0
        js, d2s = nearest_points(pts, o[:, 0], o[:, 1])
        for (ox, oy), j, d2 in zip(o.tolist(), js.tolist(), d2s.tolist()):
            if q[j] > reach or d2 > clear * clear or j >= len(pts) - 1:
                continue
            t = pts[j + 1] - pts[j]
            side = t[0] * (oy - pts[j, 1]) - t[1] * (ox - pts[j, 0])  # > 0: obstacle left of the path
            dist = math.sqrt(d2)
            if side > 0:
                lo = min(lo, -(clear - dist))
            else:
                hi = max(hi, clear - dist)
        return lo if -lo > hi else hi

    # ----------------------------------------------------------- longitudinal
    def _accel(self, obs: Observation, me: AgentState, pts: np.ndarray, q: np.ndarray, traffic: Traffic) -> float:
        """Acceleration [m/s^2] with `traffic` = (cars on and converging onto the path, pedestrian stop [m],
        the deceleration [m/s^2] curves and lower limits ahead ask for)."""
        p = self.params
        v = max(me.speed, 0.0)
        limit = self.map.lane(self.plan.lanes[0]).speed_limit
        v0 = self.v_override if self.v_override is not None else self._cruise_speed(limit)
        percept = self._perceive(obs.snapshot)

        def idm(gap: float, dv: float, s0: float) -> float:
            return idm_accel(v, v0, gap, dv, p.max_accel, p.comfort_decel, p.headway_s, s0)

        def stop(gap: float, s0: float) -> float:
            """IDM towards a standstill point, then a firm stop instead of IDM's slow creep."""
            a = idm(gap, v, s0)
            return min(a, -2.0) if gap < s0 + 1.5 and v < 2.0 else a

        accel = idm(math.inf, 0.0, 0.0)
        self._consider_overtake(obs, me, v0, traffic[0])
        # Curves and lower limits ahead: the deceleration b_req needed to be at the allowed speed there enters
        # like IDM's interaction term, a_free - b_req^2 / b, so braking starts smoothly and only when needed.
        cars, s_ped, b_max = traffic  # b_max: `controllers.traffic.curve_braking_many`
        if b_max > 0:
            accel = min(accel, accel - b_max**2 / p.comfort_decel)
        # Cars ahead on the path, then cars about to cut in: merging from another connector, crossing ahead.
        for s, along, _ in cars:
            accel = min(accel, idm(s - FRONT_OFFSET - _LEADER_REAR, v - along, p.min_gap))
        # Red and amber lights.
        stop_s = self._light_stop(percept, v)
        if stop_s is not None:
            accel = min(accel, stop(stop_s - FRONT_OFFSET, 0.5))
        # Pedestrians on or about to be on the path.
        if math.isfinite(s_ped):
            accel = min(accel, stop(s_ped - FRONT_OFFSET - 1.0, 2.0))
        # Left turns give way to oncoming traffic.
        s_wait = self._left_turn_wait(percept, me)
        if s_wait is not None:
            accel = min(accel, stop(s_wait - FRONT_OFFSET, 0.5))
        # End of the road.
        ahead = self.plan.ahead_m()
        if ahead < self.plan.horizon_m - 1.0:
            accel = min(accel, stop(ahead - FRONT_OFFSET - 1.0, 0.5))
        return self._lagged(float(min(max(accel, -MAX_DECEL), p.max_accel)))

    def _lagged(self, accel: float) -> float:
        """The command decided `accel_lag_s` ago (the first one until then), or `accel` when that brakes harder than
        LAG_BYPASS_DECEL and harder than the old one; `accel` itself without a lag."""
        if self.params.accel_lag_s <= 0:
            return accel
        self.decided.append(accel)
        old = self.decided[0]
        return accel if accel < -LAG_BYPASS_DECEL and accel < old else old

    def _limits_along(self, q: np.ndarray) -> np.ndarray:
        """Desired speed [m/s] from each lane's limit at each arc length `q` of the path."""
        out = np.full(len(q), np.inf)
        off = 0.0
        for i, lid in enumerate(self.plan.lanes):
            v = self.v_override if self.v_override is not None else self._cruise_speed(self.map.lane(lid).speed_limit)
            out[int(q.searchsorted(off - 1e-9)) :] = v  # q is sorted: the points from this lane's start on
            off += self.plan.geoms[lid].length - (self.plan.s if i == 0 else 0.0)
            if off > q[-1]:
                break
        return out

    def _stop_lines_ahead(self, max_s: float = 120.0):
        off = 0.0
        for i, lid in enumerate(self.plan.lanes):
            s_here = self.plan.s if i == 0 else 0.0
            for sl in self.stop_lines.get(lid, ()):
                if sl.s > s_here:
                    yield sl, off + sl.s - s_here
            off += self.plan.geoms[lid].length - s_here
            if off > max_s:
                return

    def _light_stop(self, percept: Snapshot, v: float) -> float | None:
        """Distance [m] from the rear axle to the stop line the car must stop at, or None."""
        ahead = list(self._stop_lines_ahead())
        ids = {sl.stop_id for sl, _ in ahead}
        self.go_through &= ids
        self.red_memo = {k: v for k, v in self.red_memo.items() if k in ids}
        for sl, dist in ahead:
            if sl.light_id < 0 or sl.stop_id in self.go_through or sl.light_id >= len(percept.light_phases):
                continue
            phase = percept.light_phases[sl.light_id]
            if phase == LightPhase.GREEN:
                continue
            gap = dist - FRONT_OFFSET
            if phase == LightPhase.AMBER and gap < v * v / (2 * self.params.comfort_decel):
                self.go_through.add(sl.stop_id)  # too close to stop comfortably: clear the junction
                continue
            if phase == LightPhase.RED:
                if sl.stop_id not in self.red_memo:  # one decision per approach to this light
                    self.red_memo[sl.stop_id] = self._runs_red(sl)
                if gap < v * v / (2 * 7.0) - 0.5 or self.red_memo[sl.stop_id]:
                    self.go_through.add(sl.stop_id)
                    continue
            return dist
        return None

    def _left_turn_wait(self, percept: Snapshot, me: AgentState) -> float | None:
        """Distance [m] to the start of a left-turn connector ahead while oncoming traffic is near, else None."""
        off = self.plan.geoms[self.plan.lanes[0]].length - self.plan.s
        for k in range(1, len(self.plan.lanes)):
            prev, cur = self.map.lane(self.plan.lanes[k - 1]), self.map.lane(self.plan.lanes[k])
            if cur.intersection_id != -1 and cur.lane_id in prev.successors:
                pol = prev.successor_policies[prev.successors.index(cur.lane_id)]
                if pol != Policy.TURN_LEFT or off > 30.0:
                    return None
                centre = self.centres[cur.intersection_id]
                heading = self.end_heading.get(prev.lane_id)
                if heading is None:
                    heading = self.end_heading[prev.lane_id] = float(
                        self.map.lane_heading(prev.lane_id, np.array([prev.length]))[0])
                return off if self._oncoming(percept, centre, heading) else None
            off += cur.length
            if off > 30.0:
                return None
        return None

    def _oncoming(self, percept: Snapshot, centre: np.ndarray, heading: float) -> bool:
        arr = snapshot_arrays(percept)
        for i in ((arr.car_id != self.agent_id) & (heading_gap(arr.car_yaw, heading) >= 2.4)).nonzero()[0].tolist():
            a = arr.cars[i]  # another car heading against `heading`
            rx, ry = centre[0] - a.x, centre[1] - a.y
            dist = math.hypot(rx, ry)
            if dist < 9.0:
                return True
            if dist < 60.0 and rx * math.cos(a.yaw) + ry * math.sin(a.yaw) > 0:
                if (dist - 9.0) / max(a.speed, 0.5) < self.params.gap_accept_s:
                    return True
        return False
