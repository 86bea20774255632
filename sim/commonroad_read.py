"""Safe parsing and repair of CommonRoad XML before commonroad-io reads it.

commonroad-io (`commonroad.common.reader.file_reader_xml`) parses with the standard library's ElementTree and
gives up on the whole file at the first element it cannot build. Real recordings are messy, so this module
does the little that commonroad-io cannot:

* refuses any `<!DOCTYPE>` / `<!ENTITY>` declaration before anything is expanded or fetched (an expat pass
  with declaration handlers; CommonRoad files declare none), and files past a stated size;
* repairs the element tree in place, each repair a `LoadWarning`: elements without an integer id or whose id
  repeats an earlier element's (CommonRoad ids are unique over the file; commonroad-io rejects the file with
  "ID 3 is already used", naming neither the file nor the element) are dropped; lanelet bounds with fewer than
  two finite points are dropped, bounds of unequal point counts resampled to one count (commonroad-io fails on
  both); unknown obstacle types become "unknown"; light cycles with colours commonroad-io does not know are
  dropped; 2018a files are read as 2018b; missing header parts (`<location>`, `<scenarioTags>`, tags,
  author) get the empty defaults commonroad-io needs; planning problems are removed (unused here);
* counts the obstacles against a stated limit.

Everything else (2018b and 2020a layouts, states, shapes, signs, lights, intersections) is commonroad-io's.
Should commonroad-io still fail on the repaired file, `sim.commonroad` reads the map alone and then each
obstacle on its own, skipping (with a warning) only the obstacles it cannot build.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Callable
from pathlib import Path
from xml.parsers import expat

import numpy as np

MAX_FILE_BYTES = 32 * 2**20  # [B] larger files are refused (a 100 MB file holds some 26,000 obstacles)
MAX_OBSTACLES = 5000  # more obstacles than this are refused
READ_VERSIONS = ("2018a", "2018b", "2020a")  # 2018a is read as 2018b
_ID_TAGS = ("lanelet", "trafficSign", "trafficLight", "intersection", "dynamicObstacle", "staticObstacle",
            "obstacle", "environmentObstacle", "phantomObstacle")
_OBSTACLE_TAGS = ("dynamicObstacle", "staticObstacle", "obstacle")
_LIGHT_COLORS = ("red", "yellow", "redYellow", "green", "inactive")

Warn = Callable[[str, str, str], None]  # (kind, element, message)


class _Refused(Exception):
    pass


def _refuse(what: str):
    def handler(*_args):
        raise _Refused(what)

    return handler


def read_bytes(path: Path, max_bytes: int = MAX_FILE_BYTES) -> bytes:
    """The file's bytes; ValueError (naming the file) for a directory, an unreadable or an oversized file."""
    if path.is_dir():
        raise ValueError(f"{path}: is a directory; expected a CommonRoad XML file")
    try:
        size = path.stat().st_size
        if size > max_bytes:
            raise ValueError(f"{path}: file size {size} B exceeds the limit of {max_bytes} B "
                             f"({max_bytes / 2**20:g} MiB); expected a smaller CommonRoad file")
        return path.read_bytes()
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such file; expected a CommonRoad XML file") from None
    except OSError as exc:
        raise ValueError(f"{path}: cannot be read ({exc.strerror or exc}); expected a readable file") from None


def safe_parse(data: bytes, src: str) -> ET.Element:
    """Parse XML that declares no DOCTYPE or entity; ValueError naming `src` otherwise or when malformed."""
    p = expat.ParserCreate()
    p.StartDoctypeDeclHandler = _refuse("a <!DOCTYPE> declaration")
    p.EntityDeclHandler = _refuse("an <!ENTITY> declaration")
    p.ExternalEntityRefHandler = _refuse("an external entity reference")
    p.SetParamEntityParsing(expat.XML_PARAM_ENTITY_PARSING_NEVER)
    try:
        p.Parse(data, True)
    except _Refused as what:
        raise ValueError(f"{src}: contains {what}; refused, expected CommonRoad XML without DTD or entities "
                         "(none are expanded or fetched)") from None
    except expat.ExpatError as exc:
        raise ValueError(f"{src}: not a well-formed CommonRoad XML file ({exc})") from None
    return ET.fromstring(data)


def _tag(e: ET.Element) -> str:
    return f'<{e.tag} id="{e.get("id")}">'


def _bound_points(e: ET.Element) -> np.ndarray | None:
    """(N, 2) points of a bound, or None when one is not a finite number."""
    pts = []
    for p in e.findall("point"):
        try:
            pts.append((float(p.findtext("x")), float(p.findtext("y"))))
        except (TypeError, ValueError):
            return None
    arr = np.array(pts, dtype=float).reshape(-1, 2)
    return arr if np.all(np.isfinite(arr)) else None


def _resample(poly: np.ndarray, n: int) -> np.ndarray:
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))])
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, poly[:, 0]), np.interp(t, s, poly[:, 1])], axis=1)


def _set_points(bound: ET.Element, pts: np.ndarray) -> None:
    for p in bound.findall("point"):
        bound.remove(p)
    for k, (x, y) in enumerate(pts):
        p = ET.Element("point")
        ET.SubElement(p, "x").text = repr(float(x))
        ET.SubElement(p, "y").text = repr(float(y))
        bound.insert(k, p)


