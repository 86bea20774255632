"""Features: current-frame invariance, shapes for T_obs 40 and 20, NaN rejection, map context on a small map."""

import numpy as np
import pytest

from predictor.features import N_CONTEXT, N_KIN, map_context, to_local, to_world, window_features
from sim.lanemap import Lane, LaneMap, StopLine
from sim.types import BoundaryType, Policy


def _curvy_history(n: int = 40, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    yaw = 0.3 + np.cumsum(rng.normal(0.0, 0.03, n))
    v = 8.0 + np.cumsum(rng.normal(0.0, 0.1, n))
    x = np.cumsum(v * np.cos(yaw) * 0.1)
    y = np.cumsum(v * np.sin(yaw) * 0.1)
    return np.stack([x, y, yaw, v], axis=1)


def _rigid(h: np.ndarray, angle: float, shift: tuple[float, float]) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    xy = h[:, :2] @ np.array([[c, s], [-s, c]]) + np.asarray(shift)
    return np.column_stack([xy, h[:, 2] + angle, h[:, 3]])


@pytest.mark.parametrize("angle, shift", [(0.0, (0.0, 0.0)), (2.5, (-300.0, 40.0)), (-3.1, (1e3, -7.0)), (np.pi, (5, 5))])
def test_features_invariant_to_rigid_motion(angle, shift):
    h = _curvy_history()
    base = window_features(h)
    moved = window_features(_rigid(h, angle, shift))
    np.testing.assert_allclose(moved, base, atol=2e-4)


def test_feature_columns_in_current_frame():
    t = np.arange(40) * 0.1
    yaw = np.full(40, 1.0)
    h = np.column_stack([3 + 10 * t * np.cos(1.0), -2 + 10 * t * np.sin(1.0), yaw, np.full(40, 10.0)])
    f = window_features(h)
    assert f.shape == (40, N_KIN) and f.dtype == np.float32
    np.testing.assert_allclose(f[-1, :2], 0.0, atol=1e-6)  # latest position is the origin
    np.testing.assert_allclose(f[:, 0], 10 * (t - t[-1]), atol=1e-4)  # behind the car along -x
    np.testing.assert_allclose(f[:, 1], 0.0, atol=1e-4)
    np.testing.assert_allclose(f[:, 2:4], [[1.0, 0.0]] * 40, atol=1e-6)
    np.testing.assert_allclose(f[:, 4:], [[10.0, 0.0, 0.0]] * 40, atol=1e-4)


def test_yaw_rate_wraps_across_pi():
    yaw = np.pi - 0.05 + 0.02 * np.arange(20)  # crosses +pi
    yaw = (yaw + np.pi) % (2 * np.pi) - np.pi
    h = np.column_stack([np.zeros(20), np.zeros(20), yaw, np.ones(20)])
    np.testing.assert_allclose(window_features(h)[:, 5], 0.2, atol=1e-4)


def test_short_history_and_context_columns():
    h = _curvy_history(20)
    assert window_features(h).shape == (20, N_KIN)
    f = window_features(h, np.arange(N_CONTEXT, dtype=float))
    assert f.shape == (20, N_KIN + N_CONTEXT)
    np.testing.assert_array_equal(f[:, N_KIN:], np.tile(np.arange(N_CONTEXT), (20, 1)))


@pytest.mark.parametrize("bad", ["nan", "inf", "shape", "short"])
def test_bad_history_rejected(bad):
    h = _curvy_history(20)
    if bad == "nan":
        h[3, 2] = np.nan
    elif bad == "inf":
        h[0, 0] = np.inf
    elif bad == "shape":
        h = h[:, :3]
    else:
        h = h[:1]
    with pytest.raises(ValueError, match="history"):
        window_features(h)


def test_to_local_and_back():
    pose = np.array([4.0, -1.0, 2.2])
    pts = np.random.default_rng(1).normal(size=(10, 2)) * 20
    np.testing.assert_allclose(to_world(to_local(pts, pose), pose), pts, atol=1e-9)


def _small_map() -> LaneMap:
    xs = np.linspace(0, 50, 11)
    def straight(y0):
        return np.column_stack([xs, np.full_like(xs, y0)])
    arc = np.linspace(0, np.pi / 2, 10)
    turn_c = np.column_stack([50 + 10 * np.sin(arc), 10 - 10 * np.cos(arc)])
    lanes = [
        Lane(0, straight(0), straight(1.75), straight(-1.75), left_type=BoundaryType.BROKEN,
             successors=(2, 3), successor_policies=(Policy.FORWARD, Policy.TURN_LEFT), left_neighbor=1),
        Lane(1, straight(3.5), straight(5.25), straight(1.75), right_type=BoundaryType.BROKEN, right_neighbor=0),
        Lane(2, np.array([[50, 0], [70, 0]]), np.array([[50, 1.75], [70, 1.75]]),
             np.array([[50, -1.75], [70, -1.75]]), intersection_id=0),
        Lane(3, turn_c, turn_c + [[-1.75, 0]] * 10, turn_c + [[1.75, 0]] * 10, intersection_id=0),
    ]
    return LaneMap(lanes, stop_lines=[StopLine(0, 0, 50.0, (50, -1.75), (50, 1.75))], name="small")


def test_map_context_on_small_map():
    m = _small_map()
    c0 = map_context(m, 10.0, 0.3, 0.05)
    np.testing.assert_allclose(c0[0], 40.0 / 60.0, atol=1e-6)  # stop line 40 m ahead
    np.testing.assert_array_equal(c0[1:6], [0, 1, 0, 1, 0])  # not in junction, LC left, turn left
    np.testing.assert_allclose(c0[6:], [0.3, 0.05], atol=1e-6)
    c1 = map_context(m, 10.0, 3.5, 0.0)
    np.testing.assert_array_equal(c1[:6], [1, 0, 0, 1, 0, 0])  # no stop line ahead, only LC right
    c2 = map_context(m, 60.0, 0.0, 0.0)
    np.testing.assert_array_equal(c2[:2], [0, 1])  # inside the intersection
    assert map_context(m, 10, 0, 0).shape == (N_CONTEXT,)


def test_batched_features_equal_single_windows_and_name_the_bad_item():
    hs = np.stack([_curvy_history(30, seed=k) for k in range(4)])
    ctx = np.arange(4 * N_CONTEXT, dtype=float).reshape(4, N_CONTEXT)
    batch = window_features(hs, ctx)
    assert batch.shape == (4, 30, N_KIN + N_CONTEXT)
    for k in range(4):
        np.testing.assert_array_equal(batch[k], window_features(hs[k], ctx[k]))
    hs[2, 5, 1] = np.nan
    with pytest.raises(ValueError, match="batch item 2"):
        window_features(hs)


@pytest.mark.parametrize("scenario", ["lane_change", "intersection_construction"])
def test_map_context_flags_agree_with_the_lane_map(scenario):
    from predictor.features import map_contexts
    from sim.scenario import scenario_map

    m = scenario_map({"scenario": scenario, "seed": 0})
    rng = np.random.default_rng(0)
    poses = []
    for ln in m.lanes:
        for s in rng.uniform(0, ln.length, 4):
            xy = m.frenet_to_xy(ln.lane_id, np.array([s]), np.array([0.0]))[0]
            poses.append([*xy, m.lane_heading(ln.lane_id, np.array([s]))[0]])
    ctx = map_contexts(m, np.array(poses))
    order = (Policy.LANE_CHANGE_LEFT, Policy.LANE_CHANGE_RIGHT, Policy.TURN_LEFT, Policy.TURN_RIGHT)
    for p, c in zip(poses, ctx):
        feas = set(m.feasible_policies(*p))
        np.testing.assert_array_equal(c[2:6], [float(q in feas) for q in order])
        assert 0.0 <= c[0] <= 1.0 and c[1] in (0.0, 1.0)
    assert ctx[:, 2:6].max(axis=0).sum() >= 2  # the map offers some lane change and some turn
