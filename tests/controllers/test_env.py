"""The dm_env wrapper of the player car: specs, stepping, determinism and action validation."""

from __future__ import annotations

import dm_env
import numpy as np
import pytest

from controllers.env import PlayerEnv
from sim.scenario import get_scenario


@pytest.fixture()
def env() -> PlayerEnv:
    return PlayerEnv(get_scenario("lane_change"), seconds=1.0)


def _check_obs(env: PlayerEnv, obs: dict) -> None:
    spec = env.observation_spec()
    assert set(obs) == set(spec)
    for k, s in spec.items():
        s.validate(obs[k])
        assert np.all(np.isfinite(obs[k])), k


def test_step_advances_time_and_returns_finite_observations(env):
    ts = env.reset()
    assert ts.step_type == dm_env.StepType.FIRST
    _check_obs(env, ts.observation)
    x0, v0 = ts.observation["state"][0], ts.observation["state"][3]
    assert ts.observation["neighbours"][0, 4] == 1.0  # the observer (and traffic) are seen
    for _ in range(5):
        ts = env.step(np.array([0.0, 0.5]))
        _check_obs(env, ts.observation)
    assert env.episode.snapshot.frame == 5 and env.episode.snapshot.time_s == pytest.approx(0.5)
    assert ts.step_type == dm_env.StepType.MID and ts.reward > 0
    assert ts.observation["state"][0] > x0 + 0.4 * v0  # it drove forward
    assert abs(ts.observation["lane"][0]) < 1.0  # still near its lane centre


def test_episode_truncates_at_its_duration_and_restarts(env):
    env.reset()
    steps = 0
    ts = env.step([0.0, 0.0])
    while not ts.last():
        ts = env.step([0.0, 0.0])
        steps += 1
    assert steps + 1 == 10 and ts.discount == 1.0
    assert env.step([0.0, 0.0]).first()


def test_same_actions_give_identical_observations(env):
    def roll() -> np.ndarray:
        env.reset()
        return np.concatenate([env.step([0.05 * np.sin(k), 0.3]).observation["state"] for k in range(6)])

    assert np.array_equal(roll(), roll())


def test_action_spec_and_bad_actions(env):
    spec = env.action_spec()
    assert spec.shape == (2,) and spec.minimum[1] == -1.0 and spec.maximum[1] == 1.0
    env.reset()
    with pytest.raises(ValueError, match="outside the action spec"):
        env.step([0.0, 1.5])
    with pytest.raises(ValueError, match="outside the action spec"):
        env.step([2.0, 0.0])
    with pytest.raises(ValueError, match="2 finite numbers"):
        env.step([0.0, float("nan")])
    with pytest.raises(ValueError, match="2 finite numbers"):
        env.step([0.0])
    with pytest.raises(ValueError, match="not numeric"):
        env.step(["left", "fast"])
    with pytest.raises(ValueError, match="seconds"):
        PlayerEnv(get_scenario("lane_change"), seconds=-1)
