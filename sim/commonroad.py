"""CommonRoad scenarios through commonroad-io: read (2020a, 2018b XML; 2024 protobuf) into `LaneMap` + tracks, write
2020a, figure.

commonroad-io (`commonroad.common.reader.file_reader_xml`) builds the scenario; for a 2024 protobuf recording
(`.pb`: a dynamic file, its map file beside it) `sim.commonroad_split` finds the map and commonroad-io reads both;
for XML `sim.commonroad_read` first
refuses DTDs and entities and oversized files and repairs what would make commonroad-io give up on the whole
file; `sim.commonroad_adapt` turns its objects into ours; `sim.commonroad_write` builds a commonroad-io
scenario for its writer. What could not be used is skipped or defaulted, each time a `LoadWarning` in
`CommonRoadScenario.warnings` (counts by kind: `warning_counts`).

Conventions of the adapter:

* Lanelets become `Lane`s with the lanelet id as lane id; the centre line is commonroad-io's (the mean of the
  two bounds, which have equal point counts after the repair).
* Line markings: solid / broad_solid / solid_solid / curb -> SOLID, dashed kinds -> BROKEN, no_marking -> NONE.
  A bound without a marking (all of 2018b), `unknown` or mixed is BROKEN when a same-direction lanelet lies on
  that side (lane changes allowed, as NGSIM drivers do), NONE on an intersection's connector lanelet
  (unmarked, as in the simulator's towns), and SOLID otherwise (a road edge).
* Successors carry the policy they realise, from the heading change between the lanelet's end and the
  successor's end: > +30 deg TURN_LEFT, < -30 deg TURN_RIGHT, else FORWARD; except that an intersection's
  incoming groups (`successorsLeft/Right/Straight`, outgoing left/right/straight in commonroad-io) decide for
  the edges from its incoming lanelets (in Peachtree the listed connectors start straight and turn only in the
  lanelet after them). Same-direction `adjacentLeft/Right` are the left/right neighbours.
* Speed limit: the lowest speed-limit sign (R2-1, 274 or MAX_SPEED; 2018b `<speedLimit>` becomes one in
  commonroad-io) referenced by the lanelet; otherwise, with a warning, `DEFAULT_SPEED_LIMIT` (13.9 m/s,
  50 km/h), or `HIGHWAY_SPEED_LIMIT` (29.06 m/s, 65 mph) when the scenario is tagged highway / interstate.
* Traffic lights get `light_id` 0..L-1 in file order of the usable ones (so `Snapshot.light_phases` can be
  indexed by it); `CommonRoadScenario.light_ids` keeps the CommonRoad ids. A cycle is rotated to start at
  green (yellow -> amber, red and redYellow -> red) and CommonRoad's phase at step t, position
  (t - timeOffset) mod cycle, is reproduced by `TrafficLight.phase(t, dt)`. A cycle without green is skipped.
* Stop lines: a lanelet's `<stopLine>` (its two points, or the lanelet's end when it has none) and a lanelet
  with a `trafficLightRef` but no stop line (the light acts at the lanelet's end) give a `StopLine`.
* Tracks hold the CommonRoad reference point (the centre of the obstacle's shape), initial state included; the
  longest run of consecutive finite states is kept.

Limits: files over `MAX_FILE_BYTES` (32 MiB) or with more than `MAX_OBSTACLES` (5000) obstacles are refused.
"""

from __future__ import annotations

import logging
import math
import os
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from sim.commonroad_adapt import (  # noqa: F401  (re-exported)
    DEFAULT_SPEED_LIMIT,
    HIGHWAY_SPEED_LIMIT,
    SPEED_SIGN_IDS,
    TURN_THRESHOLD_DEG,
)
from sim.commonroad_adapt import lanemap as _lanemap
from sim.commonroad_adapt import static_polygon as _static_polygon
from sim.commonroad_adapt import track as _track
from sim.commonroad_model import CommonRoadScenario, LoadWarning, Track
from sim.commonroad_read import MAX_FILE_BYTES, MAX_OBSTACLES, READ_VERSIONS, read_bytes, repair, safe_parse
from sim.commonroad_split import SPLIT_XML_VERSION, merge_xml, open_pb
from sim.commonroad_split import SUFFIX as PB_SUFFIX
from sim.commonroad_write import LANELET_ID_SHIFT, commonroad_xml  # noqa: F401  (re-exported)

