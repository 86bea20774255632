"""The batched round: vectorised features, one network call, cost maps and one solve equal one at a time."""

import numpy as np
import pytest
import torch

from predictor.features import map_contexts, project_local
from predictor.network import PolicyNet
from sim.town import generate_town


@pytest.fixture(scope="module")
def town():
    return generate_town(3).lanemap


def _spread_poses(lanemap, count: int, seed: int = 0) -> np.ndarray:
    """Poses on random lanes of the map, with a little lateral and heading noise."""
    rng = np.random.default_rng(seed)
    out = []
    for k in rng.integers(0, len(lanemap.lanes), count):
        ln = lanemap.lanes[int(k)]
        s = rng.uniform(0.0, ln.length)
        xy = lanemap.frenet_to_xy(ln.lane_id, np.array([s]), np.array([rng.normal(0.0, 0.5)]))[0]
        out.append([*xy, lanemap.lane_heading(ln.lane_id, np.array([s]))[0] + rng.normal(0.0, 0.1)])
    return np.array(out)


def test_grouped_projection_equals_one_query_and_single_queries(town):
    poses = _spread_poses(town, 60)
    lid, s, d = project_local(town, poses)
    one = town.project(poses[:, :2], poses[:, 2])
    np.testing.assert_array_equal(lid, one[0])
    np.testing.assert_array_equal(s, one[1])
    np.testing.assert_array_equal(d, one[2])
    ctx = map_contexts(town, poses)
    single = np.concatenate([map_contexts(town, p[None]) for p in poses])
    np.testing.assert_array_equal(ctx, single)
    assert ctx.shape == (60, 8) and np.isfinite(ctx).all()


def test_inference_path_equals_the_module_forward():
    torch.manual_seed(1)
    net = PolicyNet(15, t_obs=40, use_context=True, dropout=0.2).eval()
    rng = np.random.default_rng(2)
    hist = np.cumsum(rng.normal(0.0, 0.3, (5, 40, 4)), axis=1)
    ctx = rng.uniform(0.0, 1.0, (5, 8))
    with torch.inference_mode():
        ref = torch.exp(net(torch.from_numpy(net.features(hist, ctx)))).double().numpy()
    np.testing.assert_array_equal(net.predict_proba(hist, ctx), ref)
    np.testing.assert_allclose(net.predict_proba(hist, ctx).sum(axis=1), 1.0, atol=1e-6)


def _round_problems(lanemap, n_vehicles: int = 10, round_index: int = 0):
    """Every mode of every vehicle of one bench round: (costmap, guess, state) problems of several sizes."""
    from predictor.bench import HORIZON, _others, bench_vehicles
    from predictor.costmap import build_costmap
    from predictor.interpreter import Scene, interpret_modes
    from predictor.ours import OursPredictor

    rounds, phases = bench_vehicles(lanemap, n_vehicles, variants=round_index + 1)
    hists = rounds[round_index]
    others = _others(lanemap, hists)
    cost = OursPredictor()._params.cost
    probs = np.full(6, 1.0 / 6.0)  # every feasible policy likely: several modes, lane changes and turns
    out = []
    for i, h in enumerate(hists):
        scene = Scene(light_phases=phases, vehicles=others[i])
        for m in interpret_modes(lanemap, h, probs, n=HORIZON, scene=scene, gate=False, max_modes=3):
            cm = build_costmap(lanemap, h[-1, :3], m.guess, m.reference, m.v_des, light_phases=phases,
                               others=others[i], params=cost, stop_ids=m.stop_ids)
            out.append((cm, m.guess, h[-1]))
    return out


def test_one_block_solve_equals_one_problem_at_a_time(town):
    from predictor.optimizer import OptimizerParams, optimize, optimize_many

    problems = _round_problems(town)
    params = OptimizerParams()
    sizes = {(len(cm.obstacles), len(cm.stop_points)) for cm, _, _ in problems}
    assert len(problems) > 10 and len(sizes) > 1
    together = optimize_many(problems, params)
    for (cm, g, st), res in zip(problems, together):
        alone = optimize(cm, g, st, params)
        np.testing.assert_allclose(res.trajectory, alone.trajectory, rtol=0, atol=1e-9)
        assert res.iterations == alone.iterations and res.status == alone.status
        assert res.cost == pytest.approx(alone.cost, rel=1e-12, abs=1e-12)
    assert sum(r.iterations for r in together) > 0
    assert all(r.cost <= r.initial_cost + 1e-12 for r in together if r.success)


def test_a_batched_round_predicts_each_vehicle_as_alone(town):
    from pathlib import Path

    from predictor.base import PredictContext
    from predictor.bench import HORIZON, _others, bench_vehicles
    from predictor.network import load_policy_net
    from predictor.ours import OursPredictor

    net = load_policy_net(Path(__file__).resolve().parents[2] / "assets" / "policy_net.pt")
    ours = OursPredictor(policy_net=net, policy_temperature=3.0)  # flat probabilities: several modes per vehicle
    rounds, phases = bench_vehicles(town, 10, variants=2)
    for r, hists in enumerate(rounds):
        ctxs = [PredictContext(lanemap=town, frame=r, light_phases=phases, others=o) for o in _others(town, hists)]
        together = ours.predict_many(list(hists), HORIZON, ctxs)
        assert sum(len(p.info["modes"]) for p in together) > len(hists)
        for h, c, p in zip(hists, ctxs, together):
            alone = ours.predict(h, HORIZON, c)  # the batch-1 network rounds float32 differently: ~1e-8 m
            np.testing.assert_allclose(p.points, alone.points, rtol=0, atol=1e-6)
            assert p.info["iterations"] == alone.info["iterations"] and p.policy == alone.policy
            assert p.info["optimization_ms"] >= 0 and p.info["total_ms"] > 0


def test_busy_intersection_scene_and_bench_keys(town):
    from predictor.bench import BUSY_VEHICLES, T_OBS, bench_predictor, intersection_vehicles

    hists, phases = intersection_vehicles(town)
    assert hists.shape == (BUSY_VEHICLES, T_OBS, 4) and np.isfinite(hists).all()
    now = hists[:, -1, :2]
    gaps = np.linalg.norm(now[:, None] - now[None], axis=2) + np.eye(len(now)) * 1e9
    assert gaps.min() > 1.0  # no two vehicles on one spot
    assert np.ptp(now, axis=0).max() < 250.0  # around one intersection, not spread over the town
    out = bench_predictor(rounds=1)
    for key in ("round_10_over_single", "round_100_vehicles_ms", "round_100_over_single", "network_ms",
                "network_ms_in_round_10", "residual_ms"):
        assert out[key] > 0, key
    assert out["busy_vehicles"] == BUSY_VEHICLES
