"""CommonRoad scenarios: XML reader (2020a and 2018b) into `LaneMap` + tracks, 2020a writer, bird's-eye figure.

Conventions of the reader (commonroad-io is not needed; the standard library parser is used):

* Lanelets become `Lane`s with the lanelet id as lane id. The centre line is the mean of the two bounds
  (pointwise when they have equal point counts, as CommonRoad lanelets normally do; otherwise both are first
  resampled to the same count at equal arc-length fractions).
* `<lineMarking>`: solid / broad_solid -> SOLID, dashed / broad_dashed -> BROKEN, no_marking -> NONE. A bound
  without a marking (all of 2018b) or marked `unknown` is BROKEN when a same-direction lanelet lies on that
  side (lane changes allowed, as NGSIM drivers do), NONE on an intersection's connector lanelet (unmarked,
  as in the simulator's towns), and SOLID otherwise (a road edge).
* Successors carry the policy they realise, from the heading change between the lanelet's end and the
  successor's end: > +30 deg TURN_LEFT, < -30 deg TURN_RIGHT, else FORWARD; except that an intersection's
  `successorsLeft/Right/Straight` decide for the edges from its incoming lanelets (in Peachtree the listed
  connectors start straight and turn only in the lanelet after them). `adjacentLeft/Right` with
  `drivingDir="same"` are the left/right neighbours; opposite-direction ones are not neighbours.
* Speed limit: 2018b `<speedLimit>`, or a 2020a traffic sign (ids R2-1, 274 or MAX_SPEED) referenced by the
  lanelet; otherwise `DEFAULT_SPEED_LIMIT` (13.9 m/s, 50 km/h), or `HIGHWAY_SPEED_LIMIT` (29.06 m/s, 65 mph)
  when the scenario is tagged highway / interstate.
* Traffic lights get `light_id` 0..L-1 in file order (so `Snapshot.light_phases` can be indexed by it);
  `CommonRoadScenario.light_ids` keeps the CommonRoad ids. A cycle is rotated to start at green (yellow ->
  amber, red and redYellow -> red) and CommonRoad's phase at step t, position (t - timeOffset) mod cycle,
  is reproduced by `TrafficLight.phase(t, dt)`.
* Stop lines: each `<stopLine>` (its two points, or the lanelet's end when it has none) and each lanelet with
  a `trafficLightRef` but no stop line (the light acts at the lanelet's end) gives a `StopLine`.
* Connector lanelets listed as successors of an intersection's incomings get `intersection_id` = its id.
* Tracks hold the CommonRoad reference point (the centre of the obstacle's shape), initial state included.
"""

from __future__ import annotations

import io
import math
import os
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim.lanemap import Lane, LaneMap, StopLine, TrafficLight, arc_length
from sim.types import BoundaryType, Policy

DEFAULT_SPEED_LIMIT = 13.9  # [m/s] lanelets without a limit (50 km/h)
HIGHWAY_SPEED_LIMIT = 29.06  # [m/s] ... in scenarios tagged highway/interstate (65 mph)
TURN_THRESHOLD_DEG = 30.0  # [deg] heading change that makes a successor a turn
SUPPORTED_VERSIONS = ("2018a", "2018b", "2020a")
SPEED_SIGN_IDS = ("R2-1", "274", "MAX_SPEED")
VEHICLE_TYPES = ("car", "truck", "bus", "motorcycle", "priorityVehicle", "taxi", "parkedVehicle", "unknown")
LANELET_ID_SHIFT = 100_000  # writer: added to lane ids that would clash with obstacle ids (see write_commonroad)

_MARKINGS = {
    "solid": BoundaryType.SOLID,
    "broad_solid": BoundaryType.SOLID,
    "dashed": BoundaryType.BROKEN,
    "broad_dashed": BoundaryType.BROKEN,
    "no_marking": BoundaryType.NONE,
}
_WRITE_MARKING = {BoundaryType.SOLID: "solid", BoundaryType.BROKEN: "dashed", BoundaryType.NONE: "no_marking"}


