"""CommonRoad 2024 protobuf recordings (map + dynamic [+ scenario] files): written by commonroad-io's own protobuf
writer from the shipped NGSIM files, read back through `load_commonroad` into the same map and tracks as the XML."""

from __future__ import annotations

import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from experiments.real import load_files
from sim.commonroad import load_commonroad
from sim.commonroad_split import map_file, pb_kind
from tests.paths import COMMONROAD_DIR

PEACH = COMMONROAD_DIR / "USA_Peach-4_8_T-1.xml"
US101 = COMMONROAD_DIR / "USA_US101-4_1_T-1.xml"


def to_pb(xml: Path, out: Path, scenario: bool = True, map_name: str | None = None) -> Path:
    """Write `xml` as a 2024 recording in `out` with commonroad-io: the map `<map>-<id>.pb` (or `map_name`), the
    dynamic file `<benchmark id>.pb` and, with `scenario`, `<benchmark id>-SC.pb`; returns the dynamic file."""
    from commonroad.common.file_reader import CommonRoadFileReader
    from commonroad.common.file_writer import CommonRoadFileWriter
    from commonroad.common.util import FileFormat
    from commonroad.common.writer.file_writer_interface import OverwriteExistingFile

    out.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc, problems = CommonRoadFileReader(str(xml)).open()
        writer = CommonRoadFileWriter(sc, problems, file_format=FileFormat.PROTOBUF)
        bid = str(sc.scenario_id)
        always = OverwriteExistingFile.ALWAYS
        writer.write_map_to_file(str(out / ((map_name or bid.rsplit("_", 2)[0]) + ".pb")), always)
        writer.write_dynamic_to_file(str(out / (bid + ".pb")), always)
        if scenario:
            writer.write_scenario_to_file(str(out / (bid + "-SC.pb")), always)
    return out / (bid + ".pb")


def assert_same(a, b) -> None:
    assert (a.benchmark_id, a.dt, a.light_ids) == (b.benchmark_id, b.dt, b.light_ids)
    assert [t.obstacle_id for t in a.tracks] == [t.obstacle_id for t in b.tracks]
    for x, y in zip(a.tracks, b.tracks):
        assert np.array_equal(x.time_steps, y.time_steps) and np.array_equal(x.xy, y.xy)
        assert np.array_equal(x.yaw, y.yaw) and np.array_equal(x.v, y.v)
        assert (x.kind, x.length, x.width) == (y.kind, y.length, y.width)
    la, lb = a.lanemap, b.lanemap
    assert [ln.lane_id for ln in la.lanes] == [ln.lane_id for ln in lb.lanes]
    for p, q in zip(la.lanes, lb.lanes):
        assert np.array_equal(p.centerline, q.centerline)
        assert (p.successors, p.successor_policies, p.left_neighbor, p.right_neighbor, p.left_type, p.right_type,
                p.speed_limit) == (q.successors, q.successor_policies, q.left_neighbor, q.right_neighbor, q.left_type,
                                   q.right_type, q.speed_limit)
    assert [(s.lane_id, s.s, s.light_id) for s in la.stop_lines] == [(s.lane_id, s.s, s.light_id) for s in lb.stop_lines]
    assert len(la.lights) == len(lb.lights)
    for p, q in zip(la.lights, lb.lights):
        assert [p.phase(t, a.dt) for t in range(0, 900, 7)] == [q.phase(t, b.dt) for t in range(0, 900, 7)]
    assert [w.kind for w in a.warnings] == [w.kind for w in b.warnings]


def test_names_say_which_file_is_the_recording(tmp_path):
    assert pb_kind(Path("USA_Lanker-1_1_T-1.pb")) == "dynamic"
    assert pb_kind(Path("USA_Lanker-1_1_T-1-SC.pb")) == "scenario"
    assert pb_kind(Path("USA_Lanker-1.pb")) == "map"
    assert pb_kind(Path("DEU_Starnberg-1_1.pb")) == "map"
    assert pb_kind(Path("C-DEU_B471-2_1_T-1.pb")) == "dynamic" and pb_kind(Path("recording.pb")) == "unknown"
    (tmp_path / "recording.pb").write_bytes(b"")
    with pytest.raises(ValueError, match="'recording' is no CommonRoad benchmark id"):
        load_commonroad(tmp_path / "recording.pb")
    (tmp_path / "DEU_Starnberg-1_1.pb").write_bytes(b"")
    assert map_file(tmp_path / "DEU_Starnberg-1_1_T-1.pb") == tmp_path / "DEU_Starnberg-1_1.pb"  # the older layout
    (tmp_path / "DEU_Starnberg-1.pb").write_bytes(b"")
    assert map_file(tmp_path / "DEU_Starnberg-1_1_T-1.pb") == tmp_path / "DEU_Starnberg-1_1.pb"  # the closer name first
    assert map_file(tmp_path / "DEU_Starnberg-1_2_T-1.pb") == tmp_path / "DEU_Starnberg-1.pb"