__all__ = [
    "CommonRoadScenario", "LoadWarning", "Track", "load_commonroad", "parse_commonroad",
    "commonroad_xml", "tracks_from_arrays", "VEHICLE_TYPES", "SUPPORTED_VERSIONS",
    "MAX_FILE_BYTES", "MAX_OBSTACLES", "HIGHWAY_SPEED_LIMIT", "DEFAULT_SPEED_LIMIT",
]

SUPPORTED_VERSIONS = READ_VERSIONS
VEHICLE_TYPES = ("car", "truck", "bus", "motorcycle", "priorityVehicle", "taxi", "parkedVehicle", "unknown")
_QUIET = ("deprecated format", "After 2020a format")  # commonroad-io's notes on 2020a intersections and crossings


# ---------------------------------------------------------------------------------------------------- reader
def _collector(found: list[LoadWarning]):
    """warn(kind, element, message): appends a LoadWarning to `found`."""
    def warn(kind: str, element: str, message: str) -> None:
        found.append(LoadWarning(kind, element, message))

    return warn


@contextmanager
def _captured(warn, bid: str):
    """commonroad-io's log records (logger "commonroad", WARNING and up) and Python warnings while inside become
    LoadWarnings of kind "commonroad-io" (its notes on 2020a intersections and crossings left out), unless the block
    raised."""
    records: list[logging.LogRecord] = []

    class _Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            records.append(record)

    log, handler = logging.getLogger("commonroad"), _Keep(logging.WARNING)
    propagate = log.propagate
    log.addHandler(handler)
    log.propagate = False
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            yield
    finally:
        log.removeHandler(handler)
        log.propagate = propagate
    for msg in [r.getMessage() for r in records] + [str(w.message) for w in caught]:  # only after a read that worked
        if not any(q in msg for q in _QUIET):
            warn("commonroad-io", f'<commonRoad benchmarkID="{bid}">', msg.splitlines()[0])


def _cr_open(root: ET.Element, warn) -> object:
    """commonroad-io's Scenario of a repaired tree; its log records and warnings become LoadWarnings."""
    from commonroad.common.reader.file_reader_xml import XMLFileReader

    class _TreeReader(XMLFileReader):
        def _parse_file(self) -> None:  # the tree is parsed and repaired already
            self._tree = ET.ElementTree(root)

    with _captured(warn, root.get("benchmarkID", "")):
        sc, _ = _TreeReader(b"").open()
    return sc


