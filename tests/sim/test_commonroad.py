"""CommonRoad reader/writer (commonroad-io): the shipped NGSIM files, bad input, map queries, round trip, figure."""

from __future__ import annotations

import io
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from experiments.commonroad_files import write_commonroad
from sim.commonroad import (
    DEFAULT_SPEED_LIMIT,
    HIGHWAY_SPEED_LIMIT,
    Track,
    load_commonroad,
    parse_commonroad,
    tracks_from_arrays,
    warning_lines,
)
from sim.lanemap import Lane, LaneMap, StopLine, TrafficLight
from sim.types import BoundaryType, LightPhase, Policy
from tests.paths import COMMONROAD_DIR, TEST_DATA

DATA = COMMONROAD_DIR
US101 = DATA / "USA_US101-4_1_T-1.xml"
PEACH = DATA / "USA_Peach-4_8_T-1.xml"
LANKER = DATA / "USA_Lanker-1_1_T-1.xml"


@pytest.fixture(scope="module")
def scenarios():
    return {p.name: load_commonroad(p) for p in (US101, PEACH, LANKER)}


@pytest.mark.parametrize(
    "name, lanelets, cars, lights",
    [
        ("USA_US101-4_1_T-1.xml", 12, 22, 0),  # 2020a <dynamicObstacle>
        ("USA_Peach-4_8_T-1.xml", 79, 9, 4),  # 2020a
        ("USA_Lanker-1_1_T-1.xml", 91, 24, 0),  # 2018b <obstacle><role>dynamic</role>
    ],
)
def test_shared_files_load_with_readme_counts(scenarios, name, lanelets, cars, lights):
    sc = scenarios[name]
    assert len(sc.lanemap.lanes) == lanelets
    assert len(sc.tracks) == cars
    assert all(tr.kind == "car" for tr in sc.tracks)
    assert len(sc.lanemap.lights) == lights
    assert sc.dt == pytest.approx(0.1)
    assert sc.benchmark_id == name.removesuffix(".xml")
    for tr in sc.tracks:
        assert np.array_equal(tr.time_steps, np.arange(tr.time_steps[0], tr.time_steps[0] + len(tr.time_steps)))


def test_known_first_states_read_back_exactly(scenarios):
    # From the XML text: US101 <dynamicObstacle id="373"> initialState, Lanker <obstacle id="1213"> (2018b).
    tr = scenarios[US101.name].track(373)
    assert tr.time_steps[0] == 0
    assert tuple(tr.xy[0]) == (20.8465, -38.8751)
    assert tr.yaw[0] == -0.74444 and tr.v[0] == 16.322
    assert (tr.length, tr.width) == (4.7244, 2.1031)
    tr = scenarios[LANKER.name].track(1213)
    assert tuple(tr.xy[0]) == (6.6928, 14.2381) and tr.yaw[0] == 1.1332 and tr.v[0] == 9.6378
    assert tuple(tr.xy[1]) == (7.1255, 15.1052) and tr.yaw[1] == 1.0983 and tr.time_steps[1] == 1
    tr = scenarios[PEACH.name].track(507)
    assert len(tr.time_steps) == 3 and tuple(tr.xy[0]) == (-8.1864, 14.4662) and tr.v[0] == 6.9799


def test_peachtree_lights_stop_lines_and_turns(scenarios):
    sc = scenarios[PEACH.name]
    lm = sc.lanemap
    assert sc.light_ids == (43918, 43919, 43920, 43921)
    # <trafficLight id="43918">: green 400, yellow 30, red 570 steps, timeOffset 590, dt 0.1 s.
    lt = lm.lights[0]
    assert (lt.green_s, lt.amber_s, lt.red_s) == pytest.approx((40.0, 3.0, 57.0))
    for step in range(0, 3000, 7):  # CommonRoad: phase at cycle position (t - offset) mod cycle
        pos = (step - 590) % 1000
        want = LightPhase.GREEN if pos < 400 else LightPhase.AMBER if pos < 430 else LightPhase.RED
        assert lt.phase(step, sc.dt) == want, step
    assert len(lm.stop_lines) == 13  # 13 <stopLine> elements, each on a lanelet that also has a trafficLightRef
    assert all(sl.light_id in range(4) for sl in lm.stop_lines)
    sl = lm.stop_lines_on(43349)[0]  # stop line at the lanelet's end, controlled by light 43920 (index 2)
    assert sl.light_id == 2 and sl.s == pytest.approx(lm.lane(43349).length)
    # Intersection: 43349's successor 43590 is listed as successorsLeft; 43343 turns right into 43640.
    assert lm.lane(43349).successor_policies == (Policy.TURN_LEFT,)
    assert dict(zip(lm.lane(43343).successors, lm.lane(43343).successor_policies))[43640] == Policy.TURN_RIGHT
    assert lm.lane(43590).intersection_id == 43922 and lm.lane(43349).intersection_id == -1
    # Speed limit from the R2-1 traffic sign, markings from <lineMarking>, neighbours only same-direction.
    ln = lm.lane(43349)
    assert ln.speed_limit == pytest.approx(15.6464)  # <trafficSignRef ref="43839">: R2-1, 15.6464
    assert ln.right_neighbor == 43208 and ln.left_neighbor is None  # adjacentLeft is drivingDir="opposite"
    assert ln.left_type == BoundaryType.SOLID


