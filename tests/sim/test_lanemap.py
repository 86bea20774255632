"""LaneMap queries on town maps: Frenet round trips, bi-SDF, lane graph policies, references, rasters."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.geometry import arc_length
from sim.town import generate_town
from sim.types import BoundaryType, LightPhase, Policy
from tests.factories import arc_road, four_way, straight_road, t_junction

STRAIGHT = straight_road(2, 200.0)
ARC = arc_road(60.0, math.pi / 2, 1)
CROSS = four_way(2)
TOWN = generate_town(3)


def _wrap(a):
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


# ---------------------------------------------------------------------------------------------- Frenet
@settings(max_examples=60, deadline=None)
@given(st.integers(0, 3), st.floats(1.0, 199.0), st.floats(-1.6, 1.6))
def test_frenet_round_trip_straight(k, s, d):
    lm = STRAIGHT.lanemap
    lane_id = (STRAIGHT.road_lanes(0, 1) + STRAIGHT.road_lanes(0, -1))[k]
    xy = lm.frenet_to_xy(lane_id, np.array([s]), np.array([d]))
    heading = lm.lane_heading(lane_id, np.array([s]))
    lid, s2, d2 = lm.project(xy, heading)
    assert lid[0] == lane_id
    assert s2[0] == pytest.approx(s, abs=1e-9)
    assert d2[0] == pytest.approx(d, abs=1e-9)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 1), st.floats(1.0, 90.0), st.floats(-1.6, 1.6))
def test_frenet_round_trip_arc(k, s, d):
    lm = ARC.lanemap
    lane_id = (ARC.road_lanes(0, 1) + ARC.road_lanes(0, -1))[k]
    xy = lm.frenet_to_xy(lane_id, np.array([s]), np.array([d]))
    lid, s2, d2 = lm.project(xy, lm.lane_heading(lane_id, np.array([s])))
    assert lid[0] == lane_id
    # Polyline vertices every ~1 m on R 60 m: the foot may jump to the next piece by < d * 1/60 m.
    assert s2[0] == pytest.approx(s, abs=0.05)
    assert d2[0] == pytest.approx(d, abs=0.01)


def test_arc_lane_is_the_exact_circle():
    lm = ARC.lanemap
    fwd, bwd = lm.lane(ARC.road_lanes(0, 1)[0]), lm.lane(ARC.road_lanes(0, -1)[0])
    for lane, r in ((fwd, 60.0 + 1.75), (bwd, 60.0 - 1.75)):
        rho = np.hypot(lane.centerline[:, 0], lane.centerline[:, 1] - 60.0)
        np.testing.assert_allclose(rho, r, atol=1e-9)
    assert fwd.length == pytest.approx(61.75 * math.pi / 2, rel=1e-4)


def test_prefiltered_queries_equal_a_full_scan():
    lm = TOWN.lanemap
    rng = np.random.default_rng(0)
    lo, hi = lm.bounds_min - 30, lm.bounds_max + 30
    pts = rng.uniform(lo, hi, size=(300, 2))
    hd = rng.uniform(-math.pi, math.pi, 300)
    for headings in (None, hd):
        fast = lm._centre.nearest(pts, headings)
        full = lm._centre.nearest(pts, headings, radius=np.inf)
        for a, b in zip(fast, full):
            np.testing.assert_array_equal(a, b)
    for index in lm._bounds.values():
        np.testing.assert_array_equal(index.min_distance(pts), index.min_distance(pts, radius=np.inf))


def test_project_respects_heading_and_locate():
    lm = STRAIGHT.lanemap
    east, west = STRAIGHT.road_lanes(0, 1), STRAIGHT.road_lanes(0, -1)
    # On the centre line, heading decides the side.
    assert lm.locate(50.0, 0.0, 0.0) in east
    assert lm.locate(50.0, 0.0, math.pi) in west
    assert lm.locate(50.0, -5.25, 0.0) == east[0]  # rightmost eastbound lane centre
    assert lm.locate(50.0, -40.0, 0.0) == -1


def test_locate_many_agrees_with_locate():
    lm = TOWN.lanemap
    rng = np.random.default_rng(0)
    lo, hi = lm.bounds_min - 10.0, lm.bounds_max + 10.0
    poses = []
    for k in rng.choice(len(lm.lanes), 300):  # near lanes (on-road cars) plus uniform points (mostly off-road)
        c = lm.lanes[k].centerline
        j = rng.integers(len(c) - 1)
        yaw = math.atan2(*(c[j + 1] - c[j])[::-1]) + rng.normal(0, 0.3)
        poses.append((*(c[j] + rng.normal(0, 1.5, 2)), yaw))
    poses += [(*rng.uniform(lo, hi), rng.uniform(-math.pi, math.pi)) for _ in range(200)]
    xs, ys, yaws = (np.array(v) for v in zip(*poses))
    want = [lm.locate(x, y, yaw) for x, y, yaw in poses]
    assert lm.locate_many(xs, ys, yaws) == want
    assert lm.locate_many(xs[:1], ys[:1], yaws[:1] + 2 * math.pi) == want[:1]  # any heading range
    assert lm.locate_many(xs, ys, yaws, max_offset=8.0) == [lm.locate(x, y, yaw, 8.0) for x, y, yaw in poses]
    assert sum(w >= 0 for w in want) > 250


def test_derived_data_is_built_once_per_map():
    lm = STRAIGHT.lanemap
    calls = []

    def build(m):
        calls.append(m)
        return len(m.lanes)

    assert lm.derived(("test", 1), build) == lm.derived(("test", 1), build) == len(lm.lanes)
    assert calls == [lm]
    copy = lm.with_lights(lm.lights)
    assert copy.derived(("test", 1), build) == len(lm.lanes) and calls == [lm, copy]  # a copy starts empty
    sent = pickle.loads(pickle.dumps(lm))  # a worker process gets the map without its derived data
    assert sent._derived == {} and sent.locate(50.0, -1.75, 0.0) == lm.locate(50.0, -1.75, 0.0)
    assert ("test", 1) in lm._derived


# ---------------------------------------------------------------------------------------------- bi-SDF
def test_boundary_sdf_straight_known_values():
    lm = STRAIGHT.lanemap  # edges y = +-7 (solid), centre y = 0 (solid), broken y = +-3.5
    pts = np.array([[100.0, -5.0], [100.0, 1.0], [100.0, -8.0], [100.0, 9.5], [100.0, -3.0]])
    d_solid, d_broken = lm.boundary_sdf(pts)
    np.testing.assert_allclose(d_solid, [2.0, 1.0, -1.0, -2.5, 3.0], atol=1e-9)
    np.testing.assert_allclose(d_broken, [1.5, 2.5, -4.5, -6.0, 0.5], atol=1e-9)


def test_boundary_sdf_arc_known_values():
    lm = ARC.lanemap  # solid circles of radius 56.5, 60 and 63.5 about (0, 60); no broken line
    rng = np.random.default_rng(1)
    phi = rng.uniform(-math.pi / 2 + 0.05, -0.05, 200)  # inside the quarter arc
    rho = rng.uniform(50.0, 70.0, 200)
    pts = np.stack([rho * np.cos(phi), 60.0 + rho * np.sin(phi)], axis=1)
    off = np.abs(rho - 60.0)
    want = np.where(off < 3.5, np.minimum(off, 3.5 - off), -(off - 3.5))
    d_solid, d_broken = lm.boundary_sdf(pts)
    np.testing.assert_allclose(d_solid, want, atol=0.01)
    assert np.all(np.isinf(d_broken)) and np.all(np.sign(d_broken) == np.sign(want))


def test_static_sdf_raster_matches_exact_within_a_cell():
    lm = CROSS.lanemap
    origin, res, d_solid, d_broken = lm.static_sdf_raster(0.5, 10.0)
    assert lm.static_sdf_raster(0.5, 10.0)[2] is d_solid  # cached
    rng = np.random.default_rng(2)
    rows = rng.integers(0, d_solid.shape[0], 4000)
    cols = rng.integers(0, d_solid.shape[1], 4000)
    pts = np.stack([origin[0] + cols * res, origin[1] + rows * res], axis=1)  # row = y, col = x
    es, eb = lm.boundary_sdf(pts)
    inside = [lm.inside_drivable(pts + off) for off in ([0, 0], [res, 0], [-res, 0], [0, res], [0, -res])]
    clear = np.all([v == inside[0] for v in inside], axis=0)  # more than a cell from the drivable edge
    assert clear.mean() > 0.9
    for grid, exact in ((d_solid, es), (d_broken, eb)):
        got = grid[rows, cols]
        assert np.max(np.abs(np.abs(got) - np.abs(exact))) <= res
        off_line = clear & (np.abs(exact) > res)  # cells on a drawn line read 0
        np.testing.assert_array_equal(np.sign(got[off_line]), np.sign(exact[off_line]))


def test_drivable_raster_covers_the_junction_box():
    lm = CROSS.lanemap
    half = CROSS.spec.intersections[0].half_size
    mask = lm.drivable_raster((-30.0, -30.0), (121, 121), 0.5)  # cell (60, 60) is the origin
    assert mask[60, 60] and mask[60, 60 + int(2 * (half - 1))]
    assert not mask[60 + 2 * 20, 60 + 2 * 20]  # a corner lot, off every road
    assert not mask[0, 0]


# -------------------------------------------------------------------------------------- lane graph, lights
@pytest.mark.parametrize("arm,left,straight,right", [("S", "W", "N", "E"), ("E", "S", "W", "N"), ("N", "E", "S", "W")])
def test_intersection_successors_carry_the_right_policies(arm, left, straight, right):
    lm = CROSS.lanemap
    app = CROSS.approach(0, arm)
    assert len(app) == 2
    want = {Policy.TURN_LEFT: left, Policy.FORWARD: straight, Policy.TURN_RIGHT: right}
    seen = {lid: set() for lid in app}
    for lid in app:
        lane = lm.lane(lid)
        for cid, pol in zip(lane.successors, lane.successor_policies):
            seen[lid].add(pol)
            conn = lm.lane(cid)
            assert conn.intersection_id == 0 and conn.left_type == conn.right_type == BoundaryType.NONE
            assert conn.successors[0] in CROSS.exit(0, want[pol])
            turn = _wrap(lm.lane_heading(conn.successors[0], np.array([0.0]))[0] - lm.lane_heading(lid, np.array([lane.length]))[0])
            assert turn == pytest.approx({Policy.TURN_LEFT: math.pi / 2, Policy.FORWARD: 0.0, Policy.TURN_RIGHT: -math.pi / 2}[pol], abs=0.02)
    assert seen[app[0]] == {Policy.FORWARD, Policy.TURN_RIGHT}  # rightmost lane
    assert seen[app[1]] == {Policy.FORWARD, Policy.TURN_LEFT}  # leftmost lane


def test_t_junction_stem_turns_both_ways():
    town = t_junction(1)
    lane = town.lanemap.lane(town.approach(0, "S")[0])
    assert set(lane.successor_policies) == {Policy.TURN_LEFT, Policy.TURN_RIGHT}
    pol = dict(zip(lane.successor_policies, lane.successors))
    assert town.lanemap.lane(pol[Policy.TURN_LEFT]).successors[0] in town.exit(0, "W")
    assert town.lanemap.lane(pol[Policy.TURN_RIGHT]).successors[0] in town.exit(0, "E")


def test_stop_lines_and_alternating_lights():
    lm = CROSS.lanemap
    for arm in ("E", "N", "W", "S"):
        for lid in CROSS.approach(0, arm):
            (sl,) = lm.stop_lines_on(lid)
            assert sl.s == pytest.approx(lm.lane(lid).length) and sl.light_id == CROSS.light_id(0, arm)
            found = lm.next_stop_line(lid, 100.0)
            assert found is not None and found[0] is sl and found[1] == pytest.approx(sl.s - 100.0)
    ew = [lm.light(CROSS.light_id(0, a)) for a in ("E", "W")]
    ns = [lm.light(CROSS.light_id(0, a)) for a in ("N", "S")]
    phases = set()
    for step in range(0, 700):
        pe = {lt.phase(step) for lt in ew}
        pn = {lt.phase(step) for lt in ns}
        assert len(pe) == len(pn) == 1
        assert not (LightPhase.RED not in pe and LightPhase.RED not in pn)  # never both directions moving
        phases |= pe | pn
    assert phases == set(LightPhase)
    # the pole stands right of the approaching driver: arm E approaches travel west, right is north
    assert lm.light(CROSS.light_id(0, "E")).position[1] > 7.0


# ---------------------------------------------------------------------------------------------- references
def _pose_on(lm, lane_id, s):
    x, y = lm.frenet_to_xy(lane_id, np.array([s]), np.array([0.0]))[0]
    return float(x), float(y), float(lm.lane_heading(lane_id, np.array([s]))[0])


def test_reference_lines_of_each_policy_from_an_approach():
    lm = CROSS.lanemap
    right_lane, left_lane = CROSS.approach(0, "S")  # northbound
    s = lm.lane(left_lane).length - 30.0
    pose = _pose_on(lm, left_lane, s)
    feas = set(lm.feasible_policies(*pose))
    assert feas == {Policy.FORWARD, Policy.YIELD, Policy.TURN_LEFT, Policy.LANE_CHANGE_RIGHT}
    assert lm.reference_line(*pose, Policy.TURN_RIGHT, 60.0) is None
    assert lm.reference_line(*pose, Policy.LANE_CHANGE_LEFT, 60.0) is None
    ref = lm.reference_line(*pose, Policy.TURN_LEFT, 80.0)
    assert ref.lane_ids[0] == left_lane and lm.lane(ref.lane_ids[1]).intersection_id == 0
    assert ref.lane_ids[2] in CROSS.exit(0, "W")
    end_lane, _, end_d = lm.project(ref.points[-1:], np.array([math.pi]))
    assert end_lane[0] in CROSS.exit(0, "W") and abs(end_d[0]) < 0.05
    assert ref.points[-1, 0] < -CROSS.spec.intersections[0].half_size  # out on the west road
    assert np.all(np.linalg.norm(np.diff(ref.points, axis=0), axis=1) <= 0.5 + 1e-6)
    for pol in (Policy.FORWARD, Policy.YIELD):
        ref = lm.reference_line(*pose, pol, 80.0)
        assert ref.lane_ids[2] in CROSS.exit(0, "N")
        assert np.ptp(ref.points[:, 0]) < 0.01 and ref.points[-1, 1] > 35.0  # straight north
    pose = _pose_on(lm, left_lane, 60.0)
    ref = lm.reference_line(*pose, Policy.LANE_CHANGE_RIGHT, 40.0)
    lid, _, d = lm.project(ref.points[-1:], np.array([math.pi / 2]))
    assert lid[0] == right_lane and abs(d[0]) < 0.05 and ref.lane_ids[1] == right_lane
    assert ref.points[0] == pytest.approx(np.array(pose[:2]), abs=1e-6)


def test_turns_are_offered_near_the_intersection_and_during_the_turn():
    lm = CROSS.lanemap
    _, left_lane = CROSS.approach(0, "S")
    far = _pose_on(lm, left_lane, 10.0)  # 140 m before the stop line
    assert Policy.TURN_LEFT not in lm.feasible_policies(*far)
    conn = [c for c, p in zip(lm.lane(left_lane).successors, lm.lane(left_lane).successor_policies) if p == Policy.TURN_LEFT][0]
    mid = _pose_on(lm, conn, lm.lane(conn).length / 2)
    assert lm.locate(*mid) == conn
    assert Policy.TURN_LEFT in lm.feasible_policies(*mid)
    ref = lm.reference_line(*mid, Policy.TURN_LEFT, 40.0)
    assert ref.lane_ids[:2] == (conn, lm.lane(conn).successors[0])


def test_generated_town_queries_run():
    lm = TOWN.lanemap
    lane_id = TOWN.road_lanes(0, 1)[0]
    pose = _pose_on(lm, lane_id, 20.0)
    for pol in lm.feasible_policies(*pose):
        ref = lm.reference_line(*pose, pol, 60.0)
        assert ref is not None and np.all(np.isfinite(ref.points)) and len(ref.points) > 10
        assert ref.speed_limit > 0


def test_into_drivable_moves_only_outside_points_and_never_farther_from_an_inside_one():
    lm = CROSS.lanemap
    rng = np.random.default_rng(5)
    lo, hi = lm.bounds_min, lm.bounds_max
    pts = rng.uniform(lo - 5.0, hi + 5.0, size=(400, 2))
    moved = lm.into_drivable(pts)
    inside = lm.inside_drivable(pts)
    assert np.array_equal(moved[inside], pts[inside])  # inside: untouched
    d_out = np.linalg.norm(moved[~inside] - pts[~inside], axis=1)
    edge = np.abs(lm.boundary_sdf(pts[~inside])[0])
    near = edge < 19.0
    assert near.sum() > 50 and lm.inside_drivable(moved[~inside][near]).all()  # outside, within the search: moved in
    np.testing.assert_allclose(d_out[near], edge[near], atol=0.06)  # by the distance to the edge (+ the margin)
    assert np.array_equal(moved[~inside][edge > 21.0], pts[~inside][edge > 21.0])  # far off the map: left alone


# ------------------------------------------------------------------------------------------- lane splits
def _lane(lid, pts, succ=(), **kw):
    """A 3.5 m lane along the polyline `pts` whose successors `succ` are all FORWARD."""
    from sim.lanemap import Lane

    pts = np.asarray(pts, dtype=float)
    d = np.gradient(pts, axis=0)
    n = np.stack([-d[:, 1], d[:, 0]], axis=1) / np.hypot(d[:, 0], d[:, 1])[:, None]
    return Lane(lid, pts, pts + 1.75 * n, pts - 1.75 * n, successors=succ,
                successor_policies=(Policy.FORWARD,) * len(succ), speed_limit=30.0, **kw)


def _fork(exit_first: bool = True):
    """A 3.5 m lane along +x that forks at x = 100 into a lane straight on and one drifting 3.7 m to the right
    over 25 m (as a real map's lane splits at an exit); both successors are FORWARD (under 15 degrees)."""
    from sim.lanemap import LaneMap

    lane = _lane
    xs = np.linspace(0.0, 25.0, 11)
    straight = lane(2, np.stack([100.0 + xs, np.zeros_like(xs)], 1), (4,))
    branch = lane(3, np.stack([100.0 + xs, -3.7 * (xs / 25.0) ** 2], 1), (5,))
    return LaneMap([lane(1, [[0.0, 0.0], [50.0, 0.0], [100.0, 0.0]], (3, 2) if exit_first else (2, 3)),
                    straight, branch, lane(4, [[125.0, 0.0], [300.0, 0.0]]),
                    lane(5, [[125.0, -3.7], [200.0, -3.7 - 20.0]])])


@pytest.mark.parametrize("exit_first", [True, False])
def test_straight_on_at_a_lane_split_is_the_branch_that_keeps_the_direction_whatever_the_file_order(exit_first):
    lm = _fork(exit_first)
    assert lm.forward_successor(1) == 2
    ref = lm.reference_line(60.0, 0.0, 0.0, Policy.FORWARD, 150.0)
    assert ref.lane_ids[:2] == (1, 2)
    assert np.abs(ref.points[:, 1]).max() < 1e-6  # never drifts into the exit
    # A car already on the exit branch follows it.
    on_exit = lm.reference_line(118.0, -2.0, -0.25, Policy.FORWARD, 60.0)
    assert on_exit.lane_ids[0] == 3 and on_exit.points[-1, 1] < -10.0
    # Without a FORWARD successor the first one; none at a dead end.
    assert lm.forward_successor(4) is None and lm.forward_successor(4, straight_only=True) is None


def test_a_lane_that_ends_beside_one_that_goes_on_merges_into_it_and_the_border_of_every_lane_is_still_an_end():
    from predictor.base import PredictContext
    from predictor.baselines import LaneCV
    from sim.lanemap import LaneMap

    broken = BoundaryType.BROKEN
    lm = LaneMap([_lane(1, [[0.0, 0.0], [100.0, 0.0]], left_neighbor=2, left_type=broken),
                  _lane(2, [[0.0, 3.5], [300.0, 3.5]], right_neighbor=1, right_type=broken)])
    ref = lm.reference_line(40.0, 0.0, 0.0, Policy.FORWARD, 150.0, speed=15.0)
    assert ref.lane_ids == (1, 2)
    s = arc_length(ref.points)
    assert s[-1] > 140.0 and ref.points[-1, 1] == pytest.approx(3.5, abs=1e-6)
    assert np.abs(ref.points[s < 5.0, 1]).max() < 1e-6  # still on its own lane, then over before its end at x 100
    assert np.interp(100.0, ref.points[:, 0], ref.points[:, 1]) == pytest.approx(3.5, abs=1e-3)
    assert np.all(np.diff(ref.points[:, 1]) >= -1e-9)  # one way over, no wobble
    # lane_cv (the map-aware constant-velocity baseline) keeps its speed through the merge instead of stopping.
    hist = np.array([[40.0 - 1.5 * (19 - k), 0.0, 0.0, 15.0] for k in range(20)])
    pred = LaneCV().predict(hist, 40, PredictContext(lanemap=lm))
    assert pred.points[-1, 0] == pytest.approx(100.0, abs=1.5) and pred.points[-1, 1] == pytest.approx(3.5, abs=0.05)
    # Where every lane ends (the map's border), the reference ends there.
    assert arc_length(lm.reference_line(250.0, 3.5, 0.0, Policy.FORWARD, 150.0).points)[-1] == pytest.approx(50.0, abs=0.5)


def test_lane_width_is_the_distance_between_the_bounds_on_curves_too():
    from sim.scenario import scenario_town

    assert STRAIGHT.lanemap.lanes[0].width == pytest.approx(3.5, abs=1e-9)
    assert ARC.lanemap.lanes[0].width == pytest.approx(3.5, abs=0.01)
    highway = scenario_town("highway", 5000).lanemap  # 3-6 km lanes with long curves
    assert all(ln.width == pytest.approx(3.5, abs=0.01) for ln in highway.lanes)