def _why(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {(str(exc).splitlines() or [''])[0][:200]}"


def _read_cr(root: ET.Element, warn) -> object:
    """commonroad-io's Scenario of the whole tree; when commonroad-io fails on it, the map alone and then each
    obstacle on its own (those it still cannot build are skipped with a warning)."""
    try:
        return _cr_open(root, warn)
    except Exception:  # commonroad-io raises AssertionError, IndexError, ... on what the repair missed
        pass
    obstacles = [e for e in root if e.tag in ("dynamicObstacle", "staticObstacle", "obstacle")]
    for e in obstacles:
        root.remove(e)
    try:
        sc = _cr_open(root, warn)
    except Exception as exc:
        raise ValueError(f"commonroad-io cannot read it ({_why(exc)})") from None
    header = [e for e in root if e.tag in ("location", "scenarioTags")]
    for e in obstacles:
        mini = ET.Element(root.tag, dict(root.attrib))
        mini.extend(header + [e])
        try:
            sc.add_objects(list(_cr_open(mini, warn).obstacles))
        except Exception as exc:
            warn("unreadable obstacle", f'<{e.tag} id="{e.get("id")}">', f"commonroad-io cannot build it ({_why(exc)}); "
                 "obstacle skipped")
    return sc


def parse_commonroad(root: ET.Element, source: str = "", max_obstacles: int = MAX_OBSTACLES,
                     earlier: Sequence[LoadWarning] = ()) -> CommonRoadScenario:
    """Build a `CommonRoadScenario` from a parsed `<commonRoad>` element (see the module docstring).

    The element is repaired in place; `earlier`: warnings of what was done before (a 3.0 pair merged). Raises
    ValueError naming `source` when nothing usable can be read.
    """
    src = source or "<buffer>"
    found: list[LoadWarning] = list(earlier)
    warn = _collector(found)
    no_speed = repair(root, src, warn, max_obstacles)
    try:
        sc = _read_cr(root, warn)
    except ValueError as exc:
        raise ValueError(f"{src}: {exc}") from None
    return _adapt(sc, root.get("benchmarkID", ""), source, found, no_speed)


def _adapt(sc, bid: str, source: str, found: list[LoadWarning], no_speed: set[int]) -> CommonRoadScenario:
    """Our `CommonRoadScenario` of commonroad-io's scenario `sc` (warnings appended to `found`); `no_speed`: the
    obstacles whose initial state records no velocity."""
    warn = _collector(found)
    try:
        lm, light_ids = _lanemap(sc, float(sc.dt), bid, warn)
    except ValueError as exc:
        raise ValueError(f"{source or '<buffer>'}: {exc}") from None
    tracks = []
    for o in sc.dynamic_obstacles:
        try:
            tr = _track(o, float(sc.dt), warn, o.obstacle_id not in no_speed)
        except (ValueError, TypeError) as exc:  # e.g. an infinite speed: the Track record refuses it
            warn("bad state", f'<dynamicObstacle id="{o.obstacle_id}">', f"{exc}; obstacle skipped")
            continue
        if tr is not None:
            tracks.append(tr)
    statics = []
    for o in sc.static_obstacles:
        try:
            statics.append(_static_polygon(o))
        except Exception as exc:  # a shape shapely cannot build
            warn("bad shape", f'<staticObstacle id="{o.obstacle_id}">', f"footprint unusable ({exc}); obstacle skipped")
    return CommonRoadScenario(bid, float(sc.dt), lm, tuple(sorted(tracks, key=lambda t: t.obstacle_id)),
                              tuple(statics), light_ids, source, tuple(found))


def load_pb(path: Path, max_bytes: int = MAX_FILE_BYTES, max_obstacles: int = MAX_OBSTACLES) -> CommonRoadScenario:
    """Read a CommonRoad 2024 protobuf recording: its dynamic file `path`, the map file beside it and the scenario
    file if there is one (`sim.commonroad_split`); ValueError naming the file as `load_commonroad`."""
    found: list[LoadWarning] = []
    with _captured(_collector(found), path.stem):
        sc = open_pb(path, max_bytes)
    n_obst = len(sc.dynamic_obstacles) + len(sc.static_obstacles)
    if n_obst > max_obstacles:
        raise ValueError(f"{path}: {n_obst} obstacles exceed the limit of {max_obstacles}; expected a smaller scenario")
    dt = float(sc.dt)
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"{path}: time step size = {sc.dt!r}; expected a finite step > 0 [s]")
    return _adapt(sc, str(sc.scenario_id), str(path), found, set())


def load_commonroad(path: str | os.PathLike, max_bytes: int = MAX_FILE_BYTES,
                    max_obstacles: int = MAX_OBSTACLES) -> CommonRoadScenario:
    """Read a CommonRoad XML file (2020a or 2018b layout; 2018a read as 2018b; a 3.0 dynamic file with its map file
    beside it, merged as 2020a by `sim.commonroad_split.merge_xml`) or a 2024 protobuf recording (a `.pb` dynamic
    file with its map file beside it, `load_pb`) through commonroad-io.

    Args:
        path: the file.
        max_bytes, max_obstacles: larger files, or files with more obstacles, are refused.

    Raises:
        FileNotFoundError: the file does not exist (the message names it).
        ValueError: a directory, unreadable, too large, not well-formed XML, a DTD or entity declaration, an
            unknown commonRoadVersion, a bad timeStepSize, no usable lanelet, or commonroad-io failing on what
            the repair did not catch; for `.pb`: a map or scenario file given alone, a missing map file, or
            commonroad-io failing on it; one line naming the file.
    """
    path = Path(path)
    if path.suffix == PB_SUFFIX:
        return load_pb(path, max_bytes, max_obstacles)
    root = safe_parse(read_bytes(path, max_bytes), str(path))
    merged: list[LoadWarning] = []
    if root.get("commonRoadVersion") == SPLIT_XML_VERSION:
        root = merge_xml(root, path, _collector(merged), max_bytes)
    return parse_commonroad(root, str(path), max_obstacles, merged)


def warning_lines(sc: CommonRoadScenario) -> list[str]:
    """One line per LoadWarning: 'FILE: <element> message'."""
    return [f"{sc.source or sc.benchmark_id}: {w.element} {w.message}" for w in sc.warnings]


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





