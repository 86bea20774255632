"""Scenarios: the declarative spec tree, TOML loading, the registry of named presets, and map rebuilding.

A `Scenario` says which map (a preset map or a seeded town), where the player starts and how it drives
(personality, route of intentions, timeline events or a replayed recording), the observer's gap, traffic
(explicit cars and a count of randomly placed autopilot cars), pedestrians, construction obstacles, light
timings, the red-light-running probability, the seed and the duration. `sim.episode.run_episode` runs it.

Agent ids: player 0, observer 1, traffic 2.., pedestrians 100.. .
"""

from __future__ import annotations

import math
import tomllib
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import MISSING, asdict, dataclass, fields, is_dataclass, replace
from functools import lru_cache
from pathlib import Path

import numpy as np

from sim.driver_spec import TRAFFIC_DRIVERS, HumanParams, personality
from sim.lane_graph import dead_ends
from sim.lanemap import LaneMap, TrafficLight
from sim.script_spec import (
    INTENTIONS,
    PERSONALITIES,
    Recording,
    ScriptEvent,
    parse_drive_script,
    parse_events,
)
from sim.town import (
    Town,
    crossing_town,
    curved_road_town,
    generate_curvy_road,
    generate_highway,
    generate_multilane_road,
    generate_town,
    intersection_town,
    multilane_town,
)
from sim.types import FRAME_DT
from sim.world import OBSTACLE_SIZE

# Map name -> builder of the preset Town; the seeded maps ("town", "highway", "curvy_road", "multilane_road") are built
# from town_seed.
MAPS: dict[str, Callable[[], Town]] = {
    "curved_road": curved_road_town,
    "intersection": lambda: intersection_town(lanes=1),
    "intersection_2lane": lambda: intersection_town(lanes=2),
    "multilane": multilane_town,
    "crossing": crossing_town,
}


SEEDED_MAPS: dict[str, Callable[[int], Town]] = {"town": generate_town, "highway": generate_highway,
                                                 "curvy_road": generate_curvy_road,
                                                 "multilane_road": generate_multilane_road}


def _check(owner: str, name: str, ok: bool, value: object, expected: str) -> None:
    if not ok:
        raise ValueError(f"{owner}.{name} = {value!r}; expected {expected}")


MAX_COORD = 1e5  # [m] no position or arc length beyond 100 km (any map here is a few km)


