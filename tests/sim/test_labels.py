"""Policy labels on scripted trajectories over small synthetic maps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.labels import T_PRED, LabelParams, debounce_lanes, label_agent
from sim.lanemap import Lane, LaneMap
from sim.types import BoundaryType, Policy

DT = 0.1
W = 3.5


def _lane(lane_id, center, **kw) -> Lane:
    c = np.asarray(center, dtype=float)
    d = np.gradient(c, axis=0)
    nrm = np.stack([-d[:, 1], d[:, 0]], axis=1) / np.linalg.norm(d, axis=1, keepdims=True)
    return Lane(lane_id, c, c + nrm * W / 2, c - nrm * W / 2, **kw)


def _line(p0, p1, n=40):
    return np.linspace(p0, p1, n)


def _arc(center, r, a0, a1, n=40):
    a = np.linspace(a0, a1, n)
    return np.stack([center[0] + r * np.cos(a), center[1] + r * np.sin(a)], axis=1)


@pytest.fixture(scope="module")
def crossing() -> LaneMap:
    """An eastbound approach with left, straight and right connectors (radius 10 m turns)."""
    F, L, R = Policy.FORWARD, Policy.TURN_LEFT, Policy.TURN_RIGHT
    lanes = [
        _lane(1, _line((-150, 0), (0, 0)), successors=(2, 3, 6), successor_policies=(L, F, R)),
        _lane(2, _arc((0, 10), 10, -math.pi / 2, 0), successors=(4,), successor_policies=(F,), intersection_id=0),
        _lane(3, _line((0, 0), (20, 0)), successors=(5,), successor_policies=(F,), intersection_id=0),
        _lane(4, _line((10, 10), (10, 150))),
        _lane(5, _line((20, 0), (150, 0))),
        _lane(6, _arc((0, -10), 10, math.pi / 2, 0), successors=(7,), successor_policies=(F,), intersection_id=0),
        _lane(7, _line((10, -10), (10, -150))),
    ]
    return LaneMap(lanes, name="crossing")


@pytest.fixture(scope="module")
def two_lanes() -> LaneMap:
    """Two eastbound lanes, 3.5 m apart, with a broken line between them."""
    right = _lane(10, _line((-50, 0), (400, 0)), left_neighbor=11, left_type=BoundaryType.BROKEN)
    left = _lane(11, _line((-50, W), (400, W)), right_neighbor=10, right_type=BoundaryType.BROKEN)
    return LaneMap([right, left], name="two_lanes")


def _drive(path: np.ndarray, speed: np.ndarray, lanemap: LaneMap | None):
    """Sample a path (dense polyline) at the given per-frame speeds; returns the label inputs."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s_path = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.concatenate([[0.0], np.cumsum(speed[1:] * DT)])
    x = np.interp(s, s_path, path[:, 0])
    y = np.interp(s, s_path, path[:, 1])
    ahead = np.stack([np.interp(s + 0.05, s_path, path[:, 0]), np.interp(s + 0.05, s_path, path[:, 1])], axis=1)
    d = ahead - np.stack([x, y], axis=1)
    yaw = np.arctan2(d[:, 1], d[:, 0])
    accel = np.gradient(speed) / DT
    lanes = np.array([lanemap.locate(a, b, c) for a, b, c in zip(x, y, yaw)]) if lanemap else np.full(len(x), -1)
    return x, y, yaw, speed, accel, lanes


def _turn_path(kind: str) -> np.ndarray:
    approach = _line((-120, 0), (0, 0), 600)
    if kind == "left":
        return np.concatenate(
            [approach, _arc((0, 10), 10, -math.pi / 2, 0, 200)[1:], _line((10, 10), (10, 140), 600)[1:]]
        )
    return np.concatenate(
        [approach, _arc((0, -10), 10, math.pi / 2, 0, 200)[1:], _line((10, -10), (10, -140), 600)[1:]]
    )