@dataclass(frozen=True)
class Track:
    """The recorded trajectory of one dynamic obstacle, one row per consecutive time step.

    Attributes:
        obstacle_id: CommonRoad obstacle id (agent id for exported sim episodes).
        time_steps: (T,) int consecutive time steps (multiply by the scenario's dt for seconds).
        xy: (T, 2) [m] world frame, centre of the obstacle's shape.
        yaw: (T,) [rad] orientation as recorded.
        v: (T,) [m/s] speed.
        length, width: [m] footprint.
        kind: CommonRoad obstacle type ("car", "truck", ...).
    """

    obstacle_id: int
    time_steps: np.ndarray  # (T,) int
    xy: np.ndarray  # (T, 2) [m]
    yaw: np.ndarray  # (T,) [rad]
    v: np.ndarray  # (T,) [m/s]
    length: float = 4.5  # [m]
    width: float = 1.8  # [m]
    kind: str = "car"

    def __post_init__(self) -> None:
        ts = np.asarray(self.time_steps)
        if ts.ndim != 1 or len(ts) < 1 or not np.issubdtype(ts.dtype, np.integer):
            raise ValueError(f"track {self.obstacle_id} time_steps: expected a non-empty (T,) int array, got {ts!r}")
        gaps = np.flatnonzero(np.diff(ts) != 1)
        if len(gaps):
            raise ValueError(
                f"track {self.obstacle_id} time_steps jump from {ts[gaps[0]]} to {ts[gaps[0] + 1]}; "
                "expected consecutive steps"
            )
        arrays = {"xy": (len(ts), 2), "yaw": (len(ts),), "v": (len(ts),)}
        for name, shape in arrays.items():
            arr = np.asarray(getattr(self, name), dtype=float)
            if arr.shape != shape or not np.all(np.isfinite(arr)):
                raise ValueError(f"track {self.obstacle_id} {name}: expected finite shape {shape}, got {arr.shape}")
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "time_steps", ts.astype(np.int64))
        for name in ("length", "width"):
            if not getattr(self, name) > 0:
                raise ValueError(f"track {self.obstacle_id} {name} = {getattr(self, name)!r}; expected > 0 [m]")

    def index_of(self, time_step: int) -> int | None:
        """Row of `time_step`, or None when the obstacle is not recorded then."""
        k = int(time_step) - int(self.time_steps[0])
        return k if 0 <= k < len(self.time_steps) else None


@dataclass(frozen=True)
class CommonRoadScenario:
    """A loaded CommonRoad scenario.

    Attributes:
        benchmark_id: the file's benchmarkID.
        dt: [s] time-step size.
        lanemap: the lanelet network as a `LaneMap` (name = benchmark_id).
        tracks: every dynamic obstacle's trajectory.
        static_obstacles: footprints, each a (K, 2) [m] world polygon.
        light_ids: CommonRoad id of each TrafficLight, indexed by its light_id.
        source: the file read ("" for a buffer).
    """

    benchmark_id: str
    dt: float  # [s]
    lanemap: LaneMap
    tracks: tuple[Track, ...]
    static_obstacles: tuple[np.ndarray, ...] = ()
    light_ids: tuple[int, ...] = ()
    source: str = ""

    def __post_init__(self) -> None:
        if not (self.dt > 0 and math.isfinite(self.dt)):
            raise ValueError(f"CommonRoadScenario.dt = {self.dt!r}; expected a positive step [s]")

    def track(self, obstacle_id: int) -> Track:
        """Track by obstacle id; KeyError names the id."""
        for tr in self.tracks:
            if tr.obstacle_id == obstacle_id:
                return tr
        raise KeyError(f"obstacle {obstacle_id} not in scenario {self.benchmark_id!r}")


# ---------------------------------------------------------------------------------------------------- reader
class _Ctx:
    """Error-message helper: names the file in every error."""

    def __init__(self, src: str) -> None:
        self.src = src

    def fail(self, what: str) -> ValueError:
        return ValueError(f"{self.src}: {what}")


def _el(e: ET.Element) -> str:
    return f'<{e.tag} id="{e.get("id")}">'


def _float(c: _Ctx, owner: ET.Element, node: ET.Element | None, what: str) -> float:
    """A float from `node` text, or from <exact> or the middle of <intervalStart>/<intervalEnd> below it."""
    if node is None:
        raise c.fail(f"{_el(owner)} has no <{what}>")
    try:
        if node.find("exact") is not None:
            return float(node.findtext("exact"))
        if node.find("intervalStart") is not None:
            return 0.5 * (float(node.findtext("intervalStart")) + float(node.findtext("intervalEnd")))
        return float(node.text)
    except (TypeError, ValueError):
        raise c.fail(f"{_el(owner)} <{what}> is not a number") from None


def _points(c: _Ctx, owner: ET.Element, node: ET.Element | None, what: str) -> np.ndarray:
    if node is None:
        raise c.fail(f"{_el(owner)} has no <{what}>")
    pts = [(_float(c, owner, p.find("x"), "x"), _float(c, owner, p.find("y"), "y")) for p in node.findall("point")]
    return np.array(pts, dtype=float).reshape(-1, 2)


