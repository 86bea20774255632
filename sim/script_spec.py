"""Teleop-like drive scripts (TOML data, parsed here into frozen specs): a timeline of driver commands, or a 10 Hz steer/pedal recording to replay.

Timeline form::

    personality = "sporty"            # optional: calm | sporty | distracted
    route = ["left", "straight"]      # optional: intentions at the next intersections
    [[events]]
    t = 12.0                          # [s] from the start of the episode
    do = "lane_change_left"
    [[events]]
    t = 20.0
    do = "set_speed"
    value = 8.0                       # [m/s]; for brake_hard the hold time [s] (default 2)

Recording form (replayed through the same steer/pedal interface a racing wheel drives)::

    [recording]
    rate_hz = 10.0
    steer = [0.0, 0.01, ...]          # [rad] front wheel angle
    pedal = [0.3, 0.3, ...]           # [-1, 1] throttle + / brake -
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass

from sim.car import CarParams

# command name -> whether it needs a `value`
COMMANDS: dict[str, bool] = {
    "turn_left_at_next": False,
    "turn_right_at_next": False,
    "straight_at_next": False,
    "lane_change_left": False,
    "lane_change_right": False,
    "run_red_light": False,
    "brake_hard": False,
    "set_speed": True,
}
INTENTIONS = ("left", "straight", "right")
PERSONALITIES = ("calm", "sporty", "distracted")
# Physical ranges of script values: an episode lasts at most an hour, a set speed is a road speed, a
# brake hold is seconds, a recorded steering angle is within the car's wheel lock.
MAX_T_S = 3600.0  # [s]
MAX_VALUE = {"set_speed": (50.0, "a speed in [0, 50] [m/s]"), "brake_hard": (60.0, "a hold time in [0, 60] [s]")}
MAX_STEER = CarParams().max_steer  # [rad]
MAX_RATE_HZ = 1000.0  # [Hz]


def _num(source: str, field: str, v: object) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{source}: {field} = {v!r}; expected a finite number")
    return float(v)


@dataclass(frozen=True)
class ScriptEvent:
    """One timeline command: at time `t` [s] do `do` (with `value`: [m/s] for set_speed, [s] for brake_hard)."""

    t: float  # [s]
    do: str
    value: float | None = None

    def __post_init__(self) -> None:
        if isinstance(self.t, bool) or not isinstance(self.t, (int, float)) or not (0 <= self.t <= MAX_T_S):
            raise ValueError(f"ScriptEvent.t = {self.t!r}; expected a time in [0, {MAX_T_S:g}] [s]")
        if self.do not in COMMANDS:
            raise ValueError(f"ScriptEvent.do = {self.do!r}; expected one of {sorted(COMMANDS)}")
        if COMMANDS[self.do] and self.value is None:
            raise ValueError(f"ScriptEvent.value = None for {self.do!r}; expected a number")
        if self.value is not None and not (math.isfinite(self.value) and self.value >= 0):
            raise ValueError(f"ScriptEvent.value = {self.value!r} for {self.do!r}; expected a finite number >= 0")
        hi, expected = MAX_VALUE.get(self.do, (math.inf, ""))
        if self.value is not None and self.value > hi:
            raise ValueError(f"ScriptEvent.value = {self.value!r} for {self.do!r}; expected {expected}")


@dataclass(frozen=True)
class Recording:
    """Steering [rad] and pedal [-1, 1] samples at `rate_hz` [Hz], replayed sample-and-hold."""

    steer: tuple[float, ...]  # [rad]
    pedal: tuple[float, ...]  # [-1, 1]
    rate_hz: float = 10.0  # [Hz]

    def __post_init__(self) -> None:
        if len(self.steer) != len(self.pedal) or not self.steer:
            raise ValueError(f"Recording: steer ({len(self.steer)}) and pedal ({len(self.pedal)}) samples; "
                             "expected the same non-zero count")
        if not (0 < self.rate_hz <= MAX_RATE_HZ):
            raise ValueError(f"Recording.rate_hz = {self.rate_hz!r}; expected a rate in (0, {MAX_RATE_HZ:g}] [Hz]")
        for i, u in enumerate(self.steer):
            if not -MAX_STEER <= u <= MAX_STEER:
                raise ValueError(f"Recording.steer[{i}] = {u!r}; expected an angle within the wheel lock "
                                 f"[-{MAX_STEER}, {MAX_STEER}] [rad]")
        for i, u in enumerate(self.pedal):
            if not -1.0 <= u <= 1.0:
                raise ValueError(f"Recording.pedal[{i}] = {u!r}; expected a number in [-1, 1]")

    @property
    def duration_s(self) -> float:
        """Length of the recording [s]."""
        return len(self.steer) / self.rate_hz


@dataclass(frozen=True)
class DriveScript:
    """A parsed drive script: timeline events (with optional personality and route) or a recording."""

    source: str
    events: tuple[ScriptEvent, ...] = ()
    recording: Recording | None = None
    personality: str | None = None
    route: tuple[str, ...] = ()


def parse_events(source: str, raw: object, field: str = "events") -> tuple[ScriptEvent, ...]:
    """Timeline events from TOML data (a list of tables with t, do and optional value), sorted by time."""
    if not isinstance(raw, list):
        raise ValueError(f"{source}: {field} = {raw!r}; expected an array of tables")
    out = []
    for i, item in enumerate(raw):
        where = f"{field}[{i}]"
        if not isinstance(item, dict):
            raise ValueError(f"{source}: {where} = {item!r}; expected a table with t and do")
        unknown = sorted(set(item) - {"t", "do", "value"})
        if unknown:
            raise ValueError(f"{source}: {where} has unknown keys {unknown}; expected t, do, value")
        for key in ("t", "do"):
            if key not in item:
                raise ValueError(f"{source}: {where}.{key} is missing")
        t = _num(source, f"{where}.t", item["t"])
        if not 0 <= t <= MAX_T_S:
            raise ValueError(f"{source}: {where}.t = {item['t']!r}; expected a time in [0, {MAX_T_S:g}] [s]")
        do = item["do"]
        if not isinstance(do, str) or do not in COMMANDS:
            raise ValueError(f"{source}: {where}.do = {do!r}; expected one of {sorted(COMMANDS)}")
        value = item.get("value")
        if value is not None:
            value = _num(source, f"{where}.value", value)
        if COMMANDS[do] and value is None:
            raise ValueError(f"{source}: {where}.value is missing; {do!r} needs a number")
        if value is not None and value < 0:
            raise ValueError(f"{source}: {where}.value = {value!r}; expected >= 0")
        if value is not None and value > MAX_VALUE.get(do, (math.inf,))[0]:
            raise ValueError(f"{source}: {where}.value = {value!r}; expected {MAX_VALUE[do][1]} for {do!r}")
        out.append(ScriptEvent(t=t, do=do, value=value))
    return tuple(sorted(out, key=lambda e: e.t))


def parse_route(source: str, raw: object, field: str = "route") -> tuple[str, ...]:
    """A route of intentions ("left" | "straight" | "right") from TOML data."""
    if not isinstance(raw, list) or not all(isinstance(r, str) for r in raw):
        raise ValueError(f"{source}: {field} = {raw!r}; expected an array of strings from {list(INTENTIONS)}")
    for i, r in enumerate(raw):
        if r not in INTENTIONS:
            raise ValueError(f"{source}: {field}[{i}] = {r!r}; expected one of {list(INTENTIONS)}")
    return tuple(raw)


def parse_drive_script(text: str, source: str = "<string>") -> DriveScript:
    """Parse a drive script's TOML text; ValueError names `source`, the field and the bad value."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{source}: not valid TOML: {exc}") from None
    unknown = sorted(set(data) - {"events", "recording", "personality", "route"})
    if unknown:
        raise ValueError(f"{source}: unknown keys {unknown}; expected events, recording, personality, route")
    if ("events" in data) == ("recording" in data):
        raise ValueError(f"{source}: expected exactly one of 'events' (a timeline) or 'recording'")
    personality = data.get("personality")
    if personality is not None and personality not in PERSONALITIES:
        raise ValueError(f"{source}: personality = {personality!r}; expected one of {list(PERSONALITIES)}")
    route = parse_route(source, data["route"]) if "route" in data else ()
    if "events" in data:
        return DriveScript(source, events=parse_events(source, data["events"]), personality=personality, route=route)
    rec = data["recording"]
    if not isinstance(rec, dict):
        raise ValueError(f"{source}: recording = {rec!r}; expected a table with steer and pedal")
    for key in ("steer", "pedal"):
        if key not in rec:
            raise ValueError(f"{source}: recording.{key} is missing")
        if not isinstance(rec[key], list):
            raise ValueError(f"{source}: recording.{key} = {rec[key]!r}; expected an array of numbers")
    steer = tuple(_num(source, f"recording.steer[{i}]", v) for i, v in enumerate(rec["steer"]))
    pedal = tuple(_num(source, f"recording.pedal[{i}]", v) for i, v in enumerate(rec["pedal"]))
    rate = _num(source, "recording.rate_hz", rec.get("rate_hz", 10.0))
    try:
        recording = Recording(steer=steer, pedal=pedal, rate_hz=rate)
    except ValueError as exc:
        raise ValueError(f"{source}: {exc}") from None
    return DriveScript(source, recording=recording, personality=personality, route=route)


def recording_toml(steer: list[float], pedal: list[float], rate_hz: float = 10.0) -> str:
    """TOML text of a recording (e.g. of a drive to replay later); the caller writes it."""
    fmt = lambda xs: "[" + ", ".join(repr(float(x)) for x in xs) + "]"  # noqa: E731  (repr round-trips exactly)
    return f"[recording]\nrate_hz = {rate_hz}\nsteer = {fmt(steer)}\npedal = {fmt(pedal)}\n"