@pytest.mark.parametrize("kind,policy", [("left", Policy.TURN_LEFT), ("right", Policy.TURN_RIGHT)])
def test_scripted_turn_is_labelled_from_before_the_wheel_turns(crossing, kind, policy):
    speed = np.full(300, 6.0)
    x, y, yaw, v, a, lanes = _drive(_turn_path(kind), speed, crossing)
    labels = label_agent(x, y, yaw, v, a, lanes, crossing)
    on_turn = np.flatnonzero(np.abs(np.gradient(np.unwrap(yaw))) > 1e-3)  # frames where the wheel is turned
    start, end = on_turn[0], on_turn[-1]
    assert start > 60
    # Four seconds before the turn begins the label is already the turn...
    assert np.all(labels[start - T_PRED + 2 : end - 2] == policy)
    # ...before that, and after the turn, it is forward; incomplete windows are -1.
    assert np.all(labels[: start - T_PRED - 3] == Policy.FORWARD)
    assert np.all(labels[end + 3 : len(x) - T_PRED] == Policy.FORWARD)
    assert np.all(labels[len(x) - T_PRED :] == -1)


def test_straight_through_the_intersection_is_forward(crossing):
    path = np.concatenate([_line((-120, 0), (0, 0), 600), _line((0, 0), (140, 0), 600)[1:]])
    x, y, yaw, v, a, lanes = _drive(path, np.full(250, 8.0), crossing)
    labels = label_agent(x, y, yaw, v, a, lanes, crossing)
    assert set(labels[: len(x) - T_PRED].tolist()) == {int(Policy.FORWARD)}


@pytest.mark.parametrize("side", ["left", "right"])
def test_scripted_lane_change(two_lanes, side):
    sign = 1.0 if side == "left" else -1.0
    xs = np.linspace(-40, 390, 4000)
    w = np.clip((xs - 100.0) / 40.0, 0, 1)
    y0 = 0.0 if side == "left" else W
    path = np.stack([xs, y0 + sign * W * w * w * (3 - 2 * w)], axis=1)
    x, y, yaw, v, a, lanes = _drive(path, np.full(300, 10.0), two_lanes)
    labels = label_agent(x, y, yaw, v, a, lanes, two_lanes)
    policy = Policy.LANE_CHANGE_LEFT if side == "left" else Policy.LANE_CHANGE_RIGHT
    cross = int(np.flatnonzero(np.diff(lanes))[0]) + 1
    moving = np.flatnonzero((x > 100.5) & (x < 139.5))  # the frames of the lateral manoeuvre
    assert np.all(labels[cross - T_PRED : cross] == policy)
    assert np.all(labels[moving[0] : moving[-1]] == policy)
    assert np.all(labels[: cross - T_PRED - 1] == Policy.FORWARD)
    assert np.all(labels[moving[-1] + 3 : len(x) - T_PRED] == Policy.FORWARD)


def test_stopping_and_standing_is_yield(two_lanes):
    n = 300
    t = np.arange(n) * DT
    speed = np.where(t < 10.0, 10.0, np.maximum(10.0 - 2.5 * (t - 10.0), 0.0))
    speed[t > 22.0] = np.minimum(10.0, 1.5 * (t[t > 22.0] - 22.0))
    path = _line((-40, 0), (395, 0), 4000)
    x, y, yaw, v, a, lanes = _drive(path, speed, two_lanes)
    labels = label_agent(x, y, yaw, v, a, lanes, two_lanes)
    brake = 100  # frame where braking starts; the speed is below 1 m/s from frame 137
    assert np.all(labels[: brake - T_PRED - 1] == Policy.FORWARD)
    assert np.all(labels[137 - T_PRED : 200] == Policy.YIELD)  # decelerating to a stop, then standing
    assert np.all(labels[225 : n - T_PRED] == Policy.FORWARD)  # driving off again