def _heading_end(poly: np.ndarray) -> float:
    d = poly[-1] - poly[-2]
    return math.atan2(d[1], d[0])


def _centerline(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    if len(left) != len(right):
        n = max(len(left), len(right))
        left, right = (_resample_count(p, n) for p in (left, right))
    return 0.5 * (left + right)


def _resample_count(poly: np.ndarray, n: int) -> np.ndarray:
    s = arc_length(poly)
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, poly[:, 0]), np.interp(t, s, poly[:, 1])], axis=1)


def _arc_position(poly: np.ndarray, p: np.ndarray) -> float:
    """Arc length [m] of the point of `poly` nearest to `p`."""
    a, d = poly[:-1], np.diff(poly, axis=0)
    t = np.clip(np.einsum("mk,mk->m", p - a, d) / np.maximum(np.einsum("mk,mk->m", d, d), 1e-12), 0.0, 1.0)
    k = int(np.argmin(np.linalg.norm(a + t[:, None] * d - p, axis=1)))
    return float(arc_length(poly)[k] + t[k] * np.linalg.norm(d[k]))


def _light(c: _Ctx, e: ET.Element, index: int, dt: float) -> TrafficLight:
    cyc = e.find("cycle")
    elems = [] if cyc is None else cyc.findall("cycleElement")
    phases = [(int(_float(c, e, ce.find("duration"), "duration")), ce.findtext("color", "").strip()) for ce in elems]
    if not any(col == "green" for _, col in phases):
        raise c.fail(f"{_el(e)} cycle has no green element; expected green, yellow and red durations")
    g0 = next(i for i, (_, col) in enumerate(phases) if col == "green")
    before = sum(d for d, _ in phases[:g0])
    order, dur = {"green": 0, "yellow": 1, "red": 2, "redYellow": 2}, [0, 0, 0]
    stage = 0
    for d, col in phases[g0:] + phases[:g0]:
        if col not in order or order[col] < stage:
            raise c.fail(f"{_el(e)} cycle color {col!r} out of order; expected green, yellow, red (redYellow)")
        stage = order[col]
        dur[stage] += d
    offset = int(_float(c, e, cyc.find("timeOffset"), "timeOffset")) if cyc.find("timeOffset") is not None else 0
    cycle_s = sum(dur) * dt
    pos = _points(c, e, e.find("position"), "position")
    return TrafficLight(
        light_id=index,
        position=(float(pos[0, 0]), float(pos[0, 1])) if len(pos) else (0.0, 0.0),
        green_s=dur[0] * dt,
        amber_s=dur[1] * dt,
        red_s=dur[2] * dt,
        offset_s=(-(offset + before) * dt) % cycle_s,
    )


def _state(c: _Ctx, owner: ET.Element, s: ET.Element) -> tuple[int, float, float, float, float | None]:
    pos = s.find("position")
    pt = None if pos is None else pos.find("point")
    if pt is None and pos is not None:
        pt = next((q for q in (pos.find("rectangle/center"), pos.find("circle/center")) if q is not None), None)
    if pt is None:
        raise c.fail(f"{_el(owner)} state has no <position><point>")
    t = _float(c, owner, s.find("time"), "time")
    if t != int(t):
        raise c.fail(f"{_el(owner)} state time {t} is not an integer time step")
    v = s.find("velocity")
    return (
        int(t),
        _float(c, owner, pt.find("x"), "x"),
        _float(c, owner, pt.find("y"), "y"),
        _float(c, owner, s.find("orientation"), "orientation"),
        None if v is None else _float(c, owner, v, "velocity"),
    )


def _shape_size(c: _Ctx, e: ET.Element) -> tuple[float, float]:
    rect, circ, poly = e.find("shape/rectangle"), e.find("shape/circle"), e.find("shape/polygon")
    if rect is not None:
        return _float(c, e, rect.find("length"), "length"), _float(c, e, rect.find("width"), "width")
    if circ is not None:
        r = _float(c, e, circ.find("radius"), "radius")
        return 2 * r, 2 * r
    if poly is not None:
        ext = np.ptp(_points(c, e, poly, "polygon"), axis=0)
        return float(ext[0]), float(ext[1])
    raise c.fail(f"{_el(e)} has no rectangle, circle or polygon <shape>")


