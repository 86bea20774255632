"""A simple lane-keeping driver: pure pursuit along the lane (straight successors) and speed tracking."""

from __future__ import annotations

import math

import numpy as np

from controllers.base import LanePlan, Observation, pure_pursuit
from sim.car import CarParams, speed_pedal
from sim.lanemap import LaneMap
from sim.types import Command

_STOP_DECEL = 3.0  # [m/s^2] braking used to stop at a dead end
_STOP_MARGIN = 5.0  # [m] stop this far before the end of the last lane


class LaneKeeping:
    """Follows its lane and the straight successors at `target_speed`; slows for curves and stops at dead ends.

    It ignores other agents and lights: it is the foundation's test driver, not a traffic model.
    """

    def __init__(
        self,
        lanemap: LaneMap,
        target_speed: float,  # [m/s]
        params: CarParams | None = None,
        preview_s: float = 0.6,  # [s] aim-point preview time
        min_preview: float = 5.0,  # [m]
        lat_accel: float = 4.0,  # [m/s^2] lateral acceleration allowed in curves
    ) -> None:
        if not (math.isfinite(target_speed) and target_speed >= 0):
            raise ValueError(f"LaneKeeping.target_speed = {target_speed!r}; expected a finite speed >= 0 [m/s]")
        for name, v in (("preview_s", preview_s), ("min_preview", min_preview), ("lat_accel", lat_accel)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"LaneKeeping.{name} = {v!r}; expected a finite number > 0")
        self.lanemap = lanemap
        self.target_speed = target_speed
        self.params = params or CarParams()
        self.preview_s = preview_s
        self.min_preview = min_preview
        self.lat_accel = lat_accel
        self.agent_id = 0
        self._plan: LanePlan | None = None

    def reset(self, lanemap: LaneMap | None = None, agent_id: int = 0, seed: int = 0) -> None:
        """Start a new episode (optionally on another map) driving car `agent_id`; `seed` is unused (no randomness)."""
        if lanemap is not None:
            self.lanemap = lanemap
        self.agent_id = agent_id
        self._plan = None

    def act(self, observation: Observation) -> Command:
        """Steering [rad] and pedal [-1, 1] for the next frame."""
        me = observation.snapshot.agent(self.agent_id)
        if self._plan is None:
            self._plan = LanePlan(self.lanemap, self.lanemap.straight_on)
            self._plan.start(me)
        else:
            self._plan.update(me.x, me.y)
        preview = max(self.min_preview, self.preview_s * me.speed)
        pts, q = self._plan.path(max(3.0 * preview, 40.0))
        target = pts[min(int(np.searchsorted(q, preview)), len(pts) - 1)]
        steer = pure_pursuit(me, target, self.params.wheelbase)
        steer = min(max(steer, -self.params.max_steer), self.params.max_steer)
        v = self.target_speed
        near = pts[q <= max(2.0 * me.speed, 10.0) + 2.0]
        if len(near) >= 4:  # curvature from the heading change per metre along the path ahead
            d = np.diff(near, axis=0)
            h = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
            kappa = float(np.max(np.abs(np.diff(h)) / np.maximum(np.hypot(d[1:, 0], d[1:, 1]), 1e-6)))
            v = min(v, math.sqrt(self.lat_accel / max(kappa, 1e-6)))
        ahead = self._plan.ahead_m()
        if ahead < self._plan.horizon_m:  # a dead end within the plan: stop before it
            v = min(v, math.sqrt(2.0 * _STOP_DECEL * max(ahead - _STOP_MARGIN, 0.0)))
        return Command(steer, speed_pedal(me.speed, v, self.params))