def test_no_map_fallback_detects_turns_but_not_gentle_curves():
    path = _turn_path("left")
    x, y, yaw, v, a, _ = _drive(path, np.full(300, 6.0), None)
    labels = label_agent(x, y, yaw, v, a, np.full(len(x), -1), None)
    assert (labels == Policy.TURN_LEFT).sum() > T_PRED
    gentle = _arc((0, 200), 200, -math.pi / 2, -math.pi / 2 + 0.5, 2000)  # 100 m of radius-200 curve
    x, y, yaw, v, a, _ = _drive(gentle, np.full(100, 8.0), None)
    labels = label_agent(x, y, yaw, v, a, np.full(len(x), -1), None)
    assert set(labels[: len(x) - T_PRED].tolist()) == {int(Policy.FORWARD)}


def test_debounce_drops_short_runs_and_off_lane_frames():
    ids = np.array([-1, 5, 5, 5, 9, 5, 5, -1, -1, 6, 6, 6, 6])
    assert debounce_lanes(ids, 3).tolist() == [5, 5, 5, 5, 5, 5, 5, 5, 5, 6, 6, 6, 6]


def test_bad_params_and_inputs_raise():
    with pytest.raises(ValueError, match="horizon"):
        LabelParams(horizon=0)
    with pytest.raises(ValueError, match="stop_speed"):
        LabelParams(stop_speed=-1.0)
    with pytest.raises(ValueError, match="same length"):
        label_agent(np.zeros(3), np.zeros(2), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3, int), None)


# ------------------------------------------------------------------------------ the scripted presets
def _player_labels(name: str):
    from controllers.build import run_episode
    from sim.recording import EpisodeMeta, episode_arrays
    from sim.scenario import get_scenario

    res = run_episode(get_scenario(name))
    arr = episode_arrays(res.snapshots, EpisodeMeta(name, 0, None, res.lanemap.name), res.lanemap)
    p = arr["kind"] == 0
    return {k: arr[k][p] for k in ("label", "lane_id", "steer", "speed", "x", "y")}, res.lanemap


def test_scripted_left_turn_preset_is_labelled_before_the_wheel_turns():
    pl, lm = _player_labels("intersection_construction")
    turning = np.flatnonzero(np.abs(pl["steer"]) > 0.1)
    turns = np.flatnonzero(pl["label"] == Policy.TURN_LEFT)
    assert len(turns) > 20 and len(turning) > 0
    assert turns[0] < turning[0] - 10  # the label leads the wheel by more than a second
    assert not np.any(pl["label"] == Policy.TURN_RIGHT)
    assert not np.any(np.isin(pl["label"], [Policy.LANE_CHANGE_LEFT, Policy.LANE_CHANGE_RIGHT]))


def test_scripted_lane_changes_preset_match_the_script():
    pl, lm = _player_labels("lane_change")
    lanes = pl["lane_id"]
    changes = np.flatnonzero(np.diff(lanes)) + 1
    sides = [
        Policy.LANE_CHANGE_LEFT if lm.lane(int(lanes[c - 1])).left_neighbor == lanes[c] else Policy.LANE_CHANGE_RIGHT
        for c in changes
    ]
    assert sides == [Policy.LANE_CHANGE_LEFT, Policy.LANE_CHANGE_LEFT, Policy.LANE_CHANGE_RIGHT]  # the script
    for c, side in zip(changes, sides):
        assert np.all(pl["label"][c - 30 : c] == side)
    assert not np.any(np.isin(pl["label"], [Policy.TURN_LEFT, Policy.TURN_RIGHT]))


def test_braking_for_a_pedestrian_is_yield():
    pl, _ = _player_labels("pedestrian_crossing")
    stop = int(np.flatnonzero(pl["speed"] < 1.0)[0])
    assert np.all(pl["label"][stop - 30 : stop] == Policy.YIELD)
    assert np.all(pl["label"][:5] == Policy.FORWARD)