def _track(c: _Ctx, e: ET.Element, dt: float) -> Track:
    init = e.find("initialState")
    if init is None:
        raise c.fail(f"{_el(e)} has no <initialState>")
    states = [_state(c, e, init)] + [_state(c, e, s) for s in e.findall("trajectory/state")]
    states.sort(key=lambda r: r[0])
    ts = np.array([r[0] for r in states], dtype=np.int64)
    gaps = np.flatnonzero(np.diff(ts) != 1)
    if len(gaps):
        raise c.fail(f"{_el(e)} trajectory jumps from time step {ts[gaps[0]]} to {ts[gaps[0] + 1]}; expected consecutive steps")
    xy = np.array([(r[1], r[2]) for r in states])
    v = np.array([r[4] if r[4] is not None else np.nan for r in states])
    if np.isnan(v).any():  # speed not recorded: finite differences of the positions
        sp = np.linalg.norm(np.gradient(xy, dt, axis=0), axis=1) if len(xy) > 1 else np.zeros(1)
        v = np.where(np.isnan(v), sp, v)
    length, width = _shape_size(c, e)
    return Track(int(e.get("id")), ts, xy, np.array([r[3] for r in states]), v, length, width, e.findtext("type", "car").strip())


def _static_polygon(c: _Ctx, e: ET.Element) -> np.ndarray:
    x, y, yaw = 0.0, 0.0, 0.0
    init = e.find("initialState")
    if init is not None:
        _, x, y, yaw, _ = _state(c, e, init)
    poly = e.find("shape/polygon")
    if poly is not None:
        return _points(c, e, poly, "polygon")
    length, width = _shape_size(c, e)
    rect = e.find("shape/rectangle")
    if rect is not None and rect.find("orientation") is not None:
        yaw += _float(c, e, rect.find("orientation"), "orientation")
    if rect is not None and rect.find("center") is not None:
        x += _float(c, e, rect.find("center/x"), "x")
        y += _float(c, e, rect.find("center/y"), "y")
    corners = 0.5 * np.array([[length, width], [-length, width], [-length, -width], [length, -width]])
    rot = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    return corners @ rot.T + np.array([x, y])


def _marking(bound: ET.Element, has_neighbour: bool, connector: bool) -> BoundaryType:
    text = (bound.findtext("lineMarking") or "unknown").strip()
    if text in _MARKINGS:
        return _MARKINGS[text]
    if connector:
        return BoundaryType.NONE
    return BoundaryType.BROKEN if has_neighbour else BoundaryType.SOLID