def test_us101_lane_changes_and_speed_default(scenarios):
    lm = scenarios[US101.name].lanemap
    ln = lm.lane(42)  # dashed both sides, neighbours 2 (left) and 6 (right)
    assert (ln.left_neighbor, ln.right_neighbor) == (2, 6)
    assert ln.left_type == ln.right_type == BoundaryType.BROKEN
    assert lm.lane(2).left_type == BoundaryType.SOLID  # broad_solid
    assert lm.lane(2).successors == (4,) and lm.lane(2).successor_policies == (Policy.FORWARD,)
    assert all(ln.speed_limit == HIGHWAY_SPEED_LIMIT for ln in lm.lanes)  # tagged <highway/>, no limit given
    x, y = lm.lane(42).centerline[3]
    yaw = math.atan2(*(lm.lane(42).centerline[4] - lm.lane(42).centerline[3])[::-1])
    pol = lm.feasible_policies(x, y, yaw)
    assert Policy.LANE_CHANGE_LEFT in pol and Policy.LANE_CHANGE_RIGHT in pol


def test_lanker_2018b_speed_limits_and_default_markings(scenarios):
    lm = scenarios[LANKER.name].lanemap
    ln = lm.lane(3419)  # <speedLimit>13.4112, adjacentLeft opposite, adjacentRight same (3422)
    assert ln.speed_limit == pytest.approx(13.4112)
    assert ln.left_neighbor is None and ln.right_neighbor == 3422
    assert ln.left_type == BoundaryType.SOLID and ln.right_type == BoundaryType.BROKEN  # no markings in 2018b
    assert ln.successors == (3432,)


def test_lanemap_queries_on_loaded_maps(scenarios):
    for sc in scenarios.values():
        lm = sc.lanemap
        d_all = []
        for tr in sc.tracks:
            _, s, d = lm.project(tr.xy, tr.yaw)
            assert np.all(s >= -1e-9)
            d_all.append(np.abs(d))
        d_all = np.concatenate(d_all)
        assert np.median(d_all) < 1.0 and np.quantile(d_all, 0.95) < 2.5, sc.benchmark_id
        tr = max(sc.tracks, key=lambda t: len(t.time_steps))
        ref = lm.reference_line(*tr.xy[0], tr.yaw[0], Policy.FORWARD, 30.0)
        assert ref is not None and np.linalg.norm(ref.points[0] - tr.xy[0]) < 2.5
        assert ref.points.shape[1] == 2 and len(ref.points) > 10
        d_solid, d_broken = lm.boundary_sdf(tr.xy)
        assert np.all(np.isfinite(d_solid))
        assert np.mean(d_solid > 0) > 0.9  # recorded vehicles drive inside the lanes
        far = lm.bounds_max + 50.0
        assert lm.boundary_sdf(far[None])[0][0] < 0


# ------------------------------------------------------------------------------------------------ bad input
def _xml(body: str, version: str = "2020a", dt: str = "0.1") -> str:
    return (
        f'<?xml version="1.0"?>\n<commonRoad benchmarkID="ZAM_Test-1_1_T-1" commonRoadVersion="{version}" '
        f'timeStepSize="{dt}">{body}</commonRoad>'
    )


