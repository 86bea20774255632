"""The batched traffic queries and `act_many` give what the per-car functions and one `act` at a time give."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from controllers.base import Observation, cars_converging, cars_on_path, pedestrian_stop
from controllers.build import scenario_episode
from controllers.traffic import PathBatch, curve_braking_many, pedestrian_stop_many, traffic_many
from sim.control import act_all
from sim.scenario import get_scenario
from sim.types import AgentKind, AgentState, Snapshot
from sim.world import step


def _episode(seed: int, traffic: int = 12):
    return scenario_episode(replace(get_scenario("random_town", seed=seed), traffic=traffic, duration_s=20.0))


def _same_hits(a, b) -> None:
    assert [h[2].agent_id for h in a] == [h[2].agent_id for h in b]
    for (s1, v1, _), (s2, v2, _) in zip(a, b):
        assert math.isclose(s1, s2, rel_tol=0, abs_tol=1e-9) and math.isclose(v1, v2, rel_tol=0, abs_tol=1e-9)


def _driver_paths(ep):
    """(state, path points, arc lengths) of every autopilot of the episode's current frame, as they plan."""
    out = []
    for aid, c in ep.controllers.items():
        if not hasattr(c, "plan") or not c.started:
            continue
        me = ep.snapshot.agent(aid)
        pts, q = c.plan.path(max(40.0, me.speed**2 / (2 * c.params.comfort_decel) + 30.0))
        out.append((me, pts, q))
    return out


def test_batched_car_queries_equal_the_per_car_ones():
    hits = converging = 0
    for seed in (0, 2):
        ep = _episode(seed)
        for frame in range(200):
            ep.step()
            if frame % 5:
                continue
            paths = _driver_paths(ep)
            batch = PathBatch([(pts, q) for _, pts, q in paths])
            got = traffic_many(ep.snapshot, [me for me, _, _ in paths], batch, half_width=1.7)
            for (me, pts, q), (on, conv) in zip(paths, got):
                _same_hits(on, cars_on_path(ep.snapshot, me, pts, q, 1.7))
                _same_hits(conv, cars_converging(ep.snapshot, me, pts, q, 1.7))
                hits, converging = hits + len(on), converging + len(conv)
            # A sub-batch (other drivers' paths dropped) answers the same for the drivers kept.
            sub = batch.take(list(range(0, len(paths), 2)))
            for (on, conv), k in zip(traffic_many(ep.snapshot, [p[0] for p in paths[::2]], sub, 1.7),
                                     range(0, len(paths), 2)):
                _same_hits(on, got[k][0])
                _same_hits(conv, got[k][1])
    assert hits > 0 and converging > 0  # the case has cars following others and cars cutting in


def test_batched_car_queries_at_the_thresholds():
    ep = _episode(1)
    for _ in range(20):
        ep.step()
    me, pts, q = max(_driver_paths(ep), key=lambda p: p[0].agent_id)  # a traffic car: lower ids exist
    me = replace(me, speed=0.0)
    j = np.arange(len(q) - 1)
    t = (pts[j + 1] - pts[j]) / np.linalg.norm(pts[j + 1] - pts[j], axis=1)[:, None]

    def car(aid: int, s: float, d: float, speed: float = 0.0, towards: float = 0.0) -> AgentState:
        """A car at arc length s and lateral offset d [m] (left +) of the path, driving across it at `speed`."""
        k = min(int(s), len(q) - 2)
        n = np.array([-t[k][1], t[k][0]])
        x, y = pts[k] + (s - q[k]) * t[k] + d * n
        yaw = math.atan2(-towards * n[1], -towards * n[0]) if towards else math.atan2(t[k][1], t[k][0])
        return AgentState(aid, AgentKind.AGENT, float(x), float(y), yaw, speed, 0.0, 0.0, 0.0, -1)

    cars = [car(500, 0.4, 0.0), car(501, 3.0, 0.0), car(502, 12.0, 1.6), car(503, 16.0, -1.8), car(504, 20.0, 1.75),
            car(505, q[-1] + 4.0, 0.0),
            car(me.agent_id - 1, 1.0, 3.0, 3.0, 1.0),  # a lower id cutting in just ahead (1 m): it goes first
            car(me.agent_id + 100, 1.0, -3.0, 3.0, -1.0),  # a higher id there: this car goes first
            car(me.agent_id + 101, 6.0, -3.0, 3.0, -1.0),  # farther ahead: cuts in
            car(me.agent_id + 102, 25.0, 4.0, 1.0, 1.0),  # too slow to reach the path within 2 s
            car(506, 1.0, 0.0),  # right ahead
            car(me.agent_id + 103, 9.0, 1.75, 1.0, 1.0)]  # just off the path, drifting onto it
    snap = Snapshot(ep.snapshot.frame, ep.snapshot.time_s, (me, *cars), ep.snapshot.light_phases)
    on, conv = traffic_many(snap, [me], PathBatch([(pts, q)]), 1.7)[0]
    _same_hits(on, cars_on_path(snap, me, pts, q, 1.7))
    _same_hits(conv, cars_converging(snap, me, pts, q, 1.7))
    assert {h[2].agent_id for h in on} == {501, 502, 506}  # ahead and within 1.7 m of the path
    assert {h[2].agent_id for h in conv} == {me.agent_id - 1, me.agent_id + 101, me.agent_id + 103}


