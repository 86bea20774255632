"""The scripted human driver: a route of intentions, timed lane changes and human traits (lag, noise, habits)."""

from __future__ import annotations

from collections import deque

import numpy as np

from controllers.autopilot import Autopilot
from controllers.base import Observation, ou_step
from sim.driver_spec import PERSONALITIES, HumanParams
from sim.lanemap import LaneMap, StopLine
from sim.script_spec import ScriptEvent
from sim.types import FRAME_DT, Policy, Snapshot

_AT_NEXT = {"turn_left_at_next": "left", "turn_right_at_next": "right", "straight_at_next": "straight"}


class HumanDriver(Autopilot):
    """A person-like driver of the player car.

    On top of the autopilot's driving (preview-point pure pursuit along its planned lanes, IDM behind cars,
    stops at lights and for pedestrians, curve speeds from a lateral-acceleration limit, left turns that
    wait for oncoming traffic) it adds: a speed factor drawn per driver and drifting slowly; a perception
    lag of `reaction_s` for other agents and lights; hands on the wheel as a first-order lag; Ornstein-
    Uhlenbeck (low-frequency) steering noise and lateral wander; a seeded chance of running each red light;
    and timeline commands from a drive script.

    Args:
        params: personality (see `PERSONALITIES`).
        route: intentions at the next intersections in order ("left" | "straight" | "right"); when they run
            out the driver picks at random from its seeded Generator.
        events: timeline commands (turn_*_at_next, lane_change_*, run_red_light, brake_hard, set_speed).
        red_light_run_prob: chance of driving through each red light met.
    """

    def __init__(self, params: HumanParams = PERSONALITIES["calm"], route: tuple[str, ...] = (),
                 events: tuple[ScriptEvent, ...] = (), red_light_run_prob: float = 0.0) -> None:
        super().__init__(params, route)
        if not (0.0 <= red_light_run_prob <= 1.0):
            raise ValueError(f"HumanDriver.red_light_run_prob = {red_light_run_prob!r}; expected a number in [0, 1]")
        self.events = tuple(sorted(events, key=lambda e: e.t))
        self.red_light_run_prob = red_light_run_prob

    def reset(self, lanemap: LaneMap, agent_id: int, seed: int) -> None:
        """Start an episode: the route queue, the event clock, this driver's speed and noise states."""
        super().reset(lanemap, agent_id, seed)
        p: HumanParams = self.params
        self.factor = float(np.clip(p.speed_factor * (1.0 + p.speed_spread * self.rng.standard_normal()), 0.5, 1.5))
        self.next_event = 0
        self.run_next_red = False
        self.steer_state = 0.0
        self.noise = {"steer": 0.0, "wander": 0.0, "speed": 0.0}
        self.history: deque[Snapshot] = deque(maxlen=max(1, round(p.reaction_s / FRAME_DT) + 1))

    # ------------------------------------------------------------- events
    def _events(self, obs: Observation) -> None:
        now = obs.snapshot.time_s
        while self.next_event < len(self.events) and self.events[self.next_event].t <= now + 1e-9:
            ev = self.events[self.next_event]
            self.next_event += 1
            if ev.do in _AT_NEXT:
                self.intend_at_next(_AT_NEXT[ev.do])
            elif ev.do == "lane_change_left":
                self.request_lane_change(Policy.LANE_CHANGE_LEFT, now)
            elif ev.do == "lane_change_right":
                self.request_lane_change(Policy.LANE_CHANGE_RIGHT, now)
            elif ev.do == "run_red_light":
                self.run_next_red = True
            elif ev.do == "brake_hard":
                self.brake_until = now + (ev.value if ev.value is not None else 2.0)
            elif ev.do == "set_speed":
                self.v_override = ev.value
        self.plan.extend()  # after a truncation
        self.history.append(obs.snapshot)
        p: HumanParams = self.params
        self.noise["steer"] = ou_step(self.noise["steer"], self.rng, p.steer_noise, p.steer_noise_tau_s)
        self.noise["wander"] = ou_step(self.noise["wander"], self.rng, p.wander_m, p.wander_tau_s)
        self.noise["speed"] = ou_step(self.noise["speed"], self.rng, p.speed_wander, p.speed_wander_tau_s)

    # -------------------------------------------------------------- traits
    def _perceive(self, snapshot: Snapshot) -> Snapshot:
        return self.history[0] if self.history else snapshot

    def _runs_red(self, stop: StopLine) -> bool:
        if self.run_next_red:
            self.run_next_red = False
            return True
        return bool(self.rng.random() < self.red_light_run_prob)

    def _lateral_offset(self, obs: Observation) -> float:
        return self.noise["wander"]

    def _shape_steer(self, steer: float) -> float:
        k = FRAME_DT / (self.params.steer_lag_s + FRAME_DT)
        self.steer_state += k * (steer - self.steer_state)
        return self.steer_state + self.noise["steer"]

    def _cruise_speed(self, limit: float) -> float:
        return self.factor * (1.0 + self.noise["speed"]) * limit


def steering_noise(params: HumanParams, seed: int, frames: int) -> np.ndarray:
    """The driver's steering-noise sequence (frames,) [rad] alone, e.g. to inspect its spectrum."""
    rng = np.random.default_rng(seed)
    x, out = 0.0, np.empty(frames)
    for k in range(frames):
        x = ou_step(x, rng, params.steer_noise, params.steer_noise_tau_s)
        out[k] = x
    return out

