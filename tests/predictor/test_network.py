"""Policy network and RNN baseline: shapes, checkpoint round trip, clear errors for corrupt/mismatched files, NaN."""

import numpy as np
import pytest
import torch

from experiments.checkpoints import save_checkpoint as atomic_torch_save
from predictor.base import PredictContext, Predictor
from predictor.features import N_CONTEXT, N_KIN, to_local, window_features
from predictor.network import PolicyNet, load_policy_net, policy_net_from_checkpoint
from predictor.rnn import RNNEncoderDecoder, RNNPredictor, load_rnn, rnn_from_checkpoint


def _histories(b: int = 3, t: int = 40) -> np.ndarray:
    rng = np.random.default_rng(0)
    out = []
    for _ in range(b):
        yaw = rng.uniform(-3, 3) + np.cumsum(rng.normal(0, 0.02, t))
        v = np.full(t, rng.uniform(3, 12))
        out.append(np.column_stack([np.cumsum(v * np.cos(yaw)) * 0.1, np.cumsum(v * np.sin(yaw)) * 0.1, yaw, v]))
    return np.stack(out)


def _net(**kw) -> PolicyNet:
    torch.manual_seed(0)
    return PolicyNet(N_KIN, hidden=16, layers=2, t_obs=40, **kw).eval()


def test_predict_proba_shapes_and_batch_consistency():
    net, h = _net(), _histories(5)
    p = net.predict_proba(h)
    assert p.shape == (5, 6)
    np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-6)
    np.testing.assert_allclose(net.predict_proba(h[2:3]), p[2:3], atol=1e-6)  # batching does not change results
    assert net.predict_proba(_histories(2, 60)).shape == (2, 6)  # longer histories use their last t_obs rows
    assert net.predict_proba(_histories(2, 20)).shape == (2, 6)  # short (real) tracks run as given