def _lanelet(lid: int, left: str = "0 1;10 1", right: str = "0 -1;10 -1", extra: str = "") -> str:
    def bound(tag, pts):
        ps = "".join(f"<point><x>{p.split()[0]}</x><y>{p.split()[1]}</y></point>" for p in pts.split(";"))
        return f"<{tag}>{ps}</{tag}>"

    return f'<lanelet id="{lid}">{bound("leftBound", left)}{bound("rightBound", right)}{extra}</lanelet>'


def _state(tag: str, t: int, x: float) -> str:
    return (
        f"<{tag}><position><point><x>{x}</x><y>0.0</y></point></position><orientation><exact>0.0</exact>"
        f"</orientation><time><exact>{t}</exact></time><velocity><exact>5.0</exact></velocity></{tag}>"
    )


def _obstacle(oid: int, steps: list[int]) -> str:
    traj = "".join(_state("state", t, 0.5 * t) for t in steps[1:])
    return (
        f'<dynamicObstacle id="{oid}"><type>car</type><shape><rectangle><length>4.0</length><width>1.8</width>'
        f"</rectangle></shape>{_state('initialState', steps[0], 0.5 * steps[0])}<trajectory>{traj}</trajectory>"
        "</dynamicObstacle>"
    )


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "case.xml"
    p.write_text(text)
    return p


def test_minimal_file_loads(tmp_path):
    sc = load_commonroad(_write(tmp_path, _xml(_lanelet(7) + _obstacle(3, [0, 1, 2]))))
    assert [ln.lane_id for ln in sc.lanemap.lanes] == [7]
    np.testing.assert_allclose(sc.lanemap.lane(7).centerline, [[0, 0], [10, 0]])
    assert sc.track(3).time_steps.tolist() == [0, 1, 2] and sc.track(3).xy[2].tolist() == [1.0, 0.0]