def parse_commonroad(root: ET.Element, source: str = "") -> CommonRoadScenario:
    """Build a `CommonRoadScenario` from a parsed `<commonRoad>` element (see the module docstring)."""
    c = _Ctx(source or "<buffer>")
    if root.tag != "commonRoad":
        raise c.fail(f"root element is <{root.tag}>; expected <commonRoad>")
    version = root.get("commonRoadVersion")
    bid = root.get("benchmarkID", "")
    if version not in SUPPORTED_VERSIONS:
        raise c.fail(f'<commonRoad benchmarkID="{bid}"> commonRoadVersion = {version!r}; expected one of {SUPPORTED_VERSIONS}')
    try:
        dt = float(root.get("timeStepSize", "nan"))
    except ValueError:
        dt = float("nan")
    if not (dt > 0 and math.isfinite(dt)):
        raise c.fail(f'<commonRoad benchmarkID="{bid}"> timeStepSize = {root.get("timeStepSize")!r}; expected > 0 [s]')
    tags = set(root.get("tags", "").split()) | {t.tag for t in root.findall("scenarioTags/*")}
    default_limit = HIGHWAY_SPEED_LIMIT if tags & {"highway", "interstate"} else DEFAULT_SPEED_LIMIT

    sign_speed = {}
    for s in root.findall("trafficSign"):
        for el in s.findall("trafficSignElement"):
            if el.findtext("trafficSignID", "").strip() in SPEED_SIGN_IDS and el.find("additionalValue") is not None:
                sign_speed[int(s.get("id"))] = _float(c, s, el.find("additionalValue"), "additionalValue")
    light_elems = root.findall("trafficLight")
    light_index = {int(e.get("id")): i for i, e in enumerate(light_elems)}
    lights = [_light(c, e, i, dt) for i, e in enumerate(light_elems)]
    connectors, turns = {}, {}  # connector lanelet -> intersection id; (incoming, connector) -> policy
    tag_policy = {"successorsRight": Policy.TURN_RIGHT, "successorsStraight": Policy.FORWARD, "successorsLeft": Policy.TURN_LEFT}
    for inter in root.findall("intersection"):
        for inc in inter.findall("incoming"):
            for tag, pol in tag_policy.items():
                for ref in inc.findall(tag):
                    connectors[int(ref.get("ref"))] = int(inter.get("id"))
                    for il in inc.findall("incomingLanelet"):
                        turns[(int(il.get("ref")), int(ref.get("ref")))] = pol

    raw = {}
    for e in root.findall("lanelet"):
        lid = int(e.get("id"))
        if lid in raw:
            raise c.fail(f"{_el(e)} appears twice; expected unique lanelet ids")
        bounds = {}
        for side in ("leftBound", "rightBound"):
            pts = _points(c, e, e.find(side), side)
            if len(pts) < 2:
                raise c.fail(f"{_el(e)} <{side}> has {len(pts)} point(s); expected at least 2")
            bounds[side] = pts
        raw[lid] = (e, bounds["leftBound"], bounds["rightBound"], _centerline(bounds["leftBound"], bounds["rightBound"]))
    if not raw:
        raise c.fail(f'<commonRoad benchmarkID="{bid}"> has no <lanelet>')

    lanes, stop_lines = [], []
    for lid, (e, left, right, center) in raw.items():

        def same_dir(tag: str, e=e) -> int | None:
            adj = e.find(tag)
            if adj is None or adj.get("drivingDir", "same") != "same":
                return None
            ref = int(adj.get("ref"))
            if ref not in raw:
                raise c.fail(f"{_el(e)} <{tag} ref=\"{ref}\"> names no lanelet")
            return ref

        ln, rn = same_dir("adjacentLeft"), same_dir("adjacentRight")
        succ, pols = [], []
        for s in e.findall("successor"):
            ref = int(s.get("ref"))
            if ref not in raw:
                raise c.fail(f"{_el(e)} <successor ref=\"{ref}\"> names no lanelet")
            dh = math.degrees(math.remainder(_heading_end(raw[ref][3]) - _heading_end(center), 2 * math.pi))
            succ.append(ref)
            by_heading = Policy.TURN_LEFT if dh > TURN_THRESHOLD_DEG else Policy.TURN_RIGHT if dh < -TURN_THRESHOLD_DEG else Policy.FORWARD
            pols.append(turns.get((lid, ref), by_heading))
        limit = _float(c, e, e.find("speedLimit"), "speedLimit") if e.find("speedLimit") is not None else None
        for ref in e.findall("trafficSignRef"):
            limit = sign_speed.get(int(ref.get("ref")), limit)
        lane = Lane(
            lane_id=lid,
            centerline=center,
            left=left,
            right=right,
            left_type=_marking(e.find("leftBound"), ln is not None, lid in connectors),
            right_type=_marking(e.find("rightBound"), rn is not None, lid in connectors),
            speed_limit=limit if limit is not None else default_limit,
            successors=tuple(succ),
            successor_policies=tuple(pols),
            left_neighbor=ln,
            right_neighbor=rn,
            intersection_id=connectors.get(lid, -1),
        )
        lanes.append(lane)
        lane_light = [int(r.get("ref")) for r in e.findall("trafficLightRef")]
        sls = e.findall("stopLine")
        for sl in sls or ([None] if lane_light else []):
            refs = [] if sl is None else [int(r.get("ref")) for r in sl.findall("trafficLightRef")]
            refs = refs or lane_light
            for ref in refs:
                if ref not in light_index:
                    raise c.fail(f"{_el(e)} trafficLightRef {ref} names no <trafficLight>")
            pts = np.zeros((0, 2)) if sl is None else _points(c, e, sl, "stopLine")
            if len(pts) >= 2:
                p0, p1 = pts[0], pts[1]
                s_at = _arc_position(lane.centerline, 0.5 * (p0 + p1))
            else:
                p0, p1, s_at = left[-1], right[-1], lane.length
            stop_lines.append(
                StopLine(len(stop_lines), lid, s_at, (float(p0[0]), float(p0[1])), (float(p1[0]), float(p1[1])),
                         light_index[refs[0]] if refs else -1)
            )

    dyn = root.findall("dynamicObstacle") + [o for o in root.findall("obstacle") if o.findtext("role", "").strip() == "dynamic"]
    stat = root.findall("staticObstacle") + [o for o in root.findall("obstacle") if o.findtext("role", "").strip() == "static"]
    return CommonRoadScenario(
        benchmark_id=bid,
        dt=dt,
        lanemap=LaneMap(lanes, stop_lines=stop_lines, lights=lights, name=bid),
        tracks=tuple(_track(c, e, dt) for e in dyn),
        static_obstacles=tuple(_static_polygon(c, e) for e in stat),
        light_ids=tuple(light_index),
        source=source,
    )