def test_batched_pedestrian_stop_equals_the_per_path_one():
    ep = _episode(2)
    for _ in range(30):
        ep.step()
    paths = _driver_paths(ep)
    # Pedestrians put on, beside and far from the first paths, walking across them or standing.
    peds = []
    for k, (_, pts, _q) in enumerate(paths[:4]):
        i = min(10 + 3 * k, len(pts) - 2)
        (px, py), (tx, ty) = pts[i], (pts[i + 1] - pts[i]) / np.linalg.norm(pts[i + 1] - pts[i])
        along = math.atan2(ty, tx)
        peds += [(px + 3.0 * ty, py - 3.0 * tx, along + 0.5 * math.pi, 1.2),  # walking across from the right
                 (px - 1.5 * ty, py + 1.5 * tx, 0.0, 0.0),  # standing 1.5 m left: in the car's way (< 1.6 m)
                 (px + 2.4 * ty, py - 2.4 * tx, along, 1.0),  # walking along, 2.4 m right: within 2.6 m
                 (px - 1.7 * ty, py + 1.7 * tx, 0.0, 0.0),  # standing 1.7 m left: clear
                 (px + 40.0, py + 40.0, 0.0, 1.0)]  # far
    batch = PathBatch([(pts, q) for _, pts, q in paths])
    blocked = 0
    for group in [[p] for p in peds] + [peds]:  # each alone (at its threshold), then all together
        agents = ep.snapshot.agents + tuple(
            AgentState(9000 + i, AgentKind.PEDESTRIAN, x, y, yaw, v, 0.0, 0.0, 0.0, -1, 0.5, 0.5)
            for i, (x, y, yaw, v) in enumerate(group))
        snap = Snapshot(ep.snapshot.frame, ep.snapshot.time_s, agents, ep.snapshot.light_phases)
        got = pedestrian_stop_many(snap, batch, corridor=2.6)
        want = [pedestrian_stop(snap, pts, q, corridor=2.6) for _, pts, q in paths]
        assert np.allclose(got, want, rtol=0, atol=1e-9)
        blocked += sum(math.isfinite(s) for s in want)
    assert blocked >= 12  # the placed pedestrians block their paths


def test_batched_curve_braking_equals_the_per_path_formula():
    ep = _episode(3)
    for _ in range(40):
        ep.step()
    drivers = [c for c in ep.controllers.values() if hasattr(c, "plan") and c.started]
    qs, kappas, limits, lats, speeds, want = [], [], [], [], [], []
    for d in drivers:
        me = ep.snapshot.agent(d.agent_id)
        _, q = d.plan.path(60.0)
        v = max(me.speed, 0.0) + 5.0  # faster than driven: curves ask for braking
        kappa, lim = d.plan.curvature(q), d._limits_along(q)
        v_ok = np.minimum(np.sqrt(d.params.lat_accel / np.maximum(kappa, 1e-6)), lim)
        want.append(float(np.max((v * v - v_ok**2) / (2.0 * np.maximum(q, 2.0)))))
        qs.append(q), kappas.append(kappa), limits.append(lim), lats.append(d.params.lat_accel), speeds.append(v)
    batch = PathBatch([(np.zeros((len(q), 2)), q) for q in qs])
    assert np.allclose(curve_braking_many(batch, kappas, limits, lats, speeds), want, rtol=0, atol=1e-9)
    assert max(want) > 0


def test_act_many_gives_one_act_at_a_time():
    batched, single = _episode(4), _episode(4)
    for _ in range(60):
        cmds = batched.commands()  # sim.control.act_all: the autopilot family in one act_many call
        one = {aid: c.act(Observation(single.snapshot, aid, single.lanemap, single.snapshot.frame,
                                      single.obstacle_points)) for aid, c in single.controllers.items()}
        assert cmds == one
        batched.snapshot, single.snapshot = step(batched.world, cmds), step(single.world, one)


def test_act_all_keeps_the_controllers_order_and_acts_the_rest_one_by_one():
    class Const:
        def __init__(self, v: float) -> None:
            self.v = v

        def act(self, obs):
            return self.v

    class Many(Const):
        calls = 0

        @staticmethod
        def act_many(ctrls, observations):
            Many.calls += 1
            return [c.v * 10 for c in ctrls]

    ctrls = {3: Many(1.0), 1: Const(2.0), 7: Many(3.0)}
    got = act_all(ctrls, {aid: None for aid in ctrls})
    assert list(got) == [3, 1, 7] and got == {3: 10.0, 1: 2.0, 7: 30.0} and Many.calls == 1