def test_nan_input_rejected():
    h = _histories(2)
    h[1, 7, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        _net().predict_proba(h)
    with pytest.raises(ValueError, match=r"\(B, T, 4\)"):
        _net().predict_proba(h[0])


def test_context_network_requires_contexts():
    net = PolicyNet(N_KIN + N_CONTEXT, hidden=8, use_context=True)
    with pytest.raises(ValueError, match="contexts"):
        net.predict_proba(_histories(2))
    assert net.predict_proba(_histories(2), np.zeros((2, N_CONTEXT))).shape == (2, 6)
    with pytest.raises(ValueError, match="in_dim"):
        PolicyNet(N_KIN, use_context=True)


def test_checkpoint_round_trip(tmp_path):
    net = _net()
    net.set_normalisation(np.random.default_rng(0).normal(3, 2, (50, 40, N_KIN)).astype(np.float32))
    path = tmp_path / "policy.pt"
    atomic_torch_save(net.checkpoint({"report": {"val_accuracy": 0.5, "confusion": [[1, 2], [3, 4]]}}), path)
    assert [p.name for p in tmp_path.iterdir()] == ["policy.pt"]  # no temporary left behind
    back = load_policy_net(path)
    h = _histories(4)
    np.testing.assert_array_equal(back.predict_proba(h), net.predict_proba(h))
    assert torch.load(path, weights_only=True)["extra"]["report"]["val_accuracy"] == 0.5


def test_corrupt_checkpoint_names_the_file(tmp_path):
    bad = tmp_path / "broken.pt"
    bad.write_bytes(b"not a checkpoint at all")
    with pytest.raises(ValueError, match="broken.pt.*corrupt"):
        load_policy_net(bad)
    path = tmp_path / "trunc.pt"
    atomic_torch_save(_net().checkpoint(), path)
    path.write_bytes(path.read_bytes()[:200])
    with pytest.raises(ValueError, match="trunc.pt"):
        load_policy_net(path)
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        load_policy_net(tmp_path / "missing.pt")


def test_wrong_kind_and_mismatched_checkpoints(tmp_path):
    rnn_path = tmp_path / "rnn.pt"
    atomic_torch_save(RNNEncoderDecoder(hidden=8).checkpoint(), rnn_path)
    with pytest.raises(ValueError, match="rnn.pt.*'kind'.*trajpred.policy_net"):
        load_policy_net(rnn_path)
    ck = _net().checkpoint()
    ck["config"]["hidden"] = 32
    with pytest.raises(ValueError, match=r"state_dict\['lstm.weight_ih_l0'\] has shape"):
        policy_net_from_checkpoint(ck, "tampered.pt")
    ck = _net().checkpoint()
    ck["config"]["layers"] = "two"
    with pytest.raises(ValueError, match="'layers'"):
        policy_net_from_checkpoint(ck)
    ck = _net().checkpoint()
    ck["state_dict"]["head.bias"] = torch.zeros(5)
    with pytest.raises(ValueError, match="head.bias"):
        policy_net_from_checkpoint(ck)
    ck = _net().checkpoint()
    del ck["state_dict"]["feat_std"]
    with pytest.raises(ValueError, match="lacks tensor 'feat_std'"):
        policy_net_from_checkpoint(ck)
    ck = _net().checkpoint()
    ck["config"]["in_dim"] = N_KIN + 1
    with pytest.raises(ValueError, match="in_dim"):
        policy_net_from_checkpoint(ck)
    pol_path = tmp_path / "policy.pt"
    atomic_torch_save(_net().checkpoint(), pol_path)
    with pytest.raises(ValueError, match="'kind'.*trajpred.rnn_encdec"):
        load_rnn(pol_path)


def test_rnn_predictor_world_frame_and_round_trip(tmp_path):
    torch.manual_seed(0)
    net = RNNEncoderDecoder(hidden=8).eval()
    path = tmp_path / "rnn.pt"
    atomic_torch_save(net.checkpoint(), path)
    pred = RNNPredictor(path)
    assert isinstance(pred, Predictor) and pred.name == "rnn"
    h = _histories(1)[0]
    out = pred.predict(h, 40, PredictContext())
    assert out.method == "rnn" and out.points.shape == (40, 2)
    local = net(torch.from_numpy(window_features(h)[None]))[0]
    np.testing.assert_allclose(to_local(out.points, h[-1, :3]), local.detach().numpy(), atol=1e-4)
    assert pred.predict(h, 50, PredictContext()).points.shape == (50, 2)  # beyond t_pred: constant step
    bad = h.copy()
    bad[0, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        pred.predict(bad, 40, PredictContext())


def test_rnn_shrinks_only_histories_faster_than_its_checkpoints_max_speed(tmp_path):
    """A checkpoint without `max_speed` shrinks above SPEED_REF; one that states it shrinks above that speed, so a
    25 m/s history is the network's own input for a net trained to 30 m/s; a bad value is refused by name."""
    from predictor.rnn import SPEED_REF

    torch.manual_seed(0)
    net = RNNEncoderDecoder(hidden=8).eval()
    h = _histories(1)[0].copy()
    h[:, 3] = 25.0
    h[:, 0] = h[-1, 0] + 2.5 * (np.arange(len(h)) - len(h) + 1)
    h[:, 1] = h[-1, 1]
    h[:, 2] = 0.0
    ck = net.checkpoint()
    atomic_torch_save(ck, tmp_path / "old.pt")
    old = RNNPredictor(tmp_path / "old.pt")
    assert old.speed_ref == SPEED_REF
    ck["config"]["max_speed"] = 30.0
    atomic_torch_save(ck, tmp_path / "fast.pt")
    fast = RNNPredictor(tmp_path / "fast.pt")
    assert fast.speed_ref == 30.0
    local = net(torch.from_numpy(window_features(h)[None]))[0].detach().numpy()
    np.testing.assert_allclose(to_local(fast.predict(h, 40, PredictContext()).points, h[-1, :3]), local, atol=1e-4)
    assert np.abs(to_local(old.predict(h, 40, PredictContext()).points, h[-1, :3]) - local).max() > 0.1
    ck["config"]["max_speed"] = -1.0
    with pytest.raises(ValueError, match="max_speed"):
        rnn_from_checkpoint(ck, "bad.pt")


def test_rnn_heads_are_relative_to_constant_velocity_and_old_checkpoints_are_not(tmp_path):
    """With `cv_residual` a network whose heads output nothing predicts constant velocity at the last speed along the
    last heading (every mode too); a checkpoint without the config key is the earlier absolute-displacement
    network; a non-bool value is refused by name."""
    torch.manual_seed(0)
    net = RNNEncoderDecoder(hidden=8, modes=3).eval()
    with torch.no_grad():
        for layer in (net.out, net.modes_out):
            layer.weight.zero_()
            layer.bias.zero_()
    h = _histories(1)[0]
    x = torch.from_numpy(window_features(h)[None])
    cv = np.column_stack([h[-1, 3] * 0.1 * np.arange(1, 41), np.zeros(40)])
    top, modes, _ = net.forward_modes(x)
    np.testing.assert_allclose(top[0].detach().numpy(), cv, atol=1e-4)
    np.testing.assert_allclose(modes[0].detach().numpy(), np.broadcast_to(cv, (3, 40, 2)), atol=1e-4)
    pts = RNNPredictor(net).predict(h, 40, PredictContext()).points
    np.testing.assert_allclose(to_local(pts, h[-1, :3]), cv, atol=1e-4)
    ck = net.checkpoint()
    assert ck["config"]["cv_residual"] is True and rnn_from_checkpoint(ck).config["cv_residual"] is True
    del ck["config"]["cv_residual"]
    old = rnn_from_checkpoint(ck)
    assert old.config["cv_residual"] is False
    np.testing.assert_allclose(old(x)[0].detach().numpy(), 0.0, atol=1e-6)  # zero heads: standing still
    ck["config"]["cv_residual"] = 1
    with pytest.raises(ValueError, match="cv_residual"):
        rnn_from_checkpoint(ck, "bad.pt")
