"""Fine-tuning on real tracks: labelled windows from the project's labeller, a seeded fine-tuned copy."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from experiments.commonroad_files import write_commonroad
from predictor.features import N_CONTEXT, N_KIN
from predictor.finetune import FinetuneConfig, finetune_policy, network_inputs, real_policy_windows, resample_track
from predictor.network import PolicyNet
from sim.commonroad import Track, load_commonroad
from sim.lanemap import Lane, LaneMap
from sim.types import Policy
from tests.paths import COMMONROAD_DIR

US101 = COMMONROAD_DIR / "USA_US101-4_1_T-1.xml"


def tiny_net(seed: int = 0) -> PolicyNet:
    """A small context network with a fitted normalisation (stands in for the shipped one)."""
    torch.manual_seed(seed)
    net = PolicyNet(N_KIN + N_CONTEXT, hidden=8, layers=1, t_obs=40, use_context=True)
    net.set_normalisation(np.random.default_rng(seed).normal(size=(16, 20, N_KIN + N_CONTEXT)).astype(np.float32))
    return net.eval()


def _scenario(tmp_path: Path, n: int = 70, dt: float = 0.1):
    c = np.array([[-50.0, 0.0], [400.0, 0.0]])
    lm = LaneMap([Lane(1, c, c + [0, 1.75], c - [0, 1.75])], name="straight")
    steps = np.arange(n)
    fast = Track(10, steps, np.stack([-40.0 + 10.0 * dt * steps, np.zeros(n)], 1), np.zeros(n), np.full(n, 10.0))
    v = np.maximum(8.0 - 4.0 * dt * steps, 0.0)  # brakes to a stop after 2 s
    x = -20.0 + np.concatenate([[0.0], np.cumsum(v[:-1] * dt)])
    slow = Track(11, steps, np.stack([x, np.zeros(n)], 1), np.zeros(n), v)
    path = tmp_path / "ZAM_Straight-1_1_T-1.xml"
    write_commonroad(path, lm, [fast, slow], dt, "ZAM_Straight-1_1_T-1")
    return load_commonroad(path)


def test_windows_are_labelled_by_the_labeller_where_the_4s_future_is_recorded(tmp_path):
    sc = _scenario(tmp_path)
    h, lab, ids = real_policy_windows(sc, {10}, obs_frames=20)
    # 70 frames: a history of 20 needs k >= 19, a complete 40-frame label window needs k <= 29.
    assert h.shape == (11, 20, 4) and set(ids.tolist()) == {10} and set(lab.tolist()) == {int(Policy.FORWARD)}
    np.testing.assert_allclose(h[0, :, 0], -40.0 + np.arange(20) * 1.0, atol=1e-9)
    _, lab2, _ = real_policy_windows(sc, {11}, obs_frames=20)
    assert len(lab2) == 11 and set(lab2.tolist()) == {int(Policy.YIELD)}
    h0, lab0, _ = real_policy_windows(_scenario(tmp_path, n=59), {10, 11}, obs_frames=20)
    assert h0.shape == (0, 20, 4) and len(lab0) == 0  # no track with 20 + 40 frames
    with pytest.raises(ValueError, match="obs_frames"):
        real_policy_windows(sc, {10}, obs_frames=1)


def test_resample_track_onto_the_0_1s_grid():
    t = np.array([0.0, 0.2, 0.4])
    out = resample_track(t, np.array([[0.0, 0.0], [2.0, 0.0], [4.0, 0.0]]), np.array([3.1, -3.1, -3.0]), np.ones(3))
    assert out.shape == (5, 4)
    np.testing.assert_allclose(out[:, 0], [0, 1, 2, 3, 4])
    assert np.all(np.abs(np.diff(out[:, 2])) < 0.1)  # yaw unwrapped before interpolating


def test_finetune_is_a_seeded_copy_that_moves_the_weights(tmp_path):
    sc = _scenario(tmp_path)
    net = tiny_net()
    before = {k: v.clone() for k, v in net.state_dict().items()}
    h, lab, _ = real_policy_windows(sc, {10, 11}, obs_frames=20)
    x = network_inputs(net, h, [sc.lanemap] * len(h))
    assert x.shape == (22, 20, N_KIN + N_CONTEXT)
    cfg = FinetuneConfig(epochs=2, lr=1e-3, seed=1)
    a, rep = finetune_policy(net, x, lab, cfg)
    b, _ = finetune_policy(net, x, lab, cfg)
    assert all(torch.equal(before[k], v) for k, v in net.state_dict().items())  # original untouched
    assert any(not torch.equal(before[k], v) for k, v in a.state_dict().items())
    assert all(torch.equal(v, b.state_dict()[k]) for k, v in a.state_dict().items())  # deterministic
    assert torch.equal(a.feat_mean, net.feat_mean)  # simulator normalisation kept
    assert rep["n_windows"] == 22 and rep["label_counts"][Policy.FORWARD] == 11 and len(rep["history"]) == 2
    assert 0.0 <= rep["accuracy_before"] <= 1.0 and 0.0 <= rep["accuracy_after"] <= 1.0
    with pytest.raises(ValueError, match="labels"):
        finetune_policy(net, x[:0], lab[:0])
    with pytest.raises(ValueError, match="FinetuneConfig.epochs"):
        FinetuneConfig(epochs=0)
    with pytest.raises(ValueError, match="FinetuneConfig.lr"):
        FinetuneConfig(lr=-1.0)


@pytest.mark.skipif(not US101.exists(), reason="shared data not found")
def test_us101_finetune_vehicles_give_labelled_windows():
    from experiments.real import vehicle_split

    sc = load_commonroad(US101)
    train, test = vehicle_split(sc, 0.5, 0)
    h, lab, ids = real_policy_windows(sc, train, 20)
    assert len(lab) > 50 and set(ids.tolist()) <= train and not set(ids.tolist()) & test
    assert lab.min() >= 0 and lab.max() < 6 and np.all(np.isfinite(h))
