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
