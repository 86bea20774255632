"""The player car as a `dm_env.Environment`: a person or an RL agent drives it with steering and pedal actions."""

from __future__ import annotations

import math
from dataclasses import replace

import dm_env
import numpy as np
from dm_env import specs

from controllers.build import scenario_episode
from sim.car import CarParams
from sim.episode import Episode
from sim.geometry import wrap_angle
from sim.scenario import Scenario
from sim.types import PLAYER_ID, Command, Snapshot
from sim.world import Divergence

N_NEIGHBOURS = 8  # nearest other agents in the observation
_NO_STOP = 1000.0  # [m] distance reported when no stop line is ahead


class PlayerEnv(dm_env.Environment):
    """Drive the player (agent 0) of a scenario; every other agent keeps its own controller.

    Action: float64 (2,) = (steering angle [rad], pedal [-1, 1]), bounded by the car's steering limit.
    Observation (dict of float64 arrays):
        state (7,): x [m], y [m], yaw [rad], speed [m/s], yaw_rate [rad/s], accel [m/s^2], steer [rad].
        lane (3,): lateral offset from the lane centre d [m] (left +), heading error [rad], speed limit [m/s]
            (zeros when off every lane).
        neighbours (8, 5): the nearest other agents in the player's frame: forward [m], left [m], relative
            yaw [rad], speed [m/s], valid (1/0); nearest first.
        stop (2,): distance to the next stop line along the lane [m] (1000 when none) and its light phase
            (0 green, 1 amber, 2 red, -1 no light).
    Reward: progress along the lane in the frame [m] (speed x cos(heading error) x 0.1 s).
    An episode ends with truncation (discount 1) at the scenario's duration and with termination
    (discount 0) when the physics diverges.
    """

    def __init__(self, scenario: Scenario, seconds: float | None = None) -> None:
        """Wrap `scenario` (run for `seconds` [s], default its duration)."""
        if seconds is not None:
            if not (isinstance(seconds, (int, float)) and 0 < seconds <= 3600):
                raise ValueError(f"PlayerEnv: seconds = {seconds!r}; expected a duration in (0, 3600] [s]")
            scenario = replace(scenario, duration_s=float(seconds))
        self.scenario = scenario
        self._max_steer = CarParams().max_steer
        self._episode: Episode | None = None
        self._frames_left = 0

    # ----------------------------------------------------------------------------------------- specs
    def action_spec(self) -> specs.BoundedArray:
        """Steering [rad] within the car's limit and pedal in [-1, 1]."""
        return specs.BoundedArray(
            shape=(2,),
            dtype=np.float64,
            minimum=[-self._max_steer, -1.0],
            maximum=[self._max_steer, 1.0],
            name="steer_pedal",
        )

    def observation_spec(self) -> dict[str, specs.Array]:
        """Shapes of the observation arrays (see the class docstring)."""
        return {
            "state": specs.Array((7,), np.float64, "state"),
            "lane": specs.Array((3,), np.float64, "lane"),
            "neighbours": specs.Array((N_NEIGHBOURS, 5), np.float64, "neighbours"),
            "stop": specs.Array((2,), np.float64, "stop"),
        }

    # ------------------------------------------------------------------------------------------ loop
    @property
    def episode(self) -> Episode:
        """The running `sim.episode.Episode` (after `reset()`)."""
        if self._episode is None:
            raise RuntimeError("PlayerEnv: call reset() before step()")
        return self._episode

    def reset(self) -> dm_env.TimeStep:
        """Build the scenario's world afresh (same seed: the same start) and return the first observation."""
        self._episode = scenario_episode(self.scenario)
        self._frames_left = self.scenario.frames
        return dm_env.restart(self._observe(self._episode.snapshot))

    def step(self, action) -> dm_env.TimeStep:
        """Apply (steer [rad], pedal [-1, 1]) for one 0.1 s frame.

        Raises:
            ValueError: the action has the wrong shape, is not finite or is outside the action spec.
        """
        if self._episode is None or self._frames_left <= 0:
            return self.reset()
        spec = self.action_spec()
        try:
            act = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"PlayerEnv.step: action {action!r} is not numeric; expected (steer, pedal)") from None
        if act.shape != spec.shape or not np.all(np.isfinite(act)):
            raise ValueError(
                f"PlayerEnv.step: action {action!r}; expected 2 finite numbers (steer [rad], pedal [-1, 1])"
            )
        if np.any(act < spec.minimum) or np.any(act > spec.maximum):
            raise ValueError(
                f"PlayerEnv.step: action {act.tolist()} is outside the action spec: steer in "
                f"[{-self._max_steer}, {self._max_steer}] rad, pedal in [-1, 1]"
            )
        try:
            snap, _ = self.episode.step({PLAYER_ID: Command(float(act[0]), float(act[1]))})
        except Divergence:
            self._frames_left = 0
            return dm_env.termination(0.0, self._observe(self.episode.snapshot))
        self._frames_left -= 1
        obs = self._observe(snap)
        reward = self._progress(obs)
        if self._frames_left <= 0:
            return dm_env.truncation(reward, obs)
        return dm_env.transition(reward, obs)

    @staticmethod
    def _progress(obs: dict[str, np.ndarray]) -> float:
        return float(obs["state"][3] * math.cos(obs["lane"][1]) * 0.1)

    # -------------------------------------------------------------------------------------- observe
    def _observe(self, snap: Snapshot) -> dict[str, np.ndarray]:
        me = snap.agent(PLAYER_ID)
        lm = self.episode.lanemap
        state = np.array([me.x, me.y, me.yaw, me.speed, me.yaw_rate, me.accel, me.steer], dtype=np.float64)
        lane = np.zeros(3)
        stop = np.array([_NO_STOP, -1.0])
        if me.lane_id >= 0:
            _, s, d = lm.project(np.array([[me.x, me.y]]), lane_id=me.lane_id)
            head = lm.lane_heading(me.lane_id, s)[0]
            lane[:] = [d[0], wrap_angle(me.yaw - head), lm.lane(me.lane_id).speed_limit]
            nxt = lm.next_stop_line(me.lane_id, float(s[0]))
            if nxt is not None:
                sl, dist = nxt
                phase = snap.light_phases[sl.light_id] if 0 <= sl.light_id < len(snap.light_phases) else -1
                stop[:] = [dist, float(phase)]
        others = [a for a in snap.agents if a.agent_id != PLAYER_ID]
        nb = np.zeros((N_NEIGHBOURS, 5))
        if others:
            rel = np.array([[a.x - me.x, a.y - me.y] for a in others])
            c, s_ = math.cos(me.yaw), math.sin(me.yaw)
            local = rel @ np.array([[c, -s_], [s_, c]])
            order = np.argsort(np.hypot(local[:, 0], local[:, 1]), kind="stable")[:N_NEIGHBOURS]
            for k, i in enumerate(order):
                a = others[i]
                nb[k] = [local[i, 0], local[i, 1], wrap_angle(a.yaw - me.yaw), a.speed, 1.0]
        return {"state": state, "lane": lane, "neighbours": nb, "stop": stop}
