"""The shipped checkpoints: they load with weights_only and work on a freshly simulated, held-out town."""

from pathlib import Path

import numpy as np
import pytest
import torch

from controllers.build import run_episode
from predictor.base import PredictContext
from predictor.baselines import ConstantVelocity
from predictor.dataset import build_samples, episode_from_arrays
from predictor.features import to_world
from predictor.network import load_policy_net
from predictor.rnn import RNNPredictor
from sim.recording import EpisodeMeta, episode_arrays
from sim.scenario import get_scenario

ASSETS = Path(__file__).resolve().parents[2] / "assets"
HELD_OUT_SEED = 100_003  # seeds >= 100000 are never collected for training
POLICY_ACCURACY = 0.70  # top-1 on every labelled car window of the held-out town (training validation: see README)

pytestmark = pytest.mark.skipif(not (ASSETS / "policy_net.pt").exists(), reason="no shipped checkpoint")


@pytest.fixture(scope="module")
def held_out():
    sc = get_scenario("random_town", HELD_OUT_SEED)
    res = run_episode(sc, seconds=50.0)
    meta = EpisodeMeta(sc.name, sc.seed, sc.town_seed, sc.map)
    ep = episode_from_arrays(episode_arrays(res.snapshots, meta, res.lanemap), "held_out")
    return ep, res.lanemap


def test_checkpoints_are_plain_tensors():
    for name in ("policy_net.pt", "rnn.pt"):
        ckpt = torch.load(ASSETS / name, weights_only=True)
        assert isinstance(ckpt, dict) and ckpt  # loads without unpickling code


def test_shipped_policy_net_recognises_policies_on_a_held_out_town(held_out):
    ep, lanemap = held_out
    net = load_policy_net(ASSETS / "policy_net.pt")
    samples = build_samples([ep], t_obs=net.config["t_obs"], stride=5, lanemap_fn=lambda meta: lanemap)
    assert len(samples.labels) > 200
    with torch.no_grad():
        logp = net(torch.as_tensor(samples.features)).numpy()
    acc = float((logp.argmax(1) == samples.labels).mean())
    assert acc >= POLICY_ACCURACY, f"held-out top-1 {acc:.3f} < {POLICY_ACCURACY}"


def test_shipped_rnn_beats_constant_velocity_on_a_held_out_town(held_out):
    ep, lanemap = held_out
    rnn, cv = RNNPredictor(ASSETS / "rnn.pt"), ConstantVelocity()
    samples = build_samples([ep], t_obs=40, stride=10)
    c = ep.columns
    rows = np.stack([c["x"], c["y"], c["yaw"], c["speed"]], axis=1)
    err = {"rnn": [], "cv": []}
    for k in range(len(samples.labels)):
        sel = np.flatnonzero((c["agent_id"] == samples.agent[k]) & (c["frame"] <= samples.frame[k]))[-40:]
        hist = rows[sel]
        truth = to_world(samples.futures[k], hist[-1, :3])
        for p in (rnn, cv):
            pts = p.predict(hist, 40, PredictContext(lanemap=lanemap)).points
            err[p.name].append(np.linalg.norm(pts[-1] - truth[-1]))
    assert len(err["rnn"]) > 50
    assert np.mean(err["rnn"]) < np.mean(err["cv"]), {k: float(np.mean(v)) for k, v in err.items()}
