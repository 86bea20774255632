"""Training: the policy network learns a separable synthetic set, deterministic under a seed; metrics; the CLI."""

import numpy as np
import pytest
import torch

from experiments.checkpoints import save_checkpoint
from experiments.cli import main
from predictor.dataset import (
    Samples,
    build_samples,
    episode_from_arrays,
    load_episode,
    split_episodes,
    synthetic_episode,
)
from predictor.network import load_policy_net
from predictor.rnn import RNNPredictor
from predictor.train import TrainConfig, anticipation_times, confusion_matrix, fit_policy, train_policy, train_rnn
from sim.types import Policy

ACCURACY_GOAL = 0.80  # held-out synthetic episodes, 12 epochs of a 32-unit LSTM (measured 0.88-0.89)


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("episodes")
    for s in range(20):
        np.savez(d / f"episode_{s:05d}.npz", **synthetic_episode(s, label_lookahead=0))
    return d


def test_dataset_windows_labels_and_local_futures(data_dir):
    ep = load_episode(data_dir / "episode_00000.npz")
    s = build_samples([ep], t_obs=40)
    assert s.features.shape[1:] == (40, 7) and s.futures.shape[1:] == (40, 2)
    assert len(s) == 6 * (160 - 40 - 39 - 1 + 1)  # 6 cars x window ends 39..119; the pedestrian is skipped
    assert 100 not in s.agent
    c = ep.columns
    row = np.flatnonzero((c["agent_id"] == 0) & (c["frame"] == 50))[0]
    i = np.flatnonzero((s.agent == 0) & (s.frame == 50))[0]
    assert s.labels[i] == c["label"][row]
    yaw = c["yaw"][row]
    d = np.array([c["x"][row + 1] - c["x"][row], c["y"][row + 1] - c["y"][row]])
    np.testing.assert_allclose(s.futures[i, 0], [d @ [np.cos(yaw), np.sin(yaw)], d @ [-np.sin(yaw), np.cos(yaw)]],
                               atol=1e-5)
    assert len(build_samples([ep], t_obs=20, stride=2)) == 6 * 51  # ends 19, 21, .., 119


def test_bad_episode_rejected(tmp_path):
    arrays = synthetic_episode(0)
    del arrays["speed"]
    with pytest.raises(ValueError, match="speed"):
        episode_from_arrays(arrays, "e0")
    (tmp_path / "episode_00000.npz").write_bytes(b"garbage")
    with pytest.raises(ValueError, match="episode_00000.npz"):
        load_episode(tmp_path / "episode_00000.npz")
    with pytest.raises(FileNotFoundError):
        train_policy(tmp_path / "empty")


def test_split_by_episode_is_disjoint_and_seeded():
    tr, va = split_episodes(list(range(10)), 0.2, 3)
    assert sorted(tr + va) == list(range(10)) and len(va) == 2
    assert split_episodes(list(range(10)), 0.2, 3) == (tr, va)


def test_policy_network_learns_separable_set_and_checkpoint_reproduces(data_dir, tmp_path):
    out = tmp_path / "policy.pt"
    ckpt, rep = train_policy(data_dir, epochs=12, seed=0, obs_frames=40, stride=3, val_fraction=0.25, hidden=32,
                             lr=1e-2, batch_size=128, progress=False, sensor_noise=False, class_weighting="sqrt")
    save_checkpoint(ckpt, out)
    assert out.stat().st_mode & 0o777 == 0o666 & ~_umask()  # 0644 by default, not mkstemp's 0600
    assert rep.val_accuracy >= ACCURACY_GOAL, rep.summary()
    assert rep.n_val_episodes == 5 and np.sum(rep.confusion) == rep.n_val
    net = load_policy_net(out)
    ep = load_episode(data_dir / "episode_00003.npz")
    c = ep.columns
    rows = np.flatnonzero(c["agent_id"] == 0)[40:80]
    hist = np.stack([c["x"][rows], c["y"][rows], c["yaw"][rows], c["speed"][rows]], axis=1)
    p = net.predict_proba(hist[None])
    assert p.shape == (1, 6) and abs(p.sum() - 1) < 1e-6
    assert "anticipation" in rep.summary() and set(rep.anticipation) >= {"TURN_LEFT", "all"}