def load_commonroad(path: str | os.PathLike) -> CommonRoadScenario:
    """Read a CommonRoad XML file (2020a or 2018b layout).

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: the file is not well-formed XML, has an unknown commonRoadVersion, or an element is
            invalid (a bound with one point, a trajectory with a time gap, ...); the message names the file,
            the element and its id.
    """
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise ValueError(f"{path}: not a well-formed CommonRoad XML file ({exc})") from None
    try:
        return parse_commonroad(root, str(path))
    except (ValueError, TypeError) as exc:  # from the map/track records, or a missing id: name the file
        if str(exc).startswith(str(path)):
            raise
        raise ValueError(f"{path}: {exc}") from None


# ---------------------------------------------------------------------------------------------------- writer
def tracks_from_arrays(
    agent_ids: np.ndarray,
    frames: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    yaw: np.ndarray,
    speed: np.ndarray,
    dt: float,
    length: float | dict[int, float] = 4.5,
    width: float | dict[int, float] = 1.8,
) -> tuple[Track, ...]:
    """Group per-row arrays (e.g. an episode dataset) into one `Track` per agent, sorted by agent id.

    Args:
        agent_ids, frames: (R,) ints; frames are time steps of period `dt` and must be consecutive per agent.
        x, y: (R,) [m]; yaw: (R,) [rad]; speed: (R,) [m/s].
        dt: [s] period of `frames` (validated; the writer records it as timeStepSize).
        length, width: [m] one footprint for all agents, or a dict by agent id.
    """
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"tracks_from_arrays: dt = {dt!r}; expected a positive step [s]")
    cols = [np.asarray(a) for a in (agent_ids, frames, x, y, yaw, speed)]
    if len({a.shape for a in cols}) != 1 or cols[0].ndim != 1:
        raise ValueError(f"tracks_from_arrays: expected equal (R,) arrays, got shapes {[a.shape for a in cols]}")
    ids, fr = cols[0].astype(np.int64), cols[1].astype(np.int64)
    out = []
    for aid in np.unique(ids):
        rows = np.flatnonzero(ids == aid)
        rows = rows[np.argsort(fr[rows], kind="stable")]
        size = [v[int(aid)] if isinstance(v, dict) else v for v in (length, width)]
        out.append(
            Track(int(aid), fr[rows], np.stack([cols[2][rows], cols[3][rows]], axis=1), cols[4][rows], cols[5][rows], *size)
        )
    return tuple(out)


def _sub(parent: ET.Element, tag: str, text: str | None = None, **attrs: str) -> ET.Element:
    e = ET.SubElement(parent, tag, attrs)
    if text is not None:
        e.text = text
    return e


def _num(v: float) -> str:
    return repr(float(v))


def _write_points(parent: ET.Element, pts: np.ndarray) -> None:
    for px, py in np.asarray(pts, dtype=float):
        p = _sub(parent, "point")
        _sub(p, "x", _num(px))
        _sub(p, "y", _num(py))


def _write_state(parent: ET.Element, tag: str, step: int, xy, yaw: float, v: float, acc: float) -> None:
    s = _sub(parent, tag)
    _write_points(_sub(s, "position"), np.asarray(xy)[None])
    for name, val in (("orientation", _num(yaw)), ("time", str(int(step))), ("velocity", _num(v)), ("acceleration", _num(acc))):
        _sub(_sub(s, name), "exact", val)


