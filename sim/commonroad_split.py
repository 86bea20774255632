"""Split CommonRoad recordings: the 2024 protobuf files through commonroad-io, and the 3.0 XML pair merged for it.

The 2024 format splits a recording in up to three files, named by the benchmark id (CommonRoad's convention,
which commonroad-io's own writer follows): the map `USA_Lanker-1.pb` (lanelets, signs, lights; older
exports also `USA_Lanker-1_1.pb`, the map with its configuration), the dynamic file `USA_Lanker-1_1_T-1.pb`
(obstacles, light cycles, time step) and the optional scenario file `USA_Lanker-1_1_T-1-SC.pb` (tags, planning
problems). The dynamic file is the recording: its map is found beside it by name. Protobuf is a binary schema
with no entities or external references, so nothing is expanded or fetched; the size limit of the XML reader
holds for every file read.

CommonRoad 3.0 XML (`commonRoadVersion="3.0"`, e.g. commonroad-io's test file `DEU_Speyer-2_2_T-1.xml` with its map
`DEU_Speyer-2.xml`) splits the same way, and commonroad-io 2026.1 reads neither file: the map file's elements
(location, lanelets, signs, lights, intersections; already in the 2020a layout) are moved into the dynamic file's
tree, which is then read as 2020a (`merge_xml`), with a `LoadWarning` saying so.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path

from sim.commonroad_read import MAX_FILE_BYTES, read_bytes, safe_parse

SUFFIX = ".pb"
_NAME = re.compile(r"(?P<map>.+?-\d+)(?P<config>_\d+)?(?P<prediction>_[A-Z]+-\d+)?(?P<scenario>-SC)?")


def pb_kind(path: Path) -> str:
    """"dynamic", "map" or "scenario" from a 2024 file's name (`_NAME`): a prediction part (`_T-1`) makes it a
    recording's dynamic file, a `-SC` suffix its scenario file, neither a map; "unknown" for a name that is no
    benchmark id (its companions cannot be found by name)."""
    m = _NAME.fullmatch(path.stem)
    if m is None:
        return "unknown"
    return "scenario" if m["scenario"] else ("dynamic" if m["prediction"] else "map")


def map_file(dynamic: Path) -> Path:
    """The map file beside a dynamic file: `<map>-<id>_<config><suffix>` or else `<map>-<id><suffix>` (the dynamic
    file's suffix); ValueError naming both when neither exists."""
    m = _NAME.fullmatch(dynamic.stem)
    names = ([m["map"] + m["config"]] if m and m["config"] else []) + ([m["map"]] if m else [])
    for name in names:
        p = dynamic.with_name(name + dynamic.suffix)
        if p.is_file():
            return p
    tried = " or ".join(str(dynamic.with_name(n + dynamic.suffix)) for n in names) or "a map named by its benchmark id"
    what, older = ("2024", " (a single-file protobuf of the 2020a format, map and traffic in one, is not read: "
                           "commonroad-io 2026.1 reads only the split 2024 protobuf files)") \
        if dynamic.suffix == SUFFIX else ("3.0", "")
    raise ValueError(f"{dynamic}: CommonRoad {what} dynamic file without its map file; expected {tried} beside it"
                     f"{older}")


def open_pb(path: Path, max_bytes: int = MAX_FILE_BYTES):
    """commonroad-io's Scenario of a 2024 recording (`path` its dynamic file): the map file beside it and, when
    present, the scenario file (the tags, kept with its planning problems, that default a highway's missing
    speed limits). ValueError, one line naming the file, for a map or scenario file
    given as a recording, a missing map, an oversized file or what commonroad-io cannot read."""
    from commonroad.common.file_reader import CommonRoadFileReader

    kind = pb_kind(path)
    if kind == "unknown":
        raise ValueError(f"{path}: the name {path.stem!r} is no CommonRoad benchmark id; expected a 2024 dynamic file "
                         "named by its id (e.g. USA_Lanker-1_1_T-1.pb), whose map file is found beside it by name")
    if kind != "dynamic":
        raise ValueError(f"{path}: a CommonRoad 2024 {kind} file, no recorded traffic; expected the dynamic file "
                         "(<benchmark id>.pb, e.g. USA_Lanker-1_1_T-1.pb) with its map beside it")
    read_bytes(path, max_bytes)  # the size and readability checks, naming the file
    files = {"filename_dynamic": path, "filename_map": map_file(path)}
    read_bytes(files["filename_map"], max_bytes)
    scenario = path.with_name(path.stem + "-SC" + SUFFIX)
    if scenario.is_file():
        read_bytes(scenario, max_bytes)
        files["filename_scenario"] = scenario
    reader = CommonRoadFileReader(**{k: str(v) for k, v in files.items()})
    try:
        if "filename_scenario" not in files:
            return reader.open_map_dynamic()
        sc, problems, _ = reader.open_all()
        if not sc.tags:  # the 2024 format keeps the scenario tags with its planning problems
            sc.tags = set().union(*(p.scenario_tags or () for p in problems.planning_problem_dict.values()))
        return sc
    except Exception as exc:  # protobuf's DecodeError, commonroad-io's AssertionError, ...
        what = (str(exc).splitlines() or [""])[0][:200]
        raise ValueError(f"{path}: commonroad-io cannot read it with {files['filename_map'].name} "
                         f"({type(exc).__name__}: {what})") from None


SPLIT_XML_VERSION = "3.0"
MAP_TAGS = ("location", "lanelet", "trafficSign", "trafficLight", "intersection")  # what a 3.0 map file holds


def merge_xml(root: ET.Element, path: Path, warn, max_bytes: int = MAX_FILE_BYTES) -> ET.Element:
    """A CommonRoad 3.0 dynamic file's tree `root` with its map file's elements (`MAP_TAGS`, found beside `path` by
    `map_file`, parsed as safely) moved in, as a 2020a tree; ValueError naming the file for a map file given alone
    or a missing map."""
    has_traffic = any(e.tag in ("dynamicObstacle", "staticObstacle") for e in root)
    bid = f'<commonRoad benchmarkID="{root.get("benchmarkID", "")}">'
    if root.find("lanelet") is not None:
        if not has_traffic:
            raise ValueError(f"{path}: a CommonRoad 3.0 map file, no recorded traffic; expected the dynamic file "
                             "(<benchmark id>.xml, e.g. DEU_Speyer-2_2_T-1.xml) with its map beside it")
        root.set("commonRoadVersion", "2020a")  # a 3.0 file that holds its own map
        warn("version", bid, "CommonRoad 3.0 read as 2020a")
        return root
    mpath = map_file(path)
    mroot = safe_parse(read_bytes(mpath, max_bytes), str(mpath))
    moved = [e for e in mroot if e.tag in MAP_TAGS]
    tags = [e for e in root if e.tag == "scenarioTags"]
    rest = [e for e in root if e.tag not in MAP_TAGS and e.tag != "scenarioTags"]
    for e in list(root):
        root.remove(e)
    root.extend([e for e in moved if e.tag == "location"][:1] + tags + [e for e in moved if e.tag != "location"] + rest)
    root.set("commonRoadVersion", "2020a")
    warn("version", bid, f"CommonRoad 3.0 read as 2020a with the map of {mpath.name}")
    return root


__all__ = ["MAP_TAGS", "SPLIT_XML_VERSION", "SUFFIX", "map_file", "merge_xml", "open_pb", "pb_kind"]