def test_training_is_deterministic_under_a_seed(data_dir):
    eps = [load_episode(data_dir / f"episode_{s:05d}.npz") for s in range(4)]
    tr = build_samples(eps[:3], t_obs=20, stride=5)
    va = build_samples(eps[3:], t_obs=20, stride=5)
    cfg = TrainConfig(epochs=2, hidden=8, batch_size=64, seed=7, progress=False)
    a, ra = fit_policy(tr, va, cfg)
    b, rb = fit_policy(tr, va, cfg)
    for k, v in a.state_dict().items():
        assert torch.equal(v, b.state_dict()[k]), k
    assert ra.history == rb.history
    c, _ = fit_policy(tr, va, TrainConfig(epochs=2, hidden=8, batch_size=64, seed=8, progress=False))
    assert not torch.equal(a.state_dict()["head.weight"], c.state_dict()["head.weight"])


def _fake_samples(labels, lanes, frames=None):
    n = len(labels)
    return Samples(np.zeros((n, 2, 7), np.float32), np.array(labels), np.zeros((n, 1, 2), np.float32),
                   np.zeros(n, np.int64), np.zeros(n, np.int64),
                   np.arange(n) if frames is None else np.array(frames), np.array(lanes), False)


def test_anticipation_time_on_a_constructed_sequence():
    tl = int(Policy.TURN_LEFT)
    labels = [0] * 10 + [tl] * 20 + [0] * 5
    lanes = [7] * 25 + [8] * 10  # connector entered at frame 25: the event
    pred = np.array([0] * 12 + [2] + [0] * 3 + [tl] * 19 + [0] * 1)[:35]  # settles at frame 16
    res = anticipation_times(_fake_samples(labels, lanes), pred)
    assert res["TURN_LEFT"] == {"runs": 1, "with_event": 1, "detected": 1,
                                "before_event_s": pytest.approx(0.9), "after_onset_s": pytest.approx(0.6)}
    early = np.array([0] * 8 + [tl] * 27)  # before the label onset: negative after_onset
    assert anticipation_times(_fake_samples(labels, lanes), early)["all"]["after_onset_s"] == pytest.approx(-0.2)
    late = np.array([0] * 26 + [tl] * 9)  # only after the event: missed
    assert anticipation_times(_fake_samples(labels, lanes), late)["TURN_LEFT"]["detected"] == 0


def test_confusion_matrix_rows_are_true_labels():
    m = confusion_matrix(np.array([0, 0, 2, 5]), np.array([0, 1, 2, 4]))
    assert m[0, 0] == 1 and m[0, 1] == 1 and m[2, 2] == 1 and m[5, 4] == 1 and m.sum() == 4


def test_cli_trains_both_and_rnn_predicts(data_dir, tmp_path, capsys):
    pol, rnn, rep = tmp_path / "p.pt", tmp_path / "r.pt", tmp_path / "rep.json"
    common = ["--data", str(data_dir), "--epochs", "1", "--obs-frames", "20", "--stride", "10", "--hidden", "8",
              "--no-progress"]
    assert main(["train", "policy", *common, "--out", str(pol), "--report", str(rep)]) == 0
    assert "confusion" in capsys.readouterr().out and rep.exists()
    assert load_policy_net(pol).config["t_obs"] == 20
    assert main(["train", "rnn", *common, "--out", str(rnn)]) == 0
    assert "ADE" in capsys.readouterr().out
    assert main(["train", "policy", "--data", str(tmp_path / "nope"), "--out", str(pol)]) == 2
    err = capsys.readouterr().err
    assert "nope" in err and "episode_" in err and err.count("\n") == 1


def test_rnn_baseline_learns_better_than_zero(data_dir, tmp_path):
    ckpt, rep = train_rnn(data_dir, epochs=3, obs_frames=20, stride=4, hidden=16, progress=False)
    save_checkpoint(ckpt, tmp_path / "r.pt")
    assert rep.val_ade < 6.0  # predicting standing still would be ~ 16 m mean error at 8 m/s
    pred = RNNPredictor(tmp_path / "r.pt")
    assert pred.net.config["t_pred"] == 40
    # the checkpoint states its trained speed range, and the predictor shrinks only histories faster than it
    assert 2.0 < ckpt["config"]["max_speed"] < 40.0
    assert pred.speed_ref == pytest.approx(ckpt["config"]["max_speed"])


def _umask() -> int:
    import os

    m = os.umask(0)
    os.umask(m)
    return m
