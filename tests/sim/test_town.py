"""Town specs, the lane-map builder, the seeded generator and the preset maps."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from matplotlib.path import Path

from sim.roads import find_overlap
from sim.segments import dubins, end_pose, sample_segments
from sim.town import (
    CONNECTOR_BASE,
    IntersectionSpec,
    RoadSpec,
    Segment,
    TownSpec,
    build_map,
    build_town,
    crossing_town,
    curved_road_town,
    generate_town,
    intersection_town,
    multilane_town,
)
from sim.types import BoundaryType, Policy
from tests.factories import four_way, straight_road

SEEDS = range(20)


# ---------------------------------------------------------------------------------------------- geometry
def test_segments_sample_exact_arcs_and_end_poses():
    segs = (Segment.straight(10.0), Segment.arc(20.0, math.pi / 2), Segment.arc(5.0, -math.pi))
    pts, yaws = sample_segments((1.0, 2.0, 0.0), segs)
    assert np.max(np.linalg.norm(np.diff(pts, axis=0), axis=1)) <= 1.0 + 1e-9
    np.testing.assert_allclose(pts[10], [11.0, 2.0], atol=1e-12)
    on_arc = pts[10 : 10 + 32]
    np.testing.assert_allclose(np.hypot(on_arc[:, 0] - 11.0, on_arc[:, 1] - 22.0), 20.0, atol=1e-9)
    x, y, h = end_pose((1.0, 2.0, 0.0), segs)
    np.testing.assert_allclose([x, y], pts[-1], atol=1e-9)
    assert h == pytest.approx(math.remainder(yaws[-1], 2 * math.pi))


@pytest.mark.parametrize("goal", [(115.0, 20.0, 0.0), (115.0, -15.0, 0.3), (140.0, 130.0, math.pi / 2)])
def test_dubins_reaches_the_goal_pose(goal):
    segs = dubins((0.0, 0.0, 0.0), goal, 50.0)
    x, y, h = end_pose((0.0, 0.0, 0.0), segs)
    assert math.hypot(x - goal[0], y - goal[1]) < 1e-6 and abs(math.remainder(h - goal[2], 2 * math.pi)) < 1e-6
    assert all(s.radius in (0.0, 50.0) for s in segs)


# ---------------------------------------------------------------------------------------------- bad input
def _road(**kw):
    base = dict(road_id=0, start=(0.0, 0.0, 0.0), segments=(Segment.straight(100.0),))
    return RoadSpec(**{**base, **kw})


@pytest.mark.parametrize(
    "kw,field,value",
    [
        (dict(lane_width=-3.5), "lane_width", "-3.5"),
        (dict(lane_width=0.0), "lane_width", "0.0"),
        (dict(lanes_forward=0), "lanes_forward", "0"),
        (dict(lanes_forward=4), "lanes_forward", "4"),
        (dict(lanes_backward=-1), "lanes_backward", "-1"),
        (dict(speed_limit=0.0), "speed_limit", "0.0"),
        (dict(segments=()), "segments", "()"),
        (dict(segments=(Segment.arc(3.0, 1.0),)), "segments[0].radius", "3.0"),
        (dict(crosswalks=(150.0,)), "crosswalks", "(150.0,)"),
    ],
)
def test_bad_road_spec_names_field_and_value(kw, field, value):
    with pytest.raises(ValueError, match=re.escape(f"{field} = {value}")):
        _road(**kw)


@pytest.mark.parametrize(
    "kw,field",
    [(dict(length=-1.0), "length"), (dict(radius=-5.0, angle=1.0), "radius"), (dict(radius=5.0), "angle")],
)
def test_bad_segment_names_field(kw, field):
    with pytest.raises(ValueError, match=f"Segment.{field}"):
        Segment(**kw)


def test_bad_intersection_spec():
    with pytest.raises(ValueError, match=r"arms.*\('E', 'X', 'W'\)"):
        IntersectionSpec(0, (0.0, 0.0), ("E", "X", "W"))
    with pytest.raises(ValueError, match=r"red_s = 5.0"):
        IntersectionSpec(0, (0.0, 0.0), red_s=5.0)
    with pytest.raises(ValueError, match=r"half_size = -1"):
        IntersectionSpec(0, (0.0, 0.0), half_size=-1)


def test_disconnected_intersection_is_refused():
    node = IntersectionSpec(0, (0.0, 0.0), half_size=9.0)
    roads = [RoadSpec(k, node.mouth(a), (Segment.straight(100.0),), start_node=0) for k, a in enumerate("ENW")]
    with pytest.raises(ValueError, match=r"node_id=0\).arms has 'S' with no road.*disconnected"):
        TownSpec(tuple(roads), (node,))


def test_road_not_at_a_mouth_and_unknown_node_are_refused():
    node = IntersectionSpec(0, (0.0, 0.0), half_size=9.0)
    roads = [RoadSpec(k, node.mouth(a), (Segment.straight(100.0),), start_node=0) for k, a in enumerate("ENWS")]
    shifted = RoadSpec(3, (3.0, -9.0, -math.pi / 2), (Segment.straight(100.0),), start_node=0)
    with pytest.raises(ValueError, match=r"road_id=3\).start_node = 0.*no arm mouth"):
        TownSpec((*roads[:3], shifted), (node,))
    with pytest.raises(ValueError, match=r"end_node = 7; no intersection"):
        TownSpec((_road(end_node=7),))
    with pytest.raises(ValueError, match=r"half_size = 6.0; expected >= 8.00"):
        small = IntersectionSpec(0, (0.0, 0.0), half_size=6.0)
        TownSpec(tuple(RoadSpec(k, small.mouth(a), (Segment.straight(100.0),), start_node=0) for k, a in enumerate("ENWS")), (small,))


def test_overlapping_roads_are_refused():
    a = _road()
    b = RoadSpec(1, (50.0, -50.0, math.pi / 2), (Segment.straight(100.0),))
    with pytest.raises(ValueError, match="road 0 and road 1 overlap|road 1 and road 0 overlap"):
        TownSpec((a, b))
    loop = RoadSpec(2, (0.0, 0.0, 0.0), (Segment.straight(50.0), Segment.arc(20.0, 3 * math.pi / 2), Segment.straight(50.0)))
    with pytest.raises(ValueError, match=r"roads: road 2 overlaps itself"):
        TownSpec((loop,))
    parallel = RoadSpec(1, (0.0, 8.0, 0.0), (Segment.straight(100.0),))
    assert find_overlap(TownSpec((a, parallel))) is None
    with pytest.raises(ValueError, match="overlap"):
        TownSpec((a, RoadSpec(1, (0.0, 6.0, 0.0), (Segment.straight(100.0),))))


# ---------------------------------------------------------------------------------------------- builder
def test_lane_ids_order_boundaries_and_neighbours():
    town = straight_road(3)
    lm = town.lanemap
    east, west = town.road_lanes(0, 1), town.road_lanes(0, -1)
    assert east == (0, 1, 2) and west == (5, 6, 7)
    for ids, sign in ((east, -1), (west, 1)):
        lanes = [lm.lane(i) for i in ids]
        y = [float(np.mean(ln.centerline[:, 1])) for ln in lanes]
        assert y == pytest.approx([sign * 8.75, sign * 5.25, sign * 1.75])  # right-to-left
        assert lanes[0].right_type == BoundaryType.SOLID and lanes[0].right_neighbor is None
        assert lanes[-1].left_type == BoundaryType.SOLID and lanes[-1].left_neighbor is None
        assert all(ln.width == pytest.approx(3.5) for ln in lanes)
        for right, left in zip(lanes[:-1], lanes[1:]):
            assert right.left_type == left.right_type == BoundaryType.BROKEN
            assert right.left_neighbor == left.lane_id and left.right_neighbor == right.lane_id
    assert lm.lane(west[0]).centerline[0, 0] == pytest.approx(200.0)  # westbound runs against the road
    with pytest.raises(ValueError, match="direction = 0"):
        town.road_lanes(0, 0)


def test_intersection_town_lookups_and_geometry():
    town = four_way(1)
    lm = town.lanemap
    node = town.spec.intersections[0]
    assert [town.road_at(0, a) for a in "ENWS"] == [0, 1, 2, 3]
    for arm in "ENWS":
        (app,) = town.approach(0, arm)
        assert lm.lane(app).length >= 120.0
        end = lm.lane(app).centerline[-1]
        assert math.dist(end, node.centre) == pytest.approx(math.hypot(node.half_size, 1.75))
        cw = lm.crosswalks[town.crosswalk_id(0, arm)]
        mid = np.mean([cw.p0, cw.p1], axis=0)
        assert math.dist(mid, node.centre) < node.half_size  # between the stop line and the box
        (left,) = town.connectors(0, arm, "ENWS"["ENWS".index(arm) - 1])
        assert left >= CONNECTOR_BASE and lm.lane(left).intersection_id == 0
    box = Path(lm.junctions[0])
    assert box.contains_point((0.0, 0.0)) and not box.contains_point((node.half_size, node.half_size))
    assert len(lm.curbs) == 4  # the four box corners are solid edges
    assert build_map(town.spec).lanes[0].centerline.tobytes() == lm.lanes[0].centerline.tobytes()  # pure


# ---------------------------------------------------------------------------------------------- generator
def _reachable(lm, start):
    seen, todo = set(), [start]
    while todo:
        lid = todo.pop()
        if lid in seen:
            continue
        seen.add(lid)
        todo += [n for n, _ in lm.lane_options(lid)]
    return seen


@pytest.mark.parametrize("seed", SEEDS)
def test_generator_is_reproducible_and_valid(seed):
    a, b = generate_town(seed), generate_town(seed)
    assert a.spec == b.spec and a.name == f"town_{seed}"
    assert [ln.lane_id for ln in a.lanemap.lanes] == [ln.lane_id for ln in b.lanemap.lanes]
    for la, lb in zip(a.lanemap.lanes, b.lanemap.lanes):
        assert la.centerline.tobytes() == lb.centerline.tobytes() and la.successors == lb.successors
    spec, lm = a.spec, a.lanemap
    assert find_overlap(spec) is None
    arms = [len(n.arms) for n in spec.intersections]
    assert 4 in arms and 3 in arms and all(n.signalised for n in spec.intersections)
    assert all(1 <= r.lanes_forward <= 3 and 1 <= r.lanes_backward <= 3 for r in spec.roads)
    assert any(s.radius > 0 for r in spec.roads for s in r.segments)  # curved roads
    # Dead ends only at the map border: outside the hull of the intersection centres.
    hull = Path(np.array([n.centre for n in spec.intersections])[np.argsort(
        [math.atan2(n.centre[1] - np.mean([m.centre[1] for m in spec.intersections]),
                    n.centre[0] - np.mean([m.centre[0] for m in spec.intersections])) for n in spec.intersections])])
    for ln in lm.lanes:
        if not ln.successors:
            road = a.road(ln.road_id)
            assert road.end_node is None or road.start_node is None
            assert not hull.contains_point(ln.centerline[-1])
    # Connected: every lane is reached from a ring lane or from a border entry, and every lane can get back
    # to the ring lane unless it heads out along a dead-end stub (or is the connector into one).
    ring = a.road_lanes(0, 1)[0]
    entries = [ln.lane_id for ln in lm.lanes if not lm.predecessors(ln.lane_id)]
    reached = set().union(_reachable(lm, ring), *(_reachable(lm, e) for e in entries))
    assert reached == {ln.lane_id for ln in lm.lanes}
    outbound = {ln.lane_id for ln in lm.lanes if not ln.successors}
    outbound |= {ln.lane_id for ln in lm.lanes if ln.intersection_id >= 0 and ln.successors[0] in outbound}
    stuck = {ln.lane_id for ln in lm.lanes if ring not in _reachable(lm, ln.lane_id)}
    assert stuck <= outbound
    policies = {p for ln in lm.lanes for p in ln.successor_policies}
    assert policies == {Policy.FORWARD, Policy.TURN_LEFT, Policy.TURN_RIGHT}
    assert len(lm.lights) == sum(len(n.arms) for n in spec.intersections)


def test_generator_parameters_and_bad_input():
    town = generate_town(5, n_blocks=(3, 2), block_size=130.0, jitter=8.0, p_stub=0.0)
    assert len(town.spec.intersections) == 4 * 3 - 4
    assert all(r.end_node is not None and r.start_node is not None for r in town.spec.roads)
    assert generate_town(1).spec != generate_town(2).spec
    with pytest.raises(ValueError, match=r"n_blocks = \(1, 1\)"):
        generate_town(0, n_blocks=(1, 1))
    with pytest.raises(ValueError, match="jitter = 50"):
        generate_town(0, jitter=50)


# ---------------------------------------------------------------------------------------------- presets
def test_preset_maps_are_stable_and_as_documented():
    curved = curved_road_town()
    radii = [s.radius for s in curved.spec.roads[0].segments if s.radius]
    assert radii and all(40.0 <= r <= 80.0 for r in radii)
    assert {math.copysign(1, s.angle) for s in curved.spec.roads[0].segments if s.radius} == {-1.0, 1.0}
    assert len(curved.road_lanes(0, 1)) == len(curved.road_lanes(0, -1)) == 1
    multi = multilane_town()
    assert len(multi.road_lanes(0, 1)) == 3 and multi.spec.roads[0].length > 700
    assert all(s.radius >= 300 for s in multi.spec.roads[0].segments if s.radius)
    cross = crossing_town()
    (cw,) = cross.road_crosswalks(0)
    assert cross.lanemap.crosswalks[cw].p0[0] == pytest.approx(150.0)
    for lanes in (1, 2, 3):
        town = intersection_town(lanes)
        assert all(len(town.approach(0, a)) == lanes for a in "ENWS")
        assert all(town.lanemap.lane(town.approach(0, a)[0]).length >= 120 for a in "ENWS")
        assert len(town.lanemap.lights) == 4
    for make in (curved_road_town, multilane_town, crossing_town):
        assert make().spec == make().spec


def test_rotated_t_junction_connects_and_with_lights_keeps_every_field():
    node = IntersectionSpec(0, (10.0, -5.0), ("N", "W", "S"), yaw=0.3, half_size=12.0)
    roads = tuple(RoadSpec(k, node.mouth(a), (Segment.straight(80.0), Segment.arc(60.0, 0.4)), 2, 1, start_node=0)
                  for k, a in enumerate(node.arms))
    town = build_town(TownSpec(roads, (node,), "rotated_t"))
    lm = town.lanemap
    for ln in lm.lanes:
        for s in ln.successors:
            assert np.linalg.norm(ln.centerline[-1] - lm.lane(s).centerline[0]) < 1e-9
    (stem_right,) = town.approach(0, "W")  # one backward lane approaches on each arm
    assert set(lm.lane(stem_right).successor_policies) == {Policy.TURN_LEFT, Policy.TURN_RIGHT}
    assert len(lm.curbs) == 3  # two corners and the closed east side
    copy = lm.with_lights(lm.lights[::-1])
    assert copy.curbs is not lm.curbs and len(copy.curbs) == 3 and copy.junctions[0].shape == lm.junctions[0].shape
    np.testing.assert_array_equal(copy.boundary_sdf(np.array([[10.0, -5.0]]))[0], lm.boundary_sdf(np.array([[10.0, -5.0]]))[0])