def _finite(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


@dataclass(frozen=True)
class Placement:
    """A start pose on a lane: arc length `s` and lateral offset `d` (left +) on `lane`, initial speed."""

    lane: int
    s: float  # [m] along the lane centre line
    speed: float = 0.0  # [m/s]
    d: float = 0.0  # [m]

    def __post_init__(self) -> None:
        _check("Placement", "s", _finite(self.s) and 0 <= self.s <= MAX_COORD, self.s, f"an arc length in [0, {MAX_COORD:g}] [m]")
        _check("Placement", "speed", _finite(self.speed) and 0 <= self.speed <= 50, self.speed, "a speed in [0, 50] [m/s]")
        _check("Placement", "d", _finite(self.d) and abs(self.d) < 5, self.d, "a lateral offset in (-5, 5) [m]")


@dataclass(frozen=True)
class PlayerSpec:
    """The player car (id 0): where it starts and how the scripted human drives it."""

    start: Placement
    personality: str = "calm"  # calm | sporty | distracted
    params: HumanParams | None = None  # the driver's parameters; None: the personality's preset
    route: tuple[str, ...] = ()  # intentions at the next intersections: left | straight | right
    events: tuple[ScriptEvent, ...] = ()  # timeline commands (see controllers.script)
    recording: Recording | None = None  # when set, replayed instead of the human driver

    def __post_init__(self) -> None:
        _check("PlayerSpec", "personality", self.personality in PERSONALITIES, self.personality,
               f"one of {list(PERSONALITIES)}")
        _check("PlayerSpec", "params", self.params is None or isinstance(self.params, HumanParams), self.params,
               "a HumanParams or None")
        for r in self.route:
            _check("PlayerSpec", "route", r in INTENTIONS, self.route, f"intentions from {list(INTENTIONS)}")


@dataclass(frozen=True)
class ObserverSpec:
    """The observer car (id 1), starting `gap_m` behind the player in its lane and following it."""

    enabled: bool = True
    gap_m: float = 15.0  # [m] bumper gap

    def __post_init__(self) -> None:
        _check("ObserverSpec", "gap_m", _finite(self.gap_m) and 3 <= self.gap_m <= 60, self.gap_m, "3..60 [m]")


@dataclass(frozen=True)
class TrafficCar:
    """An autopilot car at a given start, with an optional route of intentions; with `events`, a scripted human
    driver (the calm personality) that follows that timeline instead (`speed_factor` then unused)."""

    start: Placement
    speed_factor: float = 0.9  # [-] cruise speed / speed limit
    route: tuple[str, ...] = ()
    events: tuple[ScriptEvent, ...] = ()  # timeline commands, as the player's

    def __post_init__(self) -> None:
        _check("TrafficCar", "speed_factor", _finite(self.speed_factor) and 0 < self.speed_factor <= 1.5,
               self.speed_factor, "a factor in (0, 1.5]")
        _check("TrafficCar", "events", all(isinstance(e, ScriptEvent) for e in self.events), self.events,
               "a tuple of ScriptEvent")
        for r in self.route:
            _check("TrafficCar", "route", r in INTENTIONS, self.route, f"intentions from {list(INTENTIONS)}")


@dataclass(frozen=True)
class Walker:
    """A pedestrian: walks `crosswalk` (p0 to p1, or back when `reverse`) or an explicit `path`, from a time."""

    start_time_s: float  # [s]
    speed: float = 1.4  # [m/s]
    crosswalk: int = -1  # crosswalk id, or -1 to use `path`
    reverse: bool = False
    path: tuple[tuple[float, float], ...] = ()  # [m] world, when crosswalk is -1

    def __post_init__(self) -> None:
        _check("Walker", "start_time_s", _finite(self.start_time_s) and self.start_time_s >= 0, self.start_time_s,
               "a time >= 0 [s]")
        _check("Walker", "speed", _finite(self.speed) and 0 < self.speed < 5, self.speed, "a speed in (0, 5) [m/s]")
        _check("Walker", "path", all(_finite(c) and abs(c) <= MAX_COORD for pt in self.path for c in pt), self.path,
               f"points (x, y) with |x|, |y| <= {MAX_COORD:g} [m]")
        _check("Walker", "path", self.crosswalk >= 0 or len(self.path) >= 2, self.path,
               ">= 2 points [m] when no crosswalk is given")


@dataclass(frozen=True)
class Obstacle:
    """A construction-site obstacle ("cone" or "barrier") at a world pose."""

    kind: str
    x: float  # [m]
    y: float  # [m]
    yaw: float = 0.0  # [rad]

    def __post_init__(self) -> None:
        _check("Obstacle", "kind", self.kind in OBSTACLE_SIZE, self.kind, f"one of {sorted(OBSTACLE_SIZE)}")
        for n in ("x", "y", "yaw"):
            _check("Obstacle", n, _finite(getattr(self, n)) and abs(getattr(self, n)) <= MAX_COORD, getattr(self, n),
                   f"a finite number within +-{MAX_COORD:g}")


@dataclass(frozen=True)
class LightTiming:
    """Overrides the cycle of traffic light `light_id` (phase = f((frame * dt + offset_s) mod cycle))."""

    light_id: int
    green_s: float  # [s]
    amber_s: float  # [s]
    red_s: float  # [s]
    offset_s: float = 0.0  # [s]

    def __post_init__(self) -> None:
        for n in ("green_s", "amber_s", "red_s", "offset_s"):
            v = getattr(self, n)
            _check("LightTiming", n, _finite(v) and 0 <= v <= 3600, v, "a duration in [0, 3600] [s]")
        cycle = self.green_s + self.amber_s + self.red_s
        _check("LightTiming", "green_s + amber_s + red_s", cycle > 0, cycle, "a cycle > 0 [s]")


@dataclass(frozen=True)
class Scenario:
    """One reproducible episode (see the module docstring)."""

    name: str
    map: str  # a key of MAPS or of SEEDED_MAPS ("town": generate_town(town_seed), "highway", ...)
    player: PlayerSpec
    duration_s: float = 30.0  # [s]
    seed: int = 0
    town_seed: int | None = None
    observer: ObserverSpec = ObserverSpec()
    traffic: int = 0  # autopilot cars placed at random from the seed, besides `cars`
    cars: tuple[TrafficCar, ...] = ()
    pedestrians: tuple[Walker, ...] = ()
    obstacles: tuple[Obstacle, ...] = ()
    lights: tuple[LightTiming, ...] = ()
    red_light_run_prob: float = 0.0  # [-] the player's chance of running each red light
    physics_dt: float = 0.01  # [s]
    traffic_drivers: str = "uniform"  # the random autopilots' IDM numbers: "uniform" (the defaults) or "varied"
    #                                   (drawn per car from `sim.driver_spec.VARIED_TRAFFIC`, each car starting at its
    #                                   cruise speed instead of half the limit), or "overtaking" (varied, and most cars
    #                                   pass slower ones: `sim.driver_spec.OVERTAKE_SHARE`), or "reactive" (every
    #                                   autopilot, placed ones too, with a reaction time: `sim.driver_spec.REACTION_S`)

    def __post_init__(self) -> None:
        _check("Scenario", "name", isinstance(self.name, str) and self.name != "", self.name, "a non-empty name")
        _check("Scenario", "map", self.map in MAPS or self.map in SEEDED_MAPS, self.map,
               f"one of {sorted(MAPS) + sorted(SEEDED_MAPS)}")
        _check("Scenario", "town_seed", self.town_seed is None or isinstance(self.town_seed, int) and self.town_seed >= 0,
               self.town_seed, "an int >= 0")
        _check("Scenario", "town_seed", (self.map in SEEDED_MAPS) == isinstance(self.town_seed, int), self.town_seed,
               f"an int exactly when map is one of {sorted(SEEDED_MAPS)}")
        _check("Scenario", "duration_s", _finite(self.duration_s) and 0 < self.duration_s <= 3600, self.duration_s,
               "a duration in (0, 3600] [s]")
        _check("Scenario", "seed", isinstance(self.seed, int) and self.seed >= 0, self.seed, "an int >= 0")
        _check("Scenario", "traffic", isinstance(self.traffic, int) and 0 <= self.traffic <= 40, self.traffic,
               "an int in [0, 40]")
        _check("Scenario", "cars", len(self.cars) + self.traffic <= 60, len(self.cars), "cars + traffic <= 60")
        _check("Scenario", "red_light_run_prob", _finite(self.red_light_run_prob) and 0 <= self.red_light_run_prob <= 1,
               self.red_light_run_prob, "a probability in [0, 1]")
        _check("Scenario", "traffic_drivers", self.traffic_drivers in TRAFFIC_DRIVERS, self.traffic_drivers,
               f"one of {list(TRAFFIC_DRIVERS)}")
        substeps = FRAME_DT / self.physics_dt if _finite(self.physics_dt) and self.physics_dt > 0 else 0.5
        _check("Scenario", "physics_dt", 1e-4 <= self.physics_dt <= 0.02 and abs(substeps - round(substeps)) < 1e-6,
               self.physics_dt, f"a step in [0.0001, 0.02] [s] dividing the {FRAME_DT} s frame")

    @property
    def player_params(self) -> HumanParams:
        """The player's driving parameters: `player.params`, else its personality's preset."""
        return self.player.params if self.player.params is not None else personality(self.player.personality)

    @property
    def frames(self) -> int:
        """Number of 0.1 s frames."""
        return int(round(self.duration_s / FRAME_DT))


# ----------------------------------------------------------------------------------------------- maps
@lru_cache(maxsize=32)
def scenario_town(map_name: str, town_seed: int | None = None) -> Town:
    """The Town of a map name (cached: towns are immutable)."""
    if map_name in SEEDED_MAPS:
        if not isinstance(town_seed, int):
            raise ValueError(f"scenario_town: town_seed = {town_seed!r}; expected an int for map {map_name!r}")
        return SEEDED_MAPS[map_name](town_seed)
    if map_name not in MAPS:
        raise ValueError(f"map = {map_name!r}; expected one of {sorted(MAPS) + sorted(SEEDED_MAPS)}")
    return MAPS[map_name]()


def scenario_lanemap(scenario: Scenario) -> LaneMap:
    """The scenario's lane map with its light timings applied."""
    lm = scenario_town(scenario.map, scenario.town_seed).lanemap
    if not scenario.lights:
        return lm
    known = {lt.light_id for lt in lm.lights}
    over = {}
    for t in scenario.lights:
        if t.light_id not in known:
            raise ValueError(f"Scenario {scenario.name!r}: lights light_id = {t.light_id}; map has {sorted(known)}")
        over[t.light_id] = t
    lights = [
        TrafficLight(lt.light_id, lt.position, o.green_s, o.amber_s, o.red_s, o.offset_s) if (o := over.get(lt.light_id))
        else lt for lt in lm.lights
    ]
    return lm.with_lights(lights)


def scenario_map(meta_or_scenario: Scenario | Mapping[str, object]) -> LaneMap:
    """The lane map of a scenario, or of an episode's meta (keys scenario, seed, town_seed, map).

    A registered scenario name is rebuilt from its preset (light timings included); otherwise the map is
    rebuilt from `map` and `town_seed` ("town_<seed>" / "highway_<seed>" names mean a generated town / highway).
    """
    if isinstance(meta_or_scenario, Scenario):
        return scenario_lanemap(meta_or_scenario)
    meta = meta_or_scenario
    name, seed = meta.get("scenario"), meta.get("seed", 0)
    if name in PRESETS and isinstance(seed, int):
        return scenario_lanemap(PRESETS[name](seed))
    map_name, town_seed = str(meta.get("map", "")), meta.get("town_seed")
    map_name = {"intersection_1lane": "intersection"}.get(map_name, map_name)  # lane-map names of the presets
    if map_name.startswith("highway"):
        map_name = "highway"
    elif map_name not in MAPS:
        map_name = "town"
    return scenario_town(map_name, town_seed if isinstance(town_seed, int) else None).lanemap


# ------------------------------------------------------------------------------------------------ TOML
def _convert(tp: object, raw: object, source: str, where: str) -> object:
    """Convert TOML data `raw` to type `tp` (int, float, str, bool, X | None, tuple[...], dataclass)."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return None if raw is None else _convert(args[0], raw, source, where)
    if tp is ScriptEvent or (origin is tuple and typing.get_args(tp)[0] is ScriptEvent):
        return parse_events(source, raw, where)
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(raw, list):
            raise ValueError(f"{source}: {where} = {raw!r}; expected an array")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], r, source, f"{where}[{i}]") for i, r in enumerate(raw))
        if len(raw) != len(args):
            raise ValueError(f"{source}: {where} = {raw!r}; expected {len(args)} items")
        return tuple(_convert(a, r, source, f"{where}[{i}]") for i, (a, r) in enumerate(zip(args, raw)))
    if is_dataclass(tp):
        return _build(tp, raw, source, where)
    ok = {int: isinstance(raw, int) and not isinstance(raw, bool), bool: isinstance(raw, bool),
          str: isinstance(raw, str), float: isinstance(raw, (int, float)) and not isinstance(raw, bool)}.get(tp)
    if not ok:
        name = getattr(tp, "__name__", str(tp))
        raise ValueError(f"{source}: {where} = {raw!r}; expected {'a number' if tp is float else 'a ' + name}")
    return float(raw) if tp is float else raw


def _build(cls: type, raw: object, source: str, where: str) -> object:
    if not isinstance(raw, dict):
        raise ValueError(f"{source}: {where} = {raw!r}; expected a table")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in fields(cls)]
    unknown = sorted(set(raw) - set(names))
    if unknown:
        raise ValueError(f"{source}: {where} has unknown keys {unknown}; expected keys from {names}")
    kwargs = {}
    for f in fields(cls):
        key = f"{where}.{f.name}" if where else f.name
        if f.name not in raw:
            if f.default is MISSING and f.default_factory is MISSING:
                raise ValueError(f"{source}: {key} is missing")
            continue
        kwargs[f.name] = _convert(hints[f.name], raw[f.name], source, key)
    try:
        return cls(**kwargs)
    except ValueError as exc:
        raise ValueError(f"{source}: {where or 'scenario'}: {exc}") from None


def parse_scenario(text: str, source: str = "<string>", base_dir: Path | None = None) -> Scenario:
    """A Scenario from TOML text; `[player] script = "file.toml"` loads a drive script relative to `base_dir`.

    Raises:
        ValueError: naming `source`, the field and the bad value (unknown key, missing field, wrong type,
        bad value, bad drive script).
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{source}: not valid TOML: {exc}") from None
    player = data.get("player")
    if isinstance(player, dict) and "script" in player:
        player = dict(player)
        script_path = player.pop("script")
        if not isinstance(script_path, str):
            raise ValueError(f"{source}: player.script = {script_path!r}; expected a path string")
        path = (base_dir or Path.cwd()) / script_path
        if not path.is_file():
            raise ValueError(f"{source}: player.script = {script_path!r}; no such file {path}")
        script = parse_drive_script(_read_text(path), str(path))
        if script.recording is not None:
            player["recording"] = {"steer": list(script.recording.steer), "pedal": list(script.recording.pedal),
                                   "rate_hz": script.recording.rate_hz}
        else:
            player["events"] = [{"t": e.t, "do": e.do, **({"value": e.value} if e.value is not None else {})}
                                for e in script.events]
        player.setdefault("route", list(script.route))
        if script.personality is not None:
            player.setdefault("personality", script.personality)
        data = {**data, "player": player}
    player = data.get("player")
    if isinstance(player, dict) and isinstance(player.get("params"), dict):
        # [player.params] overrides single fields of the personality's preset.
        name = player.get("personality", "calm")
        base = asdict(personality(name)) if name in PERSONALITIES else {}
        data = {**data, "player": {**player, "params": {**base, **player["params"]}}}
    return _build(Scenario, data, source, "")


def load_scenario(path: str | Path) -> Scenario:
    """Read and parse a scenario TOML file (read only); errors name the file, the field and the value."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"load_scenario: {p} is not a file")
    sc = parse_scenario(_read_text(p), str(p), p.parent)
    lm = scenario_lanemap(sc)  # cached; the lanes and positions the file names must be on this map
    starts = [("player.start", sc.player.start)] + [(f"cars[{i}].start", c.start) for i, c in enumerate(sc.cars)]
    lengths = {ln.lane_id: ln.length for ln in lm.lanes}
    for field, start in starts:
        if start.lane not in lengths:
            raise ValueError(f"{p}: {field}.lane = {start.lane}; expected a lane id of map {sc.map!r} (e.g. {sorted(lengths)[:6]})")
        if start.s > lengths[start.lane]:
            raise ValueError(f"{p}: {field}.s = {start.s}; expected at most lane {start.lane}'s length {lengths[start.lane]:.1f} [m]")
    lo, hi = lm.bounds_min - 200.0, lm.bounds_max + 200.0
    points = [(f"obstacles[{i}]", (o.x, o.y)) for i, o in enumerate(sc.obstacles)]
    points += [(f"pedestrians[{i}].path[{j}]", q) for i, w in enumerate(sc.pedestrians) for j, q in enumerate(w.path)]
    for field, q in points:
        if not (lo[0] <= q[0] <= hi[0] and lo[1] <= q[1] <= hi[1]):
            raise ValueError(f"{p}: {field} = {tuple(q)}; expected a point within 200 m of map {sc.map!r} "
                             f"(x {lo[0] + 200:.0f}..{hi[0] - 200:.0f}, y {lo[1] + 200:.0f}..{hi[1] - 200:.0f} [m])")
    return sc


def _read_text(path: Path) -> str:
    """A file's UTF-8 text; ValueError naming the file when it is not UTF-8 (e.g. binary) or unreadable."""
    try:
        return path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not a UTF-8 text file (byte {exc.start}: {exc.reason}); expected TOML text") from None
    except OSError as exc:
        raise ValueError(f"{path}: cannot be read ({exc.strerror or exc})") from None


# -------------------------------------------------------------------------------------------- registry
PRESETS: dict[str, Callable[[int], Scenario]] = {}


def register(fn: Callable[[int], Scenario]) -> Callable[[int], Scenario]:
    """Add a preset `def name(seed: int = 0) -> Scenario` under its function name; duplicates are refused."""
    if fn.__name__ in PRESETS:
        raise ValueError(f"register: scenario {fn.__name__!r} is already registered; known: {sorted(PRESETS)}")
    PRESETS[fn.__name__] = fn
    return fn


def get_scenario(name: str, seed: int = 0) -> Scenario:
    """The preset `name` built with `seed`; ValueError lists the known names."""
    if name not in PRESETS:
        raise ValueError(f"unknown scenario {name!r}; known scenarios: {sorted(PRESETS)}")
    return PRESETS[name](seed)


def with_duration(scenario: Scenario, seconds: float) -> Scenario:
    """The same scenario with another duration [s]."""
    return replace(scenario, duration_s=float(seconds))



# --------------------------------------------------------------------------------------------- presets
def _pose(town: Town, lane: int, s: float, d: float = 0.0) -> tuple[float, float, float]:
    """World (x, y, heading) at arc length s and offset d on a lane."""
    lm = town.lanemap
    s = min(max(s, 0.0), lm.lane(lane).length)
    x, y = lm.frenet_to_xy(lane, [s], [d])[0]
    return float(x), float(y), float(lm.lane_heading(lane, [s])[0])


def _cones(town: Town, lane: int, s_from: float, s_to: float, d: float, spacing: float = 3.0) -> list[Obstacle]:
    n = max(1, int(round((s_to - s_from) / spacing)) + 1)
    out = []
    for k in range(n):
        x, y, h = _pose(town, lane, s_from + k * (s_to - s_from) / max(n - 1, 1), d)
        out.append(Obstacle("cone", x, y, h))
    return out


def _barrier(town: Town, lane: int, s: float, d: float, across: bool = False) -> Obstacle:
    x, y, h = _pose(town, lane, s, d)
    return Obstacle("barrier", x, y, h + (math.pi / 2 if across else 0.0))


def _light_ids(town: Town, arms: str) -> list[int]:
    return [town.light_id(0, a) for a in arms]


@register
def curved_road(seed: int = 0) -> Scenario:
    """The paper's case 1: the player follows a two-way road with strong curves; oncoming traffic."""
    town = scenario_town("curved_road")
    back = town.road_lanes(0, -1)[0]
    cars = tuple(TrafficCar(Placement(back, s, 10.0)) for s in (200.0, 420.0))
    return Scenario("curved_road", "curved_road", PlayerSpec(Placement(town.road_lanes(0, 1)[0], 30.0, 10.0)),
                    duration_s=40.0, seed=seed, cars=cars)


@register
def intersection_construction(seed: int = 0) -> Scenario:
    """Case 3: the player turns left (W -> N) into a construction site, giving way to an oncoming car first.

    The southbound lane of the north road is closed next to the box (a barrier and a cone taper along the
    centre line) and cones line the right edge of the exit lane: the turn ends in a cone corridor.
    """
    town = scenario_town("intersection")
    app, onc = town.approach(0, "W")[0], town.approach(0, "E")[0]
    exit_lane, closed = town.exit(0, "N")[0], town.approach(0, "N")[0]
    L, closed_len = town.lanemap.lane(app).length, town.lanemap.lane(closed).length
    obstacles = _cones(town, exit_lane, 4.0, 19.0, -1.6)
    obstacles += _cones(town, closed, closed_len - 20.0, closed_len - 2.0, 1.0)
    obstacles += [_barrier(town, closed, closed_len - 21.5, 0.0, across=True)]
    lights = [LightTiming(i, 40.0, 3.0, 40.0, 0.0) for i in _light_ids(town, "EW")]
    lights += [LightTiming(i, 40.0, 3.0, 40.0, 43.0) for i in _light_ids(town, "NS")]
    player = PlayerSpec(Placement(app, L - 70.0, 10.0), route=("left",))
    oncoming = TrafficCar(Placement(onc, L - 85.0, 10.0), speed_factor=0.8, route=("straight",))
    return Scenario("intersection_construction", "intersection", player, duration_s=24.0, seed=seed,
                    observer=ObserverSpec(gap_m=12.0), cars=(oncoming,), obstacles=tuple(obstacles),
                    lights=tuple(lights))


@register
def red_light_construction(seed: int = 0) -> Scenario:
    """Case 4: the player heads for a red light past cones narrowing its lane, stops, and goes on green."""
    town = scenario_town("intersection")
    app = town.approach(0, "W")[0]
    L = town.lanemap.lane(app).length
    obstacles = _cones(town, app, L - 48.0, L - 30.0, -1.25) + [_barrier(town, app, L - 39.0, -2.7)]
    lights = [LightTiming(i, 15.0, 3.0, 20.0, 24.0) for i in _light_ids(town, "EW")]  # red until t = 14 s
    lights += [LightTiming(i, 15.0, 3.0, 20.0, 5.0) for i in _light_ids(town, "NS")]
    player = PlayerSpec(Placement(app, L - 80.0, 10.0), route=("straight",))
    return Scenario("red_light_construction", "intersection", player, duration_s=24.0, seed=seed,
                    obstacles=tuple(obstacles), lights=tuple(lights))


@register
def pedestrian_crossing(seed: int = 0) -> Scenario:
    """Case 2: a pedestrian steps onto a mid-block crosswalk ahead of the fast player, who brakes hard."""
    town = scenario_town("crossing")
    cw = town.road_crosswalks(0)[0]
    player = PlayerSpec(Placement(town.road_lanes(0, 1)[0], 30.0, 12.0))
    return Scenario("pedestrian_crossing", "crossing", player, duration_s=16.0, seed=seed,
                    pedestrians=(Walker(start_time_s=6.4, speed=1.4, crosswalk=cw),))


@register
def red_light_offence(seed: int = 0) -> Scenario:
    """Case 5: the player drives through a red light on purpose (the light is red for its whole approach)."""
    town = scenario_town("intersection")
    app = town.approach(0, "W")[0]
    L = town.lanemap.lane(app).length
    lights = [LightTiming(i, 10.0, 3.0, 25.0, 13.0) for i in _light_ids(town, "EW")]  # red for t in [0, 25) s
    lights += [LightTiming(i, 20.0, 3.0, 15.0, 0.0) for i in _light_ids(town, "NS")]
    player = PlayerSpec(Placement(app, L - 120.0, 11.0), personality="sporty", route=("straight",),
                        events=(ScriptEvent(0.0, "run_red_light"),))
    return Scenario("red_light_offence", "intersection", player, duration_s=18.0, seed=seed,
                    lights=tuple(lights), red_light_run_prob=1.0)


@register
def lane_change(seed: int = 0) -> Scenario:
    """Multi-lane road: the player overtakes a slow car with a lane change left, then changes back."""
    town = scenario_town("multilane")
    right, middle, left = town.road_lanes(0, 1)
    player = PlayerSpec(Placement(right, 50.0, 13.0), events=(
        ScriptEvent(3.0, "lane_change_left"), ScriptEvent(14.0, "lane_change_left"),
        ScriptEvent(24.0, "lane_change_right")))
    cars = (TrafficCar(Placement(right, 110.0, 9.0), speed_factor=0.55),
            TrafficCar(Placement(left, 30.0, 12.0), speed_factor=0.7))
    return Scenario("lane_change", "multilane", player, duration_s=32.0, seed=seed, cars=cars)


@register
def random_town(seed: int = 0) -> Scenario:
    """A seeded town (town seed = seed) mixing everything: traffic, personalities, routes, lane changes,
    lights, red-light running, pedestrians on crosswalks and a construction site."""
    town = scenario_town("town", seed)
    lm = town.lanemap
    rng = np.random.default_rng([seed, 2019])
    dead = dead_ends(lm)
    road_lanes = [ln for ln in lm.lanes if ln.intersection_id == -1 and ln.length >= 60.0 and ln.lane_id not in dead]
    start = road_lanes[int(rng.integers(len(road_lanes)))]
    duration = 60.0
    events = tuple(sorted((ScriptEvent(round(float(rng.uniform(2, duration - 10)), 1),
                                       str(rng.choice(["lane_change_left", "lane_change_right"]))) for _ in range(2)),
                          key=lambda e: e.t))
    player = PlayerSpec(Placement(start.lane_id, round(float(rng.uniform(30.0, start.length - 15.0)), 2),
                                  round(float(rng.uniform(5.0, 10.0)), 2)),
                        personality=str(rng.choice(list(PERSONALITIES))),
                        route=tuple(str(r) for r in rng.choice(list(INTENTIONS), size=8)), events=events)
    walkers = []
    for cw in rng.permutation(len(lm.crosswalks))[:6]:
        walkers.append(Walker(start_time_s=round(float(rng.uniform(0.0, duration - 10.0)), 1),
                              speed=round(float(rng.uniform(1.0, 1.8)), 2), crosswalk=int(cw),
                              reverse=bool(rng.integers(2))))
    # A construction site on the right edge of the rightmost lane of some other road.
    rights = [town.road_lanes(r.road_id, d)[0] for r in town.spec.roads for d in (1, -1) if town.road_lanes(r.road_id, d)]
    rights = [lid for lid in rights if lid != start.lane_id and lm.lane(lid).length >= 80.0]
    obstacles: list[Obstacle] = []
    if rights:
        site = int(rights[int(rng.integers(len(rights)))])
        half = 0.5 * lm.lane(site).width
        mid = lm.lane(site).length / 2
        obstacles = _cones(town, site, mid - 6.0, mid + 6.0, -(half - 0.35)) + [
            _barrier(town, site, mid, -(half + 0.5))]
    return Scenario("random_town", "town", player, duration_s=duration, seed=seed, town_seed=seed,
                    traffic=int(rng.integers(5, 11)), pedestrians=tuple(walkers), obstacles=tuple(obstacles),
                    red_light_run_prob=round(float(rng.uniform(0.05, 0.25)), 3))


# -------------------------------------------------------------------------- validation scenes of the paper cases' kinds
# On generated training towns (seeds below the evaluation seeds), with their own geometry, speeds and timings: the
# kinds of situation the paper cases test, for choosing predictor settings without the evaluation scenes.
_OPPOSITE = {"E": "W", "W": "E", "N": "S", "S": "N"}
_LEFT_OF = {"W": "N", "N": "E", "E": "S", "S": "W"}  # the exit arm of a left turn from each approach arm


def _arm_choices(town: Town, ok: Callable[[int, str], bool]) -> list[tuple[int, str]]:
    """(node, approach arm) pairs of the town's intersections that pass `ok`, in a fixed order."""
    return [(n.node_id, a) for n in town.spec.intersections for a in n.arms if ok(n.node_id, a)]


def _approach_len(town: Town, node: int, arm: str) -> float:
    """Length [m] of the rightmost lane entering `node` from `arm` (0 where there is none)."""
    try:
        lanes = town.approach(node, arm)
    except KeyError:
        return 0.0
    return town.lanemap.lane(lanes[0]).length if lanes else 0.0


def _signalised(town: Town, node: int, arm: str) -> bool:
    return _approach_len(town, node, arm) > 0 and town.light_id(node, arm) >= 0


def _green_for(town: Town, node: int, arm: str) -> list[LightTiming]:
    """Light timings holding `arm` and its opposite GREEN for 40 s and the crossing arms RED meanwhile."""
    along, across = (arm, _OPPOSITE[arm]), (_LEFT_OF[arm], _LEFT_OF[_OPPOSITE[arm]])
    return [LightTiming(town.light_id(node, a), 40.0, 3.0, 40.0, offset)
            for arms, offset in ((along, 0.0), (across, 43.0)) for a in arms if _signalised(town, node, a)]


@register
def give_way_town(seed: int = 0) -> Scenario:
    """A validation scene like `intersection_construction` on training town `seed`: the player turns left at a
    4-way junction across an oncoming car that goes straight (both on GREEN), so it gives way first; start
    distances, speeds and the oncoming car's pace are drawn from the seed."""
    town = scenario_town("town", seed)
    rng = np.random.default_rng([seed, 7101])

    def ok(node: int, arm: str) -> bool:
        opp = _OPPOSITE[arm]
        return (town.connectors(node, arm, _LEFT_OF[arm]) != () and town.connectors(node, opp, arm) != ()
                and _approach_len(town, node, arm) >= 90.0 and _approach_len(town, node, opp) >= 100.0)

    choices = _arm_choices(town, ok)
    if not choices:
        raise ValueError(f"give_way_town: town {seed} has no 4-way junction with long enough approaches; "
                         "expected another seed")
    node, arm = choices[int(rng.integers(len(choices)))]
    opp = _OPPOSITE[arm]
    lm = town.lanemap  # the lanes that lead into the left turn and into the oncoming car's straight way
    app = lm.predecessors(town.connectors(node, arm, _LEFT_OF[arm])[0])[0]
    onc = lm.predecessors(town.connectors(node, opp, arm)[0])[0]
    la, lo = lm.lane(app).length, lm.lane(onc).length
    d_player = float(rng.uniform(55.0, min(85.0, la - 25.0)))
    d_onc = d_player * float(rng.uniform(0.55, 0.85))  # the oncoming car reaches the box first: the player waits
    player = PlayerSpec(Placement(app, round(la - d_player, 2), round(float(rng.uniform(8.0, 11.0)), 2)),
                        personality=str(rng.choice(list(PERSONALITIES))), route=("left", "straight"))
    oncoming = TrafficCar(Placement(onc, round(max(lo - d_onc, 5.0), 2), round(float(rng.uniform(9.0, 12.0)), 2)),
                          speed_factor=round(float(rng.uniform(0.8, 1.0)), 2), route=("straight",))
    return Scenario("give_way_town", "town", player, duration_s=24.0, seed=seed, town_seed=seed,
                    observer=ObserverSpec(gap_m=12.0), cars=(oncoming,), lights=tuple(_green_for(town, node, arm)),
                    traffic=int(rng.integers(2, 6)))


@register
def red_light_town(seed: int = 0) -> Scenario:
    """A validation scene like the two red-light cases on training town `seed`: the player approaches a junction
    whose light is RED when it arrives and turns GREEN after a drawn wait; with a drawn chance (0.3) it is a
    sporty driver who runs the red light instead."""
    town = scenario_town("town", seed)
    rng = np.random.default_rng([seed, 7102])
    choices = _arm_choices(town, lambda node, arm: _signalised(town, node, arm) and _approach_len(town, node, arm) >= 100.0)
    if not choices:
        raise ValueError(f"red_light_town: town {seed} has no signalised approach of 100 m; expected another seed")
    node, arm = choices[int(rng.integers(len(choices)))]
    app = town.approach(node, arm)[0]
    la = town.lanemap.lane(app).length
    runs = bool(rng.random() < 0.3)
    v0 = float(rng.uniform(9.0, 12.5))
    red_for = float(rng.uniform(10.0, 16.0))  # [s] from the start until the light turns GREEN
    # own arm: RED for t in [0, red_for) (phase = (t + offset) mod cycle, GREEN first); the crossing arms the opposite
    lights = [LightTiming(town.light_id(node, a), 15.0, 3.0, red_for, 18.0)
              for a in (arm, _OPPOSITE[arm]) if _signalised(town, node, a)]
    lights += [LightTiming(town.light_id(node, a), red_for - 3.0, 3.0, 18.0, 0.0)
               for a in (_LEFT_OF[arm], _OPPOSITE[_LEFT_OF[arm]]) if _signalised(town, node, a)]
    player = PlayerSpec(Placement(app, round(la - float(rng.uniform(75.0, min(110.0, la - 25.0))), 2), round(v0, 2)),
                        personality="sporty" if runs else str(rng.choice(list(PERSONALITIES))),
                        route=("straight", "straight"),
                        events=(ScriptEvent(0.0, "run_red_light"),) if runs else ())
    return Scenario("red_light_town", "town", player, duration_s=24.0, seed=seed, town_seed=seed,
                    lights=tuple(lights), traffic=int(rng.integers(2, 6)), red_light_run_prob=1.0 if runs else 0.0)


@register
def crosswalk_town(seed: int = 0) -> Scenario:
    """A validation scene like `pedestrian_crossing` on training town `seed`: the player drives straight through a
    junction on GREEN while a pedestrian walks over the crosswalk at the box's entry, timed to step into the player's
    lane when it is 15-35 m away (start distance, speed, the walker's pace and side drawn from the seed)."""
    town = scenario_town("town", seed)
    lm = town.lanemap
    rng = np.random.default_rng([seed, 7103])
    choices = []
    for node, arm in _arm_choices(town, lambda n, a: _signalised(town, n, a) and _approach_len(town, n, a) >= 100.0):
        for conn in town.connectors(node, arm, _OPPOSITE[arm])[:1]:
            for cw in lm.crosswalks:
                mid = np.add(cw.p0, cw.p1)[None] / 2
                _, s_c, d_c = lm.project(mid, lane_id=conn)
                if abs(float(d_c[0])) < 2.5 and float(s_c[0]) < 0.5 * lm.lane(conn).length:
                    choices.append((node, arm, conn, cw, float(s_c[0])))
    if not choices:
        raise ValueError(f"crosswalk_town: town {seed} has no crosswalk at a signalised straight entry; expected another seed")
    node, arm, conn, cw, s_c = choices[int(rng.integers(len(choices)))]
    app = town.approach(node, arm)[0]
    la = lm.lane(app).length
    d_line = float(rng.uniform(60.0, min(90.0, la - 25.0)))  # [m] player start before the end of its approach lane
    v0, walk = float(rng.uniform(9.0, 12.5)), float(rng.uniform(1.0, 1.8))
    reverse = bool(rng.integers(2))
    start = np.asarray(cw.p1 if reverse else cw.p0, dtype=float)
    meet = lm.frenet_to_xy(conn, [s_c], [0.0])[0]
    to_lane = max(float(np.hypot(*(meet - start))) - 1.75, 0.0)  # [m] the walker's way to the near edge of the lane
    gap = float(rng.uniform(15.0, 35.0))  # [m] the player's distance to the crosswalk when the walker steps in
    t_walk = max((d_line + s_c - gap) / v0 - to_lane / walk, 0.0)
    player = PlayerSpec(Placement(app, round(la - d_line, 2), round(v0, 2)),
                        personality=str(rng.choice(list(PERSONALITIES))), route=("straight", "straight"))
    walker = Walker(start_time_s=round(t_walk, 1), speed=round(walk, 2), crosswalk=cw.crosswalk_id, reverse=reverse)
    return Scenario("crosswalk_town", "town", player, duration_s=20.0, seed=seed, town_seed=seed,
                    pedestrians=(walker,), lights=tuple(_green_for(town, node, arm)), traffic=int(rng.integers(2, 6)))


@register
def curvy_road(seed: int = 0) -> Scenario:
    """A validation scene like `curved_road` on a drawn road of strong curves (`generate_curvy_road`, seed `seed`):
    the player follows it with two oncoming cars; start, speed and personality drawn from the seed."""
    town = scenario_town("curvy_road", seed)
    rng = np.random.default_rng([seed, 7104])
    back = town.road_lanes(0, -1)[0]
    back_len = town.lanemap.lane(back).length
    cars = tuple(TrafficCar(Placement(back, round(float(rng.uniform(lo, hi)) * back_len, 2),
                                      round(float(rng.uniform(8.0, 11.0)), 2)))
                 for lo, hi in ((0.2, 0.4), (0.55, 0.75)))
    player = PlayerSpec(Placement(town.road_lanes(0, 1)[0], round(float(rng.uniform(20.0, 40.0)), 2),
                                  round(float(rng.uniform(8.0, 12.0)), 2)),
                        personality=str(rng.choice(list(PERSONALITIES))))
    return Scenario("curvy_road", "curvy_road", player, duration_s=40.0, seed=seed, town_seed=seed, cars=cars)


@register
def overtake_road(seed: int = 0) -> Scenario:
    """A validation scene like `lane_change` on a drawn multi-lane road (`generate_multilane_road`, seed `seed`): the
    player closes in on a slow car in the right lane, changes left to pass it (on three lanes sometimes once more)
    and back right once past it; on three lanes another car drives in the leftmost lane. Gaps, speeds and timings
    are drawn from the seed."""
    town = scenario_town("multilane_road", seed)
    rng = np.random.default_rng([seed, 7105])
    lanes = town.road_lanes(0, 1)  # right to left
    limit = town.lanemap.lane(lanes[0]).speed_limit
    s0, v0 = float(rng.uniform(40.0, 60.0)), float(rng.uniform(11.0, 14.0))
    gap, slow = float(rng.uniform(45.0, 75.0)), float(rng.uniform(0.45, 0.6))
    t_left = float(rng.uniform(2.5, 5.0))
    events = [ScriptEvent(round(t_left, 1), "lane_change_left")]
    if len(lanes) > 2 and rng.random() < 0.5:
        events.append(ScriptEvent(round(t_left + float(rng.uniform(6.0, 9.0)), 1), "lane_change_left"))
    # back to the right once past the slow car with 10 m to spare (closing at about 0.9 - slow of the limit)
    t_back = t_left + (gap + 10.0) / ((0.9 - slow) * limit) + float(rng.uniform(0.5, 2.0))
    events.append(ScriptEvent(round(max(t_back, events[-1].t + 6.0), 1), "lane_change_right"))
    player = PlayerSpec(Placement(lanes[0], round(s0, 2), round(v0, 2)), events=tuple(events))
    cars = [TrafficCar(Placement(lanes[0], round(s0 + gap, 2), round(slow * limit, 2)), speed_factor=round(slow, 2))]
    if len(lanes) > 2:  # a car in the leftmost lane behind the player (on two lanes it would block the pass)
        cars.append(TrafficCar(Placement(lanes[-1], round(float(rng.uniform(15.0, 35.0)), 2),
                                         round(float(rng.uniform(10.0, 13.0)), 2)),
                               speed_factor=round(float(rng.uniform(0.65, 0.8)), 2)))
    return Scenario("overtake_road", "multilane_road", player, duration_s=34.0, seed=seed, town_seed=seed,
                    cars=tuple(cars))


LANE_KEEP_MIN_S = 10.0  # [s] a highway driver's scripted lane changes start at least this far apart


def _spaced(events: list[ScriptEvent], last_s: float) -> tuple[ScriptEvent, ...]:
    """Timed lane changes moved later where needed so that each starts LANE_KEEP_MIN_S after the one before (a
    3-5 s change, then several seconds in the new lane, as highway drivers do), dropping those past `last_s` [s]."""
    out: list[ScriptEvent] = []
    for ev in events:
        t = ev.t if not out else max(ev.t, round(out[-1].t + LANE_KEEP_MIN_S, 1))
        if t <= last_s:
            out.append(replace(ev, t=t))
    return tuple(out)


@register
def random_highway(seed: int = 0) -> Scenario:
    """A seeded highway (`generate_highway`, town seed = seed): the player at 75-100 % of an 80-120 km/h limit
    with 1-4 lane changes at least LANE_KEEP_MIN_S apart, 12-20 autopilot cars at their own speed factors; the
    highway-speed training scenes."""
    town = scenario_town("highway", seed)
    lm = town.lanemap
    rng = np.random.default_rng([seed, 2020])
    lanes = town.road_lanes(0, 1)
    start = lanes[int(rng.integers(len(lanes)))]
    limit = lm.lane(start).speed_limit
    duration = 40.0
    events = _spaced(sorted((ScriptEvent(round(float(rng.uniform(2, duration - 6)), 1),
                                         str(rng.choice(["lane_change_left", "lane_change_right"])))
                             for _ in range(int(rng.integers(2, 5)))), key=lambda e: e.t), duration - 6)
    player = PlayerSpec(Placement(start, round(float(rng.uniform(80.0, 300.0)), 2),
                                  round(float(rng.uniform(0.75, 1.0)) * limit, 2)),
                        personality=str(rng.choice(list(PERSONALITIES))), events=events)
    return Scenario("random_highway", "highway", player, duration_s=duration, seed=seed, town_seed=seed,
                    traffic=int(rng.integers(12, 21)))


@register
def highway_traffic(seed: int = 0) -> Scenario:
    """A busy `random_highway` with a varied traffic population (`Scenario.traffic_drivers = "varied"`): twice the
    autopilots (24-40), each with its own time headway, acceleration and comfortable deceleration
    (`sim.driver_spec.VARIED_TRAFFIC`), so cars meet slower ones and some close in and brake late while others
    keep long gaps; the same map and player as random_highway of the seed. A training scene (the follower model is
    checked on it), not an evaluation one."""
    base = random_highway(seed)
    return replace(base, name="highway_traffic", traffic=min(2 * base.traffic, 40), traffic_drivers="varied")


@register
def highway_overtaking(seed: int = 0) -> Scenario:
    """`highway_traffic` whose drivers pass slower cars (`Scenario.traffic_drivers = "overtaking"`): most autopilots
    that close in on a slower leader change to a free neighbour lane instead of settling behind it, and keep right
    again once the right lane is clear, as real highway drivers do. A training scene, not an evaluation one."""
    return replace(highway_traffic(seed), name="highway_overtaking", traffic_drivers="overtaking")


JAM_GAP_M = (9.0, 18.0)  # [m] rear axle to rear axle between neighbours of a queue at the start (bumper gap 4.5-13.5 m)
JAM_SPEED_MAX = 15.0  # [m/s] the fastest set speed of a stop-and-go timeline


def stop_and_go(rng, duration: float, v0: float) -> tuple[ScriptEvent, ...]:
    """A stop-and-go timeline from t = 0: a new set speed every 3-8 s, a random walk (steps of sigma 4 m/s) in
    [0, JAM_SPEED_MAX] with a standstill one time in ten, and a 0.5-1.5 s hard brake before one change in seven."""
    events, t, v = [], 0.0, v0
    while t < duration - 2.0:
        if t > 0 and rng.random() < 0.15:
            events.append(ScriptEvent(t, "brake_hard", round(float(rng.uniform(0.5, 1.5)), 1)))
        v = 0.0 if (t > 0 and rng.random() < 0.1) else float(np.clip(v + rng.normal(0.0, 4.0), 0.0, JAM_SPEED_MAX))
        events.append(ScriptEvent(t, "set_speed", round(v, 2)))
        t = round(t + float(rng.uniform(3.0, 8.0)), 1)
    return tuple(events)


@register
def highway_jam(seed: int = 0) -> Scenario:
    """A seeded stop-and-go queue on a highway (`generate_highway`, town seed = seed), as on a congested urban freeway:
    the player heads a queue in one lane and drives a stop-and-go timeline (`stop_and_go`: set speeds 0-15 m/s
    every 3-8 s, sometimes a standstill or a hard brake); 6-10 autopilots queue behind the observer in its lane;
    every other lane of that direction is headed by a scripted driver with its own stop-and-go timeline and
    4-8 autopilots queued behind it. The queues' autopilots would cruise at 70-100 % of the 80-120 km/h limit;
    the heads hold them back, so their speeds follow the heads' waves, later and smoothed. A training scene like
    random_highway (60 s); none of its parameters comes from a recording."""
    town = scenario_town("highway", seed)
    rng = np.random.default_rng([seed, 2021])
    lanes = town.road_lanes(0, 1)
    k = int(rng.integers(len(lanes)))
    duration = 60.0
    head = round(float(rng.uniform(600.0, 900.0)), 2)
    v0 = round(float(rng.uniform(4.0, 12.0)), 2)
    player = PlayerSpec(Placement(lanes[k], head, v0), personality=str(rng.choice(list(PERSONALITIES))),
                        events=stop_and_go(rng, duration, v0))
    observer = ObserverSpec()

    def queue(lane: int, s: float, n: int, speed: float) -> list[TrafficCar]:
        out = []
        for _ in range(n):
            s -= float(rng.uniform(*JAM_GAP_M))
            out.append(TrafficCar(Placement(lane, round(s, 2), round(speed, 2)),
                                  speed_factor=round(float(rng.uniform(0.7, 1.0)), 3)))
        return out

    cars = queue(lanes[k], head - observer.gap_m - 4.5, int(rng.integers(6, 11)), v0)
    for lane in lanes:
        if lane != lanes[k]:
            v_head = round(float(rng.uniform(4.0, 12.0)), 2)
            s_head = head + float(rng.uniform(-30.0, 30.0))
            cars.append(TrafficCar(Placement(lane, round(s_head, 2), v_head), events=stop_and_go(rng, duration, v_head)))
            cars += queue(lane, s_head, int(rng.integers(4, 9)), v_head)
    return Scenario("highway_jam", "highway", player, duration_s=duration, seed=seed, town_seed=seed,
                    observer=observer, cars=tuple(cars))


@register
def highway_jam_reactive(seed: int = 0) -> Scenario:
    """`highway_jam` whose queued autopilots react with a lag (`Scenario.traffic_drivers = "reactive"`: each applies its
    car-following command 0.5-1.2 s after deciding it, `sim.driver_spec.REACTION_S`), as human drivers do: a follower
    whose leader brakes keeps its pace for a moment before it brakes too. A training scene, not an evaluation one."""
    return replace(highway_jam(seed), name="highway_jam_reactive", traffic_drivers="reactive")