def commonroad_xml(lanemap: LaneMap, tracks: tuple[Track, ...] | list[Track], dt: float, benchmark_id: str) -> bytes:
    """The 2020a XML text of a lane map and tracks (see `write_commonroad`)."""
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"write_commonroad: dt = {dt!r}; expected a positive step [s]")
    root = ET.Element("commonRoad", {
        "commonRoadVersion": "2020a", "benchmarkID": benchmark_id, "date": "2020-01-01", "author": "trajpred",
        "affiliation": "trajpred", "source": "trajpred simulation", "timeStepSize": _num(dt),
    })
    loc = _sub(root, "location")
    for tag in ("geoNameId", "gpsLatitude", "gpsLongitude"):
        _sub(loc, tag, "-999" if tag == "geoNameId" else "999")
    sign_id = "R2-1" if benchmark_id.startswith("USA") else "274"
    limits = sorted({ln.speed_limit for ln in lanemap.lanes})
    lane_ids = {ln.lane_id for ln in lanemap.lanes}
    obst_ids = {tr.obstacle_id for tr in tracks}
    shift = 0 if min(lane_ids) > 0 and not lane_ids & obst_ids else LANELET_ID_SHIFT
    if {i + shift for i in lane_ids} & obst_ids or min(lane_ids) + shift <= 0:
        raise ValueError(f"write_commonroad: lane ids {sorted(lane_ids)} clash with obstacle ids {sorted(obst_ids)}")
    light_base = max(max(lane_ids) + shift, max(obst_ids, default=0)) + 1
    sign_base = light_base + len(lanemap.lights)
    preds: dict[int, list[int]] = {}
    for ln in lanemap.lanes:
        for s in ln.successors:
            preds.setdefault(s, []).append(ln.lane_id)
    for ln in lanemap.lanes:
        e = _sub(root, "lanelet", id=str(shift + ln.lane_id))
        for tag, pts, bt in (("leftBound", ln.left, ln.left_type), ("rightBound", ln.right, ln.right_type)):
            b = _sub(e, tag)
            _write_points(b, pts)
            _sub(b, "lineMarking", _WRITE_MARKING[BoundaryType(bt)])
        for tag, refs in (("predecessor", preds.get(ln.lane_id, [])), ("successor", ln.successors)):
            for r in refs:
                _sub(e, tag, ref=str(shift + r))
        for tag, nb in (("adjacentLeft", ln.left_neighbor), ("adjacentRight", ln.right_neighbor)):
            if nb is not None:
                _sub(e, tag, ref=str(shift + nb), drivingDir="same")
        lights = []
        for sl in lanemap.stop_lines_on(ln.lane_id):
            st = _sub(e, "stopLine")
            _write_points(st, np.array([sl.p0, sl.p1]))
            _sub(st, "lineMarking", "solid")
            if sl.light_id != -1:
                _sub(st, "trafficLightRef", ref=str(light_base + sl.light_id))
                lights.append(sl.light_id)
        _sub(e, "laneletType", "urban")
        _sub(e, "trafficSignRef", ref=str(sign_base + limits.index(ln.speed_limit)))
        for lt in dict.fromkeys(lights):
            _sub(e, "trafficLightRef", ref=str(light_base + lt))
    for i, lim in enumerate(limits):
        s = _sub(root, "trafficSign", id=str(sign_base + i))
        el = _sub(s, "trafficSignElement")
        _sub(el, "trafficSignID", sign_id)
        _sub(el, "additionalValue", _num(lim))
        _sub(s, "virtual", "true")
    for lt in lanemap.lights:
        e = _sub(root, "trafficLight", id=str(light_base + lt.light_id))
        cyc = _sub(e, "cycle")
        steps = [round(v / dt) for v in (lt.green_s, lt.amber_s, lt.red_s)]
        for n, col in zip(steps, ("green", "yellow", "red")):
            if n > 0:
                ce = _sub(cyc, "cycleElement")
                _sub(ce, "duration", str(n))
                _sub(ce, "color", col)
        _sub(cyc, "timeOffset", str(round(-lt.offset_s / dt) % sum(steps)))
        _write_points(_sub(e, "position"), np.array([lt.position]))
        _sub(e, "direction", "all")
        _sub(e, "active", "true")
    next_id = sign_base + len(limits)
    by_id = {ln.lane_id: ln for ln in lanemap.lanes}
    for inter in sorted({ln.intersection_id for ln in lanemap.lanes} - {-1}):
        e = _sub(root, "intersection", id=str(next_id))
        next_id += 1
        incoming = {p: by_id[p] for ln in lanemap.lanes if ln.intersection_id == inter for p in preds.get(ln.lane_id, [])}
        for inc in incoming.values():
            ie = _sub(e, "incoming", id=str(next_id))
            next_id += 1
            _sub(ie, "incomingLanelet", ref=str(shift + inc.lane_id))
            for sid, pol in zip(inc.successors, inc.successor_policies):
                if by_id[sid].intersection_id == inter:
                    tag = {Policy.TURN_LEFT: "successorsLeft", Policy.TURN_RIGHT: "successorsRight"}.get(pol, "successorsStraight")
                    _sub(ie, tag, ref=str(shift + sid))
    for tr in tracks:
        e = _sub(root, "dynamicObstacle", id=str(tr.obstacle_id))
        _sub(e, "type", tr.kind)
        rect = _sub(_sub(e, "shape"), "rectangle")
        _sub(rect, "length", _num(tr.length))
        _sub(rect, "width", _num(tr.width))
        acc = np.gradient(tr.v, dt) if len(tr.v) > 1 else np.zeros(1)
        _write_state(e, "initialState", tr.time_steps[0], tr.xy[0], tr.yaw[0], tr.v[0], acc[0])
        if len(tr.time_steps) > 1:
            traj = _sub(e, "trajectory")
            for k in range(1, len(tr.time_steps)):
                _write_state(traj, "state", tr.time_steps[k], tr.xy[k], tr.yaw[k], tr.v[k], acc[k])
    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="utf-8", xml_declaration=True)


