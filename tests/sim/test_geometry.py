"""sim.geometry by invariants: angle range, arc lengths, resampling, segment queries, footprints, polygons."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from sim.geometry import (
    PolygonSet,
    SegmentIndex,
    arc_length,
    box_corners,
    convex_hull,
    convex_polygon_sdf,
    drop_duplicates,
    heading_gap,
    points_in_polygon,
    polyline_headings,
    resample,
    resample_count,
    segment_of,
    segments_cross,
    vehicle_corners,
    wrap_angle,
)

angles = st.floats(-50.0, 50.0, allow_nan=False)
coords = st.floats(-100.0, 100.0, allow_nan=False, allow_infinity=False)


def polylines(min_size=2, max_size=12):
    """Polylines (K, 2) with pieces of 0.5 m or more."""
    steps = hnp.arrays(float, st.tuples(st.integers(min_size - 1, max_size - 1), st.just(2)),
                       elements=st.floats(-10.0, 10.0, allow_nan=False))
    start = st.tuples(coords, coords)

    def build(args):
        (x, y), d = args
        d = d[np.linalg.norm(d, axis=1) >= 0.5]
        if not len(d):
            d = np.array([[1.0, 0.0]])
        return np.concatenate([[[x, y]], [x, y] + np.cumsum(d, axis=0)])

    return st.tuples(start, steps).map(build)


# ------------------------------------------------------------------------------------------------ angles
@given(angles)
def test_wrap_angle_range_and_equivalence(a):
    w = wrap_angle(a)
    assert isinstance(w, float)
    assert -math.pi < w <= math.pi
    assert math.cos(w) == pytest.approx(math.cos(a), abs=1e-9) and math.sin(w) == pytest.approx(math.sin(a), abs=1e-9)
    arr = wrap_angle(np.array([a, -a]))
    assert arr.shape == (2,) and np.all(arr > -math.pi) and np.all(arr <= math.pi)
    assert arr[0] == pytest.approx(w, abs=1e-12) or abs(abs(w) - math.pi) < 1e-12


def test_wrap_angle_ends():
    assert wrap_angle(math.pi) == math.pi and wrap_angle(-math.pi) == math.pi
    assert wrap_angle(np.array([-math.pi]))[0] == math.pi
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)


@given(angles, angles)
def test_heading_gap_is_the_absolute_wrapped_difference(a, b):
    g = float(heading_gap(a, b))
    assert 0.0 <= g <= math.pi + 1e-12
    assert g == pytest.approx(abs(wrap_angle(a - b)), abs=1e-9) or abs(g - math.pi) < 1e-9
    assert g == pytest.approx(float(heading_gap(b, a)), abs=1e-9) or abs(g - math.pi) < 1e-9


# --------------------------------------------------------------------------------------------- polylines
@given(polylines())
def test_arc_length_is_monotone_and_sums_the_pieces(poly):
    s = arc_length(poly)
    assert s[0] == 0.0 and np.all(np.diff(s) >= 0)
    assert s[-1] == pytest.approx(float(np.sum(np.hypot(*np.diff(poly, axis=0).T))))


@given(polylines(), st.floats(0.2, 5.0))
def test_resample_keeps_ends_length_bound_and_spacing(poly, step):
    out = resample(poly, step)
    total = arc_length(poly)[-1]
    np.testing.assert_allclose(out[[0, -1]], poly[[0, -1]], atol=1e-9)
    assert len(out) >= 2 and arc_length(out)[-1] <= total + 1e-9
    assert total / (len(out) - 1) <= step + 1e-9  # evenly spaced in arc length, at most `step`
    on = resample_count(poly, 7)
    assert on.shape == (7, 2)


def test_resample_of_a_straight_line_is_exact():
    out = resample(np.array([[0.0, 0.0], [10.0, 0.0]]), 1.0)
    np.testing.assert_allclose(out[:, 0], np.arange(11.0))
    np.testing.assert_array_equal(out[:, 1], 0.0)


def test_drop_duplicates_and_headings():
    poly = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    clean = drop_duplicates(poly)
    assert len(clean) == 3
    np.testing.assert_allclose(polyline_headings(clean), [0.0, math.pi / 4, math.pi / 2])


@given(polylines(), st.floats(-5.0, 200.0))
def test_segment_of_brackets_the_arc_length(poly, s):
    cum = arc_length(poly)
    k = int(segment_of(cum, s))
    assert 0 <= k <= len(poly) - 2
    if cum[0] <= s < cum[-1]:
        assert cum[k] <= s <= cum[k + 1]


# -------------------------------------------------------------------------------------------- segments
def _brute(index: SegmentIndex, pts: np.ndarray, headings):
    idx = np.arange(len(index))
    t, lat, dist, score = index.kernel(pts, idx, headings)
    return np.argmin(score, axis=1), score.min(axis=1)


@settings(max_examples=40, deadline=None)
@given(st.lists(polylines(), min_size=1, max_size=4),
       hnp.arrays(float, (20, 2), elements=st.floats(-150.0, 150.0)),
       hnp.arrays(float, 20, elements=st.floats(-4.0, 4.0)))
def test_segment_queries_equal_a_brute_force_scan(polys, pts, headings):
    index = SegmentIndex(polys, chunk=3)
    for hd in (None, headings):
        seg, t, d, score = index.nearest(pts, hd)
        want_seg, want_score = _brute(index, pts, hd)
        np.testing.assert_array_equal(seg, want_seg)
        np.testing.assert_array_equal(score, want_score)
        assert np.all(t >= 0) and np.all(t <= index.length[seg] + 1e-12)
    np.testing.assert_array_equal(index.min_distance(pts), _brute(index, pts, None)[1])
    seg, dist, best, closest = index.local_nearest(pts[:, 0], pts[:, 1], headings, cell=6.0)
    want_seg, want_score = _brute(index, pts, headings)
    sure = best <= 6.0
    np.testing.assert_array_equal(seg[sure], want_seg[sure])  # a low score found locally is the global best
    assert np.all(closest[seg >= 0] <= dist[seg >= 0])


def test_nearest_point_on_a_segment_and_lateral_sign():
    index = SegmentIndex([np.array([[0.0, 0.0], [10.0, 0.0]])])
    seg, t, d, score = index.nearest(np.array([[3.0, 2.0], [4.0, -1.0], [12.0, 1.0]]))
    np.testing.assert_allclose(t, [3.0, 4.0, 10.0])
    np.testing.assert_allclose(d, [2.0, -1.0, math.sqrt(5.0)])  # left positive; beyond the end: to the end point
    _, _, _, against = index.nearest(np.array([[3.0, 0.0]]), np.array([math.pi]))
    assert against[0] > 1e3  # pointing against the segment is penalised


# -------------------------------------------------------------------------------------------- footprints
@given(coords, coords, angles, st.floats(0.1, 5.0), st.floats(0.1, 3.0))
def test_box_corners_are_a_ccw_rectangle_about_the_centre(x, y, yaw, hl, hw):
    c = box_corners(x, y, yaw, hl, hw)
    np.testing.assert_allclose(c.mean(axis=0), [x, y], atol=1e-9)
    poly = shapely.Polygon(c)
    assert poly.exterior.is_ccw
    assert poly.area == pytest.approx(4 * hl * hw, rel=1e-9)
    front = 0.5 * (c[0] + c[3])
    assert math.atan2(front[1] - y, front[0] - x) == pytest.approx(wrap_angle(yaw), abs=1e-6) or hl < 1e-3


def test_vehicle_corners_from_the_rear_axle():
    c = vehicle_corners(0.0, 0.0, 0.0, 4.5, 1.8, 0.9)
    np.testing.assert_allclose(c.min(axis=0), [-0.9, -0.9])
    np.testing.assert_allclose(c.max(axis=0), [3.6, 0.9])


# ---------------------------------------------------------------------------------------------- polygons
@settings(deadline=None)
@given(hnp.arrays(float, st.tuples(st.integers(3, 30), st.just(2)), elements=st.floats(-50.0, 50.0, width=32)))
def test_convex_hull_contains_every_point_and_is_ccw(pts):
    if np.linalg.matrix_rank(pts - pts[0]) < 2:
        return  # collinear: no area
    hull = convex_hull(pts)
    poly = shapely.Polygon(hull)
    assert poly.is_valid and poly.exterior.is_ccw
    assert poly.area == pytest.approx(shapely.MultiPoint(pts).convex_hull.area, rel=1e-9)
    assert tuple(hull[0]) == min(map(tuple, hull))  # starts at the lowest (x, y)
    inside = points_in_polygon(hull, pts)
    assert np.all(inside | (shapely.distance(poly, shapely.points(pts)) < 1e-9))  # Qhull's precision


def test_convex_hull_drops_duplicates_and_collinear_points():
    pts = np.array([[0, 0], [2, 0], [1, 0], [2, 2], [0, 2], [0, 2], [1, 1]], float)
    np.testing.assert_array_equal(convex_hull(pts), [[0, 0], [2, 0], [2, 2], [0, 2]])


def test_polygon_set_inside_any():
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    sets = PolygonSet([square, square + [3.0, 0.0]])
    pts = np.array([[0.5, 0.5], [3.5, 0.5], [2.0, 0.5], [1.0, 0.5], [-0.1, 0.0]])
    np.testing.assert_array_equal(sets.contains_any(pts), [True, True, False, True, False])  # edges count
    np.testing.assert_array_equal(sets.overlapping([2.5, 0.0], [3.1, 0.1]), [1])


@settings(deadline=None)
@given(hnp.arrays(float, (30, 2), elements=st.floats(-6.0, 6.0)), angles)
def test_convex_polygon_sdf_matches_shapely(pts, yaw):
    box = box_corners(0.0, 0.0, yaw, 2.0, 1.0)
    sdf = convex_polygon_sdf(pts, [box])
    poly = shapely.Polygon(box)
    dist = shapely.distance(poly.exterior, shapely.points(pts))
    inside = shapely.contains_xy(poly, pts[:, 0], pts[:, 1])
    np.testing.assert_allclose(np.abs(sdf), dist, atol=1e-9)
    assert np.all(sdf[inside] <= 0) and np.all(sdf[~inside] >= -1e-9)
    assert np.all(convex_polygon_sdf(pts, [], far=50.0) == 50.0)


@settings(deadline=None)
@given(hnp.arrays(float, (6, 2, 2), elements=st.floats(-10.0, 10.0, width=16)))
def test_segments_cross_matches_shapely(segs):
    p, q = segs[:3], segs[3:]
    got = segments_cross(p[:, 0], p[:, 1], q[:, 0], q[:, 1])
    for i in range(3):
        for j in range(3):
            a, b = shapely.LineString(p[i]), shapely.LineString(q[j])
            if a.length == 0 or b.length == 0:
                continue
            assert got[i, j] == (shapely.crosses(a, b) and not a.touches(b)), (p[i], q[j])