def test_peachtree_as_2024_protobuf_reads_as_its_xml(tmp_path):
    """Lights (cycles in the dynamic file, lights in the map), stop lines, junction turns and every track."""
    xml = load_commonroad(PEACH)
    assert_same(xml, load_commonroad(to_pb(PEACH, tmp_path / "sc")))
    assert_same(xml, load_commonroad(to_pb(PEACH, tmp_path / "no_sc", scenario=False)))
    assert len(xml.lanemap.lights) == 4


def test_us101_tags_come_from_the_scenario_file(tmp_path):
    """The highway tag (kept with the planning problems in 2024) defaults the missing limits to 65 mph; without the
    scenario file the same lanes get the town default, with the same warnings."""
    xml = load_commonroad(US101)
    assert_same(xml, load_commonroad(to_pb(US101, tmp_path / "sc")))
    bare = load_commonroad(to_pb(US101, tmp_path / "no_sc", scenario=False))
    assert {ln.speed_limit for ln in xml.lanemap.lanes} == {29.06}
    assert {ln.speed_limit for ln in bare.lanemap.lanes} == {13.9}
    assert [w.kind for w in bare.warnings] == [w.kind for w in xml.warnings]


def test_companions_and_broken_files_are_one_line_errors(tmp_path):
    dyn = to_pb(PEACH, tmp_path / "a")
    for companion, kind in ((tmp_path / "a" / "USA_Peach-4.pb", "map"), (dyn.with_name(dyn.stem + "-SC.pb"), "scenario")):
        with pytest.raises(ValueError, match=f"{companion}: a CommonRoad 2024 {kind} file, no recorded traffic"):
            load_commonroad(companion)
    (tmp_path / "a" / "USA_Peach-4.pb").rename(tmp_path / "a" / "elsewhere.pb")
    with pytest.raises(ValueError, match=r"without its map file; expected .*USA_Peach-4_8\.pb or .*USA_Peach-4\.pb"):
        load_commonroad(dyn)
    bad = to_pb(PEACH, tmp_path / "b")
    bad.write_bytes(bad.read_bytes()[:-100])  # truncated
    with pytest.raises(ValueError) as err:
        load_commonroad(bad)
    assert str(bad) in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(ValueError, match="exceeds the limit"):
        load_commonroad(to_pb(PEACH, tmp_path / "c"), max_bytes=1000)


def test_evaluate_real_reads_a_2024_recording_beside_xml_and_lists_its_companions(tmp_path):
    dyn = to_pb(PEACH, tmp_path)
    scenarios, skipped = load_files([US101, dyn, tmp_path / "USA_Peach-4.pb"])
    assert [s.benchmark_id for s in scenarios] == ["USA_US101-4_1_T-1", "USA_Peach-4_8_T-1"]
    assert list(skipped) == [str(tmp_path / "USA_Peach-4.pb")]
    assert "map file, no recorded traffic" in skipped[str(tmp_path / "USA_Peach-4.pb")]


def to_3_0(xml: Path, out: Path) -> Path:
    """`xml` (2020a) split as a CommonRoad 3.0 pair in the layout of commonroad-io's DEU_Speyer-2 test files: the map
    file `<map>-<id>.xml` (location, lanelets, signs, lights, intersections) and the dynamic file `<benchmark
    id>.xml` (time step, tags, obstacles), both commonRoadVersion 3.0; returns the dynamic file."""
    import xml.etree.ElementTree as ET

    root = ET.parse(xml).getroot()
    bid = root.get("benchmarkID")
    head = {k: v for k, v in root.attrib.items() if k != "timeStepSize"} | {"commonRoadVersion": "3.0"}
    mroot = ET.Element("commonRoad", head | {"benchmarkID": bid.rsplit("_", 2)[0]})
    droot = ET.Element("commonRoad", dict(root.attrib) | {"commonRoadVersion": "3.0"})
    for e in root:
        (mroot if e.tag in ("location", "lanelet", "trafficSign", "trafficLight", "intersection") else droot).append(e)
    out.mkdir(parents=True, exist_ok=True)
    ET.ElementTree(mroot).write(out / (mroot.get("benchmarkID") + ".xml"), encoding="UTF-8", xml_declaration=True)
    ET.ElementTree(droot).write(out / (bid + ".xml"), encoding="UTF-8", xml_declaration=True)
    return out / (bid + ".xml")


def test_a_3_0_xml_pair_reads_as_its_2020a_file(tmp_path):
    xml = load_commonroad(PEACH)
    dyn = to_3_0(PEACH, tmp_path)
    merged = load_commonroad(dyn)
    assert merged.warnings[0].kind == "version" and "3.0 read as 2020a with the map of USA_Peach-4.xml" in \
        merged.warnings[0].message
    assert_same(xml, replace(merged, warnings=merged.warnings[1:]))
    with pytest.raises(ValueError, match=r"USA_Peach-4\.xml: a CommonRoad 3.0 map file, no recorded traffic"):
        load_commonroad(tmp_path / "USA_Peach-4.xml")
    (tmp_path / "USA_Peach-4.xml").unlink()
    with pytest.raises(ValueError, match=r"CommonRoad 3.0 dynamic file without its map file; expected .*USA_Peach-4\.xml"):
        load_commonroad(dyn)