def write_commonroad(
    path_or_buffer: str | os.PathLike | io.IOBase,
    lanemap: LaneMap,
    tracks: tuple[Track, ...] | list[Track],
    dt: float,
    benchmark_id: str,
) -> None:
    """Write a 2020a CommonRoad file: lanelets (bounds, markings, successors, same-direction neighbours,
    stop lines), speed-limit signs, traffic lights and one dynamicObstacle per track.

    CommonRoad ids are unique over all elements: obstacles keep their ids, lanelets keep theirs unless one is
    <= 0 or equals an obstacle id (sim maps: lanes 0.., agents 0..), in which case every lanelet id is shifted
    by LANELET_ID_SHIFT; lights and signs are numbered above both. A path is written atomically (temporary
    file, then rename); a binary or text buffer is written in place.
    """
    data = commonroad_xml(lanemap, tracks, dt, benchmark_id)
    if hasattr(path_or_buffer, "write"):
        try:
            path_or_buffer.write(data)
        except TypeError:
            path_or_buffer.write(data.decode("utf-8"))
        return
    path = Path(path_or_buffer)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


# ---------------------------------------------------------------------------------------------------- figure
METHOD_COLORS = {"ours": "tab:green", "poly": "tab:red", "rnn": "tab:purple", "cv": "tab:grey", "ctrv": "tab:blue"}


def birdseye_figure(
    scenario: CommonRoadScenario,
    predictions: dict[str, list[np.ndarray]] | None = None,
    title: str | None = None,
):
    """A bird's-eye matplotlib Figure: lanelets (solid / broken bounds), recorded tracks, and predictions.

    Args:
        scenario: the loaded scenario.
        predictions: {method: [(H, 2) [m] world points, ...]}, drawn in the project colours (ours green,
            poly red, rnn purple, cv grey, ctrv blue; other methods take the next matplotlib colours).
        title: figure title (default: the benchmark id).

    Returns:
        A `matplotlib.figure.Figure` (Agg canvas; nothing is shown or saved).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    lm = scenario.lanemap
    span = np.maximum(lm.bounds_max - lm.bounds_min, 1.0)
    w = 10.0
    fig = Figure(figsize=(w, float(np.clip(w * span[1] / span[0], 3.0, 14.0))), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    for poly in lm.lane_polygons:
        ax.fill(poly[:, 0], poly[:, 1], color="0.9", lw=0, zorder=0)
    styles = {BoundaryType.SOLID: dict(color="0.2", lw=1.0, ls="-"), BoundaryType.BROKEN: dict(color="0.45", lw=0.8, ls=(0, (4, 4)))}
    for bt, st in styles.items():
        for poly in lm.boundary_polylines(bt):
            ax.plot(poly[:, 0], poly[:, 1], zorder=1, **st)
    for sl in lm.stop_lines:
        ax.plot([sl.p0[0], sl.p1[0]], [sl.p0[1], sl.p1[1]], color="tab:red", lw=2.0, zorder=2)
    for lt in lm.lights:
        ax.plot(*lt.position, marker="s", color="k", ms=4, zorder=2)
    for tr in scenario.tracks:
        ax.plot(tr.xy[:, 0], tr.xy[:, 1], color="tab:orange", lw=1.0, alpha=0.8, zorder=3)
        ax.plot(*tr.xy[0], marker="o", color="tab:orange", ms=2.5, zorder=3)
    extra = iter(["tab:cyan", "tab:olive", "tab:pink", "tab:brown", "gold", "black"])
    for method, paths in (predictions or {}).items():
        color = METHOD_COLORS.get(method) or next(extra, "black")
        for i, pts in enumerate(paths):
            pts = np.asarray(pts, dtype=float).reshape(-1, 2)
            ax.plot(pts[:, 0], pts[:, 1], color=color, lw=1.2, zorder=4, label=method if i == 0 else None)
    ax.plot([], [], color="tab:orange", label="recorded tracks")
    ax.legend(loc="best", fontsize=7)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title if title is not None else scenario.benchmark_id)
    fig.tight_layout()
    return fig