def test_truncated_file_is_a_clear_error(tmp_path):
    text = _xml(_lanelet(7) + _obstacle(3, [0, 1, 2]))
    path = _write(tmp_path, text[: len(text) // 2])
    with pytest.raises(ValueError, match=r"case\.xml.*not a well-formed"):
        load_commonroad(path)


def test_unknown_version_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match=r"case\.xml.*commonRoad.*commonRoadVersion = '2031x'"):
        load_commonroad(_write(tmp_path, _xml(_lanelet(7), version="2031x")))


def test_lanelet_bound_with_one_point_is_skipped_with_a_warning(tmp_path):
    sc = load_commonroad(_write(tmp_path, _xml(_lanelet(7) + _lanelet(8, right="0 -1"))))
    assert [ln.lane_id for ln in sc.lanemap.lanes] == [7]
    (w,) = [w for w in sc.warnings if w.kind == "degenerate lanelet"]
    assert w.element == '<lanelet id="8">' and "<rightBound> has 1 point" in w.message
    assert any('case.xml: <lanelet id="8"> <rightBound> has 1 point' in line for line in warning_lines(sc))


def test_track_with_time_gap_keeps_the_longest_run(tmp_path):
    sc = load_commonroad(_write(tmp_path, _xml(_lanelet(7) + _obstacle(5, [0, 1, 2, 4, 5, 6, 7]))))
    assert sc.track(5).time_steps.tolist() == [4, 5, 6, 7]
    assert sc.warning_counts == {"track gap": 1, "missing speed limit": 1}
    assert [w.element for w in sc.warnings if w.kind == "track gap"] == ['<dynamicObstacle id="5">']


def test_2018b_obstacle_gap_and_dangling_refs(tmp_path):
    ob = _obstacle(9, [0, 2, 3]).replace("dynamicObstacle", "obstacle").replace("<type>", "<role>dynamic</role><type>")
    sc = load_commonroad(_write(tmp_path, _xml(_lanelet(7) + ob, version="2018b")))
    assert sc.track(9).time_steps.tolist() == [2, 3] and "track gap" in sc.warning_counts
    sc = load_commonroad(_write(tmp_path, _xml(_lanelet(7, extra='<successor ref="99"/>'))))
    assert sc.lanemap.lane(7).successors == ()
    assert any(w.kind == "dangling reference" and '<successor ref="99">' in w.message for w in sc.warnings)


def test_turn_classification_and_stop_line_points(tmp_path):
    # 7 runs east; 8 continues east, 9 bends north (left), 10 bends south (right).
    body = (
        _lanelet(7, extra='<successor ref="8"/><successor ref="9"/><successor ref="10"/>'
                 '<stopLine><point><x>6</x><y>1</y></point><point><x>6</x><y>-1</y></point></stopLine>')
        + _lanelet(8, "10 1;20 1", "10 -1;20 -1")
        + _lanelet(9, "10 1;12 5;12 12", "10 -1;14 4;14 12")
        + _lanelet(10, "10 1;14 -4;14 -12", "10 -1;12 -5;12 -12")
    )
    lm = load_commonroad(_write(tmp_path, _xml(body))).lanemap
    assert lm.lane(7).successor_policies == (Policy.FORWARD, Policy.TURN_LEFT, Policy.TURN_RIGHT)
    (sl,) = lm.stop_lines
    assert sl.lane_id == 7 and sl.s == pytest.approx(6.0) and sl.light_id == -1


# ------------------------------------------------------------------------------------------------ writer
def _sim_map() -> LaneMap:
    a = Lane(0, np.array([[0, 0], [50, 0]]), np.array([[0, 1.75], [50, 1.75]]), np.array([[0, -1.75], [50, -1.75]]),
             right_type=BoundaryType.BROKEN, right_neighbor=1, successors=(2,), successor_policies=(Policy.FORWARD,),
             speed_limit=11.0)
    b = Lane(1, np.array([[0, -3.5], [50, -3.5]]), np.array([[0, -1.75], [50, -1.75]]),
             np.array([[0, -5.25], [50, -5.25]]), left_type=BoundaryType.BROKEN, left_neighbor=0)
    c = Lane(2, np.array([[50, 0], [60, 0]]), np.array([[50, 1.75], [60, 1.75]]), np.array([[50, -1.75], [60, -1.75]]),
             left_type=BoundaryType.NONE, right_type=BoundaryType.NONE, intersection_id=0)
    return LaneMap(
        [a, b, c],
        stop_lines=[StopLine(0, 0, 50.0, (50.0, 1.75), (50.0, -1.75), light_id=0)],
        lights=[TrafficLight(0, (52.0, 3.0), green_s=10.0, amber_s=3.0, red_s=12.0, offset_s=4.5)],
    )


def test_tracks_from_arrays_groups_and_sorts():
    ids = np.array([3, 2, 3, 2, 3])
    frames = np.array([11, 5, 10, 6, 12])
    x = np.arange(5.0)
    trs = tracks_from_arrays(ids, frames, x, -x, 0.1 * x, 2 * x, 0.1)
    assert [t.obstacle_id for t in trs] == [2, 3]
    assert trs[1].time_steps.tolist() == [10, 11, 12] and trs[1].xy[:, 0].tolist() == [2.0, 0.0, 4.0]
    with pytest.raises(ValueError, match="track 3 time_steps jump from 10 to 12"):
        tracks_from_arrays(np.array([3, 3]), np.array([12, 10]), x[:2], x[:2], x[:2], x[:2], 0.1)


def test_write_read_round_trip(tmp_path):
    lm = _sim_map()
    rng = np.random.default_rng(0)
    n = 30
    agent_ids = np.repeat([0, 2, 3], n)
    frames = np.tile(np.arange(n) + 7, 3)
    x, y = rng.normal(size=3 * n) * 10, rng.normal(size=3 * n)
    yaw, speed = rng.uniform(-3, 3, 3 * n), rng.uniform(0, 15, 3 * n)
    tracks = tracks_from_arrays(agent_ids, frames, x, y, yaw, speed, 0.1)
    path = tmp_path / "out" / "episode.xml"
    path.parent.mkdir()
    write_commonroad(path, lm, tracks, 0.1, "ZAM_Trajpred-1_1_T-1")
    assert not list(path.parent.glob("*.tmp"))
    sc = load_commonroad(path)
    assert len(sc.lanemap.lanes) == 3 and len(sc.tracks) == 3 and sc.benchmark_id == "ZAM_Trajpred-1_1_T-1"
    for a, b in zip(tracks, sc.tracks):
        assert b.obstacle_id == a.obstacle_id and np.array_equal(b.time_steps, a.time_steps)
        assert np.array_equal(b.xy, a.xy) and np.array_equal(b.yaw, a.yaw) and np.array_equal(b.v, a.v)
    # Lane ids clash with agent ids (0, 2), so every lanelet id is shifted by the same amount.
    shift = sc.lanemap.lanes[0].lane_id
    for a, b in zip(lm.lanes, sc.lanemap.lanes):
        assert b.lane_id == a.lane_id + shift
        assert np.array_equal(a.left, b.left) and np.array_equal(a.right, b.right)
        assert (a.left_type, a.right_type, a.speed_limit) == (b.left_type, b.right_type, b.speed_limit)
        assert b.successors == tuple(s + shift for s in a.successors) and b.successor_policies == a.successor_policies
        assert (b.intersection_id == -1) == (a.intersection_id == -1)
    assert sc.lanemap.lane(shift + 1).left_neighbor == shift
    assert sc.lanemap.lights[0] == lm.lights[0]
    (sl,) = sc.lanemap.stop_lines
    assert (sl.lane_id, sl.s, sl.p0, sl.p1, sl.light_id) == (shift, 50.0, (50.0, 1.75), (50.0, -1.75), 0)
    for step in range(0, 500, 3):
        assert sc.lanemap.lights[0].phase(step, 0.1) == lm.lights[0].phase(step, 0.1)


def test_shared_file_round_trip_is_identical(scenarios):
    sc = scenarios[PEACH.name]
    buf = io.BytesIO()
    write_commonroad(buf, sc.lanemap, sc.tracks, sc.dt, sc.benchmark_id)
    text = io.StringIO()
    write_commonroad(text, sc.lanemap, sc.tracks, sc.dt, sc.benchmark_id)
    assert text.getvalue().encode() == buf.getvalue()
    back = parse_commonroad(ET.fromstring(buf.getvalue()))
    assert [ln.lane_id for ln in back.lanemap.lanes] == [ln.lane_id for ln in sc.lanemap.lanes]
    assert [ln.successor_policies for ln in back.lanemap.lanes] == [ln.successor_policies for ln in sc.lanemap.lanes]
    # Light timings and stop-line arc positions are computed (dt products, projections): compared with a tolerance.
    for a, b in zip(back.lanemap.lights, sc.lanemap.lights):
        assert a.light_id == b.light_id and a.position == b.position
        assert (a.green_s, a.amber_s, a.red_s, a.offset_s) == pytest.approx((b.green_s, b.amber_s, b.red_s, b.offset_s), abs=1e-9)
    assert len(back.lanemap.stop_lines) == len(sc.lanemap.stop_lines)
    for a, b in zip(back.lanemap.stop_lines, sc.lanemap.stop_lines):
        assert (a.stop_id, a.lane_id, a.light_id, a.p0, a.p1) == (b.stop_id, b.lane_id, b.light_id, b.p0, b.p1)
        assert a.s == pytest.approx(b.s, abs=1e-9)
    # Positions are read verbatim from the file and written back digit for digit: exact.
    assert all(np.array_equal(a.xy, b.xy) for a, b in zip(sc.tracks, back.tracks))


def test_track_validation():
    with pytest.raises(ValueError, match="track 4 xy"):
        Track(4, np.arange(3), np.zeros((2, 2)), np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="track 4 length"):
        Track(4, np.arange(3), np.zeros((3, 2)), np.zeros(3), np.zeros(3), length=0.0)


def test_scene_figure_draws_map_tracks_and_predictions(scenarios):
    from experiments.figures import scene_figure

    sc = scenarios[US101.name]
    preds = {"cv": [tr.xy[:5] + 1.0 for tr in sc.tracks[:3]], "ours": [sc.tracks[0].xy[:5]]}
    fig = scene_figure(sc, preds)
    ax = fig.axes[0]
    labels = {line.get_label() for line in ax.get_lines()}
    assert {"cv", "ours"} <= labels
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    img = np.asarray(canvas.buffer_rgba())
    assert img.shape[2] == 4 and img[..., :3].std() > 5  # something is drawn


def test_static_obstacles_both_layouts(tmp_path):
    state = ("<initialState><position><point><x>10.0</x><y>0.0</y></point></position><orientation><exact>"
             f"{math.pi / 2}</exact></orientation><time><exact>0</exact></time></initialState>")
    shape = "<shape><rectangle><length>4.0</length><width>2.0</width></rectangle></shape>"
    for version, ob in (
        ("2020a", f'<staticObstacle id="50"><type>parkedVehicle</type>{shape}{state}</staticObstacle>'),
        ("2018b", f'<obstacle id="50"><role>static</role><type>parkedVehicle</type>{shape}{state}</obstacle>'),
    ):
        sc = load_commonroad(_write(tmp_path, _xml(_lanelet(7) + ob, version=version)))
        (poly,) = sc.static_obstacles
        assert sc.tracks == ()
        np.testing.assert_allclose(np.sort(poly[:, 0]), [9, 9, 11, 11], atol=1e-12)
        np.testing.assert_allclose(np.sort(poly[:, 1]), [-2, -2, 2, 2], atol=1e-12)


def test_record_errors_name_the_file(tmp_path):
    # A lanelet whose bounds coincide has a zero-length centre line: skipped; with no other lanelet the file fails.
    with pytest.raises(ValueError, match=r"case\.xml: has no usable <lanelet>"):
        load_commonroad(_write(tmp_path, _xml(_lanelet(7, "0 0;0 0", "0 0;0 0"))))
    sc = load_commonroad(_write(tmp_path, _xml(_lanelet(8) + _lanelet(7).replace(' id="7"', ""))))
    assert [ln.lane_id for ln in sc.lanemap.lanes] == [8] and sc.warning_counts["bad id"] == 1


# ------------------------------------------------------------------------------------------------ messy files
def test_shipped_files_are_in_the_repo():
    for p in (US101, PEACH, LANKER, DATA / "LICENSE-commonroad-io.txt", DATA / "README.md"):
        assert p.is_file(), p
    assert "BSD 3-Clause" in (DATA / "LICENSE-commonroad-io.txt").read_text()


@pytest.mark.parametrize("name", ["entity_bomb.xml", "external_entity.xml"])
def test_entities_are_refused_before_expansion(name):
    with pytest.raises(ValueError) as err:
        load_commonroad(TEST_DATA / name)
    msg = str(err.value)
    assert "\n" not in msg and name in msg and "<!DOCTYPE>" in msg and "refused" in msg
    assert "root:" not in msg  # nothing of /etc/passwd was read into the message


def test_light_without_green_is_skipped_and_its_stop_line_kept_uncontrolled():
    sc = load_commonroad(TEST_DATA / "messy_light_without_green.xml")
    assert sc.light_ids == (802,) and len(sc.lanemap.lights) == 1 and sc.lanemap.lights[0].light_id == 0
    assert sc.warning_counts == {"unusable traffic light": 1}
    assert sc.warnings[0].element == '<trafficLight id="801">'
    (sl1,) = sc.lanemap.stop_lines_on(1)
    (sl2,) = sc.lanemap.stop_lines_on(2)
    assert sl1.light_id == -1 and sl2.light_id == 0 and sl1.s == pytest.approx(100.0)


def test_degenerate_lanelets_are_skipped_and_references_to_them_dropped():
    sc = load_commonroad(TEST_DATA / "messy_degenerate_lanelet.xml")
    assert sorted(ln.lane_id for ln in sc.lanemap.lanes) == [1, 4]
    assert sc.warning_counts == {"degenerate lanelet": 2, "resampled lanelet": 1, "dangling reference": 2}
    assert sc.lanemap.lane(1).successors == ()
    lane4 = sc.lanemap.lane(4)
    assert len(lane4.left) == len(lane4.right) == 3
    np.testing.assert_allclose(lane4.right[1], [50.0, 1.75], atol=1e-12)  # resampled at equal arc fractions


def test_missing_or_bad_speed_limits_are_defaulted():
    sc = load_commonroad(TEST_DATA / "messy_missing_speed_limit.xml")
    assert all(ln.speed_limit == DEFAULT_SPEED_LIMIT for ln in sc.lanemap.lanes)
    assert sc.warning_counts == {"bad speed limit": 1, "missing speed limit": 2}


def test_duplicate_ids_keep_the_first_and_name_the_file_and_obstacle_id():
    path = TEST_DATA / "messy_duplicate_ids.xml"
    sc = load_commonroad(path)
    assert [t.obstacle_id for t in sc.tracks] == [373, 374]
    assert sc.track(373).xy[0, 0] == 0.0  # the first <dynamicObstacle id="373">, not the later one at x0 = 5
    assert sc.warning_counts == {"duplicate id": 3} and len(sc.lanemap.lanes) == 1
    lines = warning_lines(sc)
    assert any(str(path) in line and '<dynamicObstacle id="373"> id 373 repeats' in line for line in lines)
    assert any('<dynamicObstacle id="1"> id 1 repeats the id of an earlier <lanelet>' in line for line in lines)


def test_messy_tracks_keep_what_is_usable():
    sc = load_commonroad(TEST_DATA / "messy_tracks.xml")
    assert sc.warning_counts == {"unknown obstacle type": 1, "bad state": 1, "track gap": 2}
    assert sc.track(21).time_steps.tolist() == list(range(11, 60))  # NaN at step 10: the longer run after it
    assert sc.track(22).time_steps.tolist() == list(range(25, 60))
    assert sc.track(23).kind == "unknown"
    np.testing.assert_allclose(sc.track(24).v, 10.0, atol=1e-9)  # no velocity recorded: from the positions
    assert all(np.all(np.isfinite(t.xy)) for t in sc.tracks)


def test_clean_2018b_file_at_quarter_second_steps_has_no_warning():
    sc = load_commonroad(TEST_DATA / "clean_2018b_dt025.xml")
    assert sc.dt == 0.25 and sc.warnings == () and sc.lanemap.lane(1).speed_limit == pytest.approx(13.9)
    assert len(sc.track(11).time_steps) == 40


@pytest.mark.parametrize("name, pattern", [
    ("truncated.xml", r"truncated\.xml: not a well-formed CommonRoad XML file"),
    ("unknown_version.xml", r"unknown_version\.xml: .*commonRoadVersion = '2031x'; expected one of"),
])
def test_unreadable_files_are_one_line_errors(name, pattern):
    with pytest.raises(ValueError, match=pattern) as err:
        load_commonroad(TEST_DATA / name)
    assert "\n" not in str(err.value)


def test_paths_that_are_not_files(tmp_path):
    with pytest.raises(ValueError, match=rf"{tmp_path}: is a directory; expected a CommonRoad XML file"):
        load_commonroad(tmp_path)
    with pytest.raises(FileNotFoundError, match=r"nope\.xml: no such file"):
        load_commonroad(tmp_path / "nope.xml")


def test_size_guards(tmp_path):
    path = _write(tmp_path, _xml(_lanelet(7) + "".join(_obstacle(i, [0, 1]) for i in range(10, 16))))
    with pytest.raises(ValueError, match=r"case\.xml: 6 obstacles exceed the limit of 5; expected a smaller scenario"):
        load_commonroad(path, max_obstacles=5)
    with pytest.raises(ValueError, match=r"case\.xml: file size \d+ B exceeds the limit of 1000 B"):
        load_commonroad(path, max_bytes=1000)
    assert len(load_commonroad(path).tracks) == 6


def test_nan_in_a_track_names_the_row():
    with pytest.raises(ValueError, match=r"track 4 xy: row 2 \(time step 2\) is \[nan, 0.0\]; expected finite values"):
        Track(4, np.arange(3), np.array([[0, 0], [1, 0], [np.nan, 0]]), np.zeros(3), np.zeros(3))


def test_the_minimal_file_is_read_by_commonroad_io(tmp_path):
    # Header parts commonroad-io needs (location, scenarioTags, author) are defaulted; they carry nothing we use.
    sc = load_commonroad(_write(tmp_path, _xml(_lanelet(7) + _obstacle(3, [0, 1]))))
    assert set(sc.warning_counts) == {"missing speed limit"}


def test_obstacles_commonroad_io_cannot_build_are_skipped_one_by_one():
    # An empty trajectory, a negative length, a non-number in a state: commonroad-io fails on the whole file;
    # the map and each obstacle are then read on their own, and only the bad obstacles are lost.
    sc = load_commonroad(TEST_DATA / "messy_obstacles_commonroad_io_rejects.xml")
    assert [t.obstacle_id for t in sc.tracks] == [31] and len(sc.track(31).time_steps) == 60
    assert sc.warning_counts == {"unreadable obstacle": 3}
    assert [w.element for w in sc.warnings] == [f'<dynamicObstacle id="{i}">' for i in (32, 33, 34)]
    assert all("commonroad-io cannot build it" in w.message for w in sc.warnings)


def test_non_finite_speed_comes_from_the_positions(tmp_path):
    ob = _obstacle(3, [0, 1, 2]).replace("<exact>5.0</exact></velocity>", "<exact>inf</exact></velocity>", 1)
    sc = load_commonroad(_write(tmp_path, _xml(_lanelet(7) + ob)))
    np.testing.assert_allclose(sc.track(3).v, [5.0, 5.0, 5.0])  # x advances 0.5 m per 0.1 s step
    assert sc.warning_counts["bad state"] == 1
