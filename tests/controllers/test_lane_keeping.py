"""LaneKeeping keeps a car in its lane over a road with left and right curves."""

import math

import numpy as np
import pytest

from controllers.base import Observation
from controllers.lane_keeping import LaneKeeping
from sim.lanemap import Lane, LaneMap
from sim.types import AgentKind
from sim.world import CarSpec, WorldSpec, build_world, snapshot, step

LANE_W = 3.5  # [m]


def curvy_map(radius: float = 60.0) -> LaneMap:
    """One lane: 60 m straight, a 90 deg left arc, 80 m straight, a 90 deg right arc, 150 m straight."""
    pts, heading, p = [np.zeros(2)], 0.0, np.zeros(2)
    for kind, amount in (("s", 60.0), ("l", math.pi / 2), ("s", 80.0), ("r", math.pi / 2), ("s", 150.0)):
        length = amount if kind == "s" else radius * amount
        n = int(length / 0.5)
        for _ in range(n):
            if kind != "s":
                heading += (1 if kind == "l" else -1) * (length / n) / radius
            p = p + (length / n) * np.array([math.cos(heading), math.sin(heading)])
            pts.append(p)
    c = np.array(pts)
    d = np.gradient(c, axis=0)
    nrm = np.stack([-d[:, 1], d[:, 0]], 1) / np.linalg.norm(d, axis=1, keepdims=True)
    return LaneMap([Lane(0, c, c + LANE_W / 2 * nrm, c - LANE_W / 2 * nrm, speed_limit=20.0)], name="curvy")


def test_stays_in_lane_over_200m_with_curves_at_15mps():
    lm = curvy_map()
    world = build_world(lm, WorldSpec(cars=(CarSpec(0, AgentKind.PLAYER, 0.0, 0.0, 0.0, speed=15.0),)))
    ctl = LaneKeeping(lm, target_speed=15.0)
    ctl.reset(lm, 0)
    snap = snapshot(world)
    xs, speeds = [], []
    while True:
        snap = step(world, {0: ctl.act(Observation(snap, 0, lm, snap.frame))})
        me = snap.agent(0)
        xs.append((me.x, me.y))
        speeds.append(me.speed)
        _, s, _ = lm.project(np.array([[me.x, me.y]]))
        if s[0] > 320.0 or snap.frame > 400:
            break
    pts = np.array(xs)
    _, s, d = lm.project(pts, lane_id=0)
    assert s[-1] > 300.0, "the car did not get through both curves"
    # The whole car body stays inside the lane: |d| + half the car width < half the lane width.
    assert np.max(np.abs(d)) < LANE_W / 2 - 0.9, f"max lateral offset {np.max(np.abs(d)):.2f} m"
    assert min(speeds[20:]) > 13.5, f"speed fell to {min(speeds[20:]):.2f} m/s"


def test_stops_at_a_dead_end():
    x = np.linspace(0, 80, 41)
    c = np.stack([x, np.zeros_like(x)], 1)
    lm = LaneMap([Lane(0, c, c + [0, 1.75], c - [0, 1.75])])
    world = build_world(lm, WorldSpec(cars=(CarSpec(0, AgentKind.PLAYER, 0.0, 0.0, 0.0, speed=10.0),)))
    ctl = LaneKeeping(lm, target_speed=10.0)
    snap = snapshot(world)
    for _ in range(300):
        snap = step(world, {0: ctl.act(Observation(snap, 0, lm, snap.frame))})
    me = snap.agent(0)
    assert me.speed < 0.2 and me.x < 80.0


def test_bad_target_speed_is_rejected():
    with pytest.raises(ValueError, match="target_speed"):
        LaneKeeping(curvy_map(), target_speed=-1.0)
