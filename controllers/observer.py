"""The observer car: follows a target car (the player) at a set gap in its lane, keeping it in camera view."""

from __future__ import annotations

import math

import numpy as np

from controllers.autopilot import Autopilot, AutopilotParams
from controllers.base import DEFAULT_CAR, FRONT_OFFSET, MAX_DECEL, Observation, dead_ends, project_on_path
from sim.lanemap import Lane, LaneMap, StopLine
from sim.types import AgentState, Policy, Snapshot

_OBSERVER_PARAMS = AutopilotParams(speed_factor=1.3, max_accel=3.0, comfort_decel=3.0, lat_accel=2.5,
                                   headway_s=0.5, min_gap=2.0, lane_change_s=3.0)


class Observer(Autopilot):
    """Follows `target_id` along the lanes the target drove, holding a bumper gap of `gap_m` [m].

    The gap law is a PD on gap and closing speed, capped by the autopilot's IDM, pedestrian and curve
    limits; lights are ignored (the observer is a camera rig and goes where the target went).
    """

    def __init__(self, target_id: int = 0, gap_m: float = 15.0, params: AutopilotParams = _OBSERVER_PARAMS,
                 kp: float = 0.4, kv: float = 1.0) -> None:
        super().__init__(params)
        if not (gap_m > 0 and math.isfinite(gap_m)):
            raise ValueError(f"Observer.gap_m = {gap_m!r}; expected a finite gap > 0 [m]")
        self.target_id, self.gap_m, self.kp, self.kv = target_id, gap_m, kp, kv

    def reset(self, lanemap: LaneMap, agent_id: int, seed: int) -> None:
        """Start an episode: forget the target's lane history."""
        self.visited: list[int] = []  # the target's lanes, in order
        super().reset(lanemap, agent_id, seed)

    def _target_took(self, lane: Lane) -> int | None:
        """The successor of `lane` the target drove into, judged from its lane history, or None if unknown.

        Connectors overlap where they leave an approach, so the target's exit lane (after the connector)
        outweighs the connector ids it was located on; ties go to the most recently visited.
        """
        best, best_key = None, (0, -1)
        for sid in lane.successors:
            exits = self.map.lane(sid).successors
            hits = [i for i, lid in enumerate(self.visited) if lid in exits]
            own = [i for i, lid in enumerate(self.visited) if lid == sid]
            key = (2, max(hits)) if hits else ((1, max(own)) if own else (0, -1))
            if key > best_key:
                best, best_key = int(sid), key
        return best

    def _choose(self, lane: Lane) -> int | None:
        if len(lane.successors) < 2:
            return int(lane.successors[0]) if lane.successors else None
        self.consumed.append(None)  # a branch decision without a route intention
        took = self._target_took(lane)
        if took is not None:
            return took
        dead = dead_ends(self.map)
        for sid, pol in zip(lane.successors, lane.successor_policies):  # not known yet: guess straight
            if pol == Policy.FORWARD and sid not in dead:
                return int(sid)
        return int(next((sid for sid in lane.successors if sid not in dead), lane.successors[0]))

    def _follow_target(self, target: AgentState) -> None:
        """Track the target's lanes; re-plan a branch the target took differently; copy its lane changes."""
        if target.lane_id >= 0 and (not self.visited or self.visited[-1] != target.lane_id):
            self.visited = (self.visited + [target.lane_id])[-40:]
        for i, lid in enumerate(self.plan.lanes[:-1]):
            ln = self.map.lane(lid)
            if len(ln.successors) > 1:
                took = self._target_took(ln)
                if took is not None and took != self.plan.lanes[i + 1]:
                    self._forget_plan(i)
                    self.plan.truncate_after(i)
                    break
        here = self.map.lane(self.plan.lanes[0])
        if target.lane_id == here.left_neighbor:
            self.request_lane_change(Policy.LANE_CHANGE_LEFT, 0.0, patience_s=math.inf)
        elif target.lane_id == here.right_neighbor:
            self.request_lane_change(Policy.LANE_CHANGE_RIGHT, 0.0, patience_s=math.inf)
        else:
            self.pending_change = None  # the target is not beside us (any more)

    def _events(self, obs: Observation) -> None:
        try:
            target = obs.snapshot.agent(self.target_id)
        except KeyError:
            return
        self._follow_target(target)
        self.plan.extend()  # after a truncation

    def _runs_red(self, stop: StopLine) -> bool:
        return True

    def _accel(self, obs: Observation, me: AgentState, pts: np.ndarray, q: np.ndarray, traffic) -> float:
        accel = super()._accel(obs, me, pts, q, traffic)
        target = self._target(obs.snapshot)
        if target is None:
            return accel
        s, lat = project_on_path(pts, q, target.x, target.y)
        if lat > 3.0 or s <= 0.5:
            return accel
        gap = s - FRONT_OFFSET - DEFAULT_CAR.rear_overhang
        closing = me.speed - target.speed * math.cos(target.yaw - me.yaw)
        follow = self.kp * (gap - self.gap_m) - self.kv * closing
        return float(min(max(min(accel, follow), -MAX_DECEL), self.params.max_accel))

    def _target(self, snapshot: Snapshot) -> AgentState | None:
        try:
            return snapshot.agent(self.target_id)
        except KeyError:
            return None