def _repair_lanelet(e: ET.Element, warn: Warn) -> bool:
    """Resample unequal bounds in place; False (with a warning) when the lanelet is unusable."""
    bounds = {}
    for side in ("leftBound", "rightBound"):
        b = e.find(side)
        pts = None if b is None else _bound_points(b)
        if pts is None or len(pts) < 2:
            what = "is missing" if b is None else "has a non-numeric or non-finite point" if pts is None \
                else f"has {len(pts)} point(s)"
            warn("degenerate lanelet", _tag(e), f"<{side}> {what}; expected at least 2 finite points; lanelet skipped")
            return False
        bounds[side] = (b, pts)
    (lb, lp), (rb, rp) = bounds["leftBound"], bounds["rightBound"]
    if len(lp) != len(rp):
        n = max(len(lp), len(rp))
        warn("resampled lanelet", _tag(e), f"bounds have {len(lp)} and {len(rp)} points; both resampled to {n}")
        _set_points(lb, _resample(lp, n))
        _set_points(rb, _resample(rp, n))
    for sl in e.findall("stopLine"):
        if sl.find("lineMarking") is None:  # commonroad-io needs one; it does not matter here
            warn("defaulted", _tag(e), "<stopLine> has no <lineMarking>; solid assumed")
            ET.SubElement(sl, "lineMarking").text = "solid"
    return True


def repair(root: ET.Element, src: str, warn: Warn, max_obstacles: int = MAX_OBSTACLES) -> set[int]:
    """Repair `root` in place for commonroad-io (module docstring).

    Returns:
        The ids of obstacles whose initial state records no velocity (commonroad-io makes it 0).

    Raises:
        ValueError: not a `<commonRoad>` root, an unknown version, a bad timeStepSize, too many obstacles.
    """
    if root.tag != "commonRoad":
        raise ValueError(f"{src}: root element is <{root.tag}>; expected <commonRoad>")
    version, bid = root.get("commonRoadVersion"), root.get("benchmarkID", "")
    if version not in READ_VERSIONS:
        raise ValueError(f'{src}: <commonRoad benchmarkID="{bid}"> commonRoadVersion = {version!r}; '
                         f"expected one of {READ_VERSIONS}")
    try:
        dt = float(root.get("timeStepSize", "nan"))
    except ValueError:
        dt = math.nan
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f'{src}: <commonRoad benchmarkID="{bid}"> timeStepSize = {root.get("timeStepSize")!r}; '
                         "expected a finite step > 0 [s]")
    n_obst = sum(len(root.findall(t)) for t in _OBSTACLE_TAGS)
    if n_obst > max_obstacles:
        raise ValueError(f"{src}: {n_obst} obstacles exceed the limit of {max_obstacles}; expected a smaller scenario")
    if version == "2018a":
        warn("version", f'<commonRoad benchmarkID="{bid}">', "commonRoadVersion 2018a read as 2018b")
        version = "2018b"
        root.set("commonRoadVersion", version)
    for attr in ("author", "affiliation", "source") + (("tags",) if version == "2018b" else ()):
        root.set(attr, root.get(attr) or "")
    if version == "2020a":
        if root.find("location") is None:
            loc = ET.Element("location")
            for tag, val in (("geoNameId", "-999"), ("gpsLatitude", "999"), ("gpsLongitude", "999")):
                ET.SubElement(loc, tag).text = val
            root.insert(0, loc)
        if root.find("scenarioTags") is None:
            root.insert(1, ET.Element("scenarioTags"))
    from commonroad.scenario.obstacle import ObstacleType

    types = {t.value for t in ObstacleType}
    seen: dict[int, str] = {}
    no_speed: set[int] = set()
    for e in list(root):
        if e.tag == "planningProblem":
            root.remove(e)
            continue
        if e.tag not in _ID_TAGS:
            continue
        try:
            eid = int(e.get("id", ""))
        except ValueError:
            warn("bad id", _tag(e), f"id = {e.get('id')!r}; expected an integer; element skipped")
            root.remove(e)
            continue
        if eid in seen:
            warn("duplicate id", _tag(e), f"id {eid} repeats the id of an earlier <{seen[eid]}>; expected unique "
                 "ids; this element skipped, the first kept")
            root.remove(e)
            continue
        if e.tag == "lanelet" and not _repair_lanelet(e, warn):
            root.remove(e)
            continue
        if e.tag in _OBSTACLE_TAGS:
            typ = (e.findtext("type") or "").strip()
            if typ not in types:
                warn("unknown obstacle type", _tag(e), f"type {typ!r} is not a CommonRoad obstacle type; read as 'unknown'")
                (e.find("type") if e.find("type") is not None else ET.SubElement(e, "type")).text = "unknown"
            if e.find("shape") is None or e.find("initialState") is None:
                warn("incomplete obstacle", _tag(e), "has no <shape> or no <initialState>; obstacle skipped")
                root.remove(e)
                continue
            if e.find("initialState/velocity") is None:
                no_speed.add(eid)
        if e.tag == "trafficLight":
            colors = [(c.text or "").strip() for c in e.iter("color")]
            if any(c not in _LIGHT_COLORS for c in colors):
                warn("unusable traffic light", _tag(e), f"cycle colours {colors}; expected {_LIGHT_COLORS}; light skipped")
                root.remove(e)
                continue
        seen[eid] = e.tag
    return no_speed
