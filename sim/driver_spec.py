"""Driver parameters of a scenario spec: the autopilot's driving numbers and the human driver's personalities.

Plain frozen data (validated in `__post_init__`); the drivers that use them are `controllers.autopilot` and
`controllers.human`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

DRIVER_RANGES: dict[str, tuple[float, float, str]] = {  # field -> (lowest, highest, unit) of a plausible driver
    "speed_factor": (0.05, 1.5, ""), "max_accel": (0.1, 10.0, " m/s^2"), "comfort_decel": (0.1, 10.0, " m/s^2"),
    "lat_accel": (0.1, 10.0, " m/s^2"), "headway_s": (0.0, 10.0, " s"), "min_gap": (0.0, 50.0, " m"),
    "preview_s": (0.05, 5.0, " s"), "min_preview": (0.0, 50.0, " m"), "gap_accept_s": (0.0, 30.0, " s"),
    "lane_change_s": (0.5, 20.0, " s"), "speed_spread": (0.0, 0.5, ""), "reaction_s": (0.0, 3.0, " s"),
    "steer_lag_s": (0.0, 2.0, " s"), "steer_noise": (0.0, 0.1, " rad"), "steer_noise_tau_s": (0.01, 60.0, " s"),
    "wander_m": (0.0, 2.0, " m"), "wander_tau_s": (0.01, 60.0, " s"), "speed_wander": (0.0, 0.5, ""),
    "speed_wander_tau_s": (0.01, 60.0, " s"), "overtake_s": (0.0, 20.0, " s"),
    "accel_lag_s": (0.0, 3.0, " s"),
}


@dataclass(frozen=True)
class AutopilotParams:
    """Driving parameters shared by the autopilot and the human driver."""

    speed_factor: float = 0.9  # [-] cruise speed / speed limit
    max_accel: float = 1.5  # [m/s^2] IDM maximum acceleration
    comfort_decel: float = 2.5  # [m/s^2] IDM comfortable deceleration
    lat_accel: float = 2.0  # [m/s^2] lateral acceleration allowed in curves
    headway_s: float = 1.5  # [s] IDM time headway
    min_gap: float = 2.5  # [m] IDM standstill gap to a car
    preview_s: float = 0.8  # [s] preview time of the steering aim point
    min_preview: float = 4.0  # [m] shortest preview distance
    gap_accept_s: float = 5.0  # [s] oncoming-traffic time gap accepted for a left turn
    lane_change_s: float = 4.0  # [s] duration of a lane change
    overtake_s: float = 0.0  # [s] on a road's through lanes, a leader slower than the cruise speed and within this
    #                          time gap ahead is passed in a free neighbour lane, and the driver keeps right again
    #                          once the right lane is clear (0: never overtakes; see `Autopilot._consider_overtake`)
    accel_lag_s: float = 0.0  # [s] the car-following (longitudinal) command is applied this long after it is decided:
    #                           a driver's reaction time; braking harder than LAG_BYPASS_DECEL is applied at once
    #                           (0: no lag; the human driver's perception lag is `HumanParams.reaction_s` instead)

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{type(self).__name__}.{f.name} = {v!r}; expected a finite number >= 0")
        for name in ("speed_factor", "max_accel", "comfort_decel", "lat_accel", "preview_s", "lane_change_s"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{type(self).__name__}.{name} = {getattr(self, name)!r}; expected > 0")
        for f in fields(self):  # physical ranges: finite but absurd values (1e308, 1e-300) are refused too
            lo, hi, unit = DRIVER_RANGES.get(f.name, (0.0, math.inf, ""))
            v = getattr(self, f.name)
            if not lo <= v <= hi:
                raise ValueError(f"{type(self).__name__}.{f.name} = {v!r}; expected a value in [{lo}, {hi}]{unit}")


@dataclass(frozen=True)
class HumanParams(AutopilotParams):
    """A driver's personality: the autopilot's driving numbers plus human traits."""

    speed_spread: float = 0.05  # [-] std of this driver's speed factor around `speed_factor`
    reaction_s: float = 0.4  # [s] delay before other cars, lights and pedestrians are perceived
    steer_lag_s: float = 0.2  # [s] first-order lag of the hands on the wheel
    steer_noise: float = 0.004  # [rad] std of the Ornstein-Uhlenbeck steering noise
    steer_noise_tau_s: float = 1.5  # [s] its correlation time (low frequency, not white jitter)
    wander_m: float = 0.15  # [m] std of the lateral wander of the aim point
    wander_tau_s: float = 4.0  # [s] its correlation time
    speed_wander: float = 0.03  # [-] std of the slow relative variation of the chosen speed
    speed_wander_tau_s: float = 8.0  # [s]

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("steer_noise_tau_s", "wander_tau_s", "speed_wander_tau_s"):
            if getattr(self, name) <= 0:
                raise ValueError(f"HumanParams.{name} = {getattr(self, name)!r}; expected > 0 [s]")


PERSONALITIES: dict[str, HumanParams] = {
    "calm": HumanParams(speed_factor=0.9, max_accel=1.2, comfort_decel=2.0, lat_accel=1.8, headway_s=2.0,
                        reaction_s=0.5, gap_accept_s=6.0, lane_change_s=5.0),
    "sporty": HumanParams(speed_factor=1.1, max_accel=2.5, comfort_decel=3.5, lat_accel=3.0, headway_s=1.0,
                          min_gap=2.0, reaction_s=0.3, preview_s=0.7, gap_accept_s=4.0, lane_change_s=3.0,
                          speed_spread=0.07),
    "distracted": HumanParams(speed_factor=0.95, reaction_s=0.9, steer_lag_s=0.35, steer_noise=0.008,
                              wander_m=0.35, speed_wander=0.08, headway_s=1.6, gap_accept_s=5.0),
}


# A varied traffic population (`Scenario.traffic_drivers = "varied"`): each random autopilot draws its IDM numbers
# uniformly from these ranges [lowest, highest] instead of the one set of `AutopilotParams`. The ranges are those of
# IDM calibrations on real car-following data (time headways of about 0.8-1.8 s, accelerations 1-2.5 m/s^2,
# comfortable decelerations 1.5-4 m/s^2: Treiber & Kesting, Traffic Flow Dynamics, 2013, ch. 11-12; Kesting &
# Treiber, TRR 2088, 2008), set once, not fitted to any recording here. A short headway with a high comfortable
# deceleration is a driver who closes in on a slower car and brakes late; a long one with a low deceleration brakes
# early and gently, as the homogeneous population of the default does.
VARIED_TRAFFIC: dict[str, tuple[float, float]] = {
    "headway_s": (0.8, 1.8), "max_accel": (1.0, 2.5), "comfort_decel": (1.5, 4.0),
}
# An overtaking population (`Scenario.traffic_drivers = "overtaking"`): the varied IDM numbers above, and each car
# passes slower traffic with probability OVERTAKE_SHARE, from a time gap drawn in OVERTAKE_S [s]. Real highway drivers
# who close in on a slower car mostly pass it rather than settle behind it at the IDM's gap (set once, not fitted).
OVERTAKE_SHARE = 0.7
OVERTAKE_S = (2.0, 5.0)
# A reactive population (`Scenario.traffic_drivers = "reactive"`): every autopilot, random or placed (a queue's cars),
# applies its longitudinal command after a reaction time drawn in REACTION_S [s] (`AutopilotParams.accel_lag_s`); the
# range of brake reaction times in car following (about 0.5-1.5 s: Treiber & Kesting, Traffic Flow Dynamics, 2013,
# ch. 12; Green, Transportation Human Factors 2000), set once, not fitted.
REACTION_S = (0.5, 1.2)
TRAFFIC_DRIVERS = ("uniform", "varied", "overtaking", "reactive")


def personality(name: str) -> HumanParams:
    """The preset `HumanParams` of a personality; ValueError lists the known ones."""
    if name not in PERSONALITIES:
        raise ValueError(f"personality = {name!r}; expected one of {sorted(PERSONALITIES)}")
    return PERSONALITIES[name]
