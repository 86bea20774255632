"""The scripted human driver: low-frequency noise, determinism, personalities, curves, lag, red lights."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from controllers.base import lane_geom
from controllers.build import run_episode, scenario_episode
from controllers.human import HumanDriver, steering_noise
from sim.driver_spec import PERSONALITIES, HumanParams, personality
from sim.scenario import ObserverSpec, get_scenario, scenario_town
from sim.types import LightPhase


def _low_fraction(x: np.ndarray, f_cut: float, dt: float = 0.1) -> float:
    """Share of the signal's power (mean removed) below `f_cut` [Hz]."""
    p = np.abs(np.fft.rfft(x - x.mean())) ** 2
    f = np.fft.rfftfreq(len(x), dt)
    return float(p[(f > 0) & (f < f_cut)].sum() / p[f > 0].sum())


def _straight_drive(name: str, seed: int, seconds: float = 30.0):
    """The player alone on the multi-lane road (850 m, gentle R 400 m bends, limit 16.7 m/s)."""
    sc = get_scenario("lane_change", seed)
    sc = replace(sc, cars=(), observer=ObserverSpec(enabled=False),
                 player=replace(sc.player, personality=name, events=()))
    return run_episode(sc, seconds=seconds)


def test_steering_noise_is_low_frequency_not_white():
    for p in PERSONALITIES.values():
        x = steering_noise(p, seed=1, frames=4096)
        assert _low_fraction(x, 0.5) > 0.75
        assert 0.5 * p.steer_noise < x.std() < 1.5 * p.steer_noise
    white = np.random.default_rng(1).standard_normal(4096)
    assert _low_fraction(white, 0.5) < 0.2  # what white jitter would give


def test_steering_noise_is_deterministic_under_a_seed():
    p = PERSONALITIES["distracted"]
    assert np.array_equal(steering_noise(p, 3, 100), steering_noise(p, 3, 100))
    assert not np.array_equal(steering_noise(p, 3, 100), steering_noise(p, 4, 100))


def test_commanded_steering_is_smooth_and_seeded():
    a = _straight_drive("distracted", seed=0)
    steer = np.array([c.steer for c in a.player_commands])
    assert steer.std() > 1e-4  # the driver is not a robot
    assert _low_fraction(steer, 1.0) > 0.9
    again = _straight_drive("distracted", seed=0)
    other = _straight_drive("distracted", seed=1)
    assert again.player_commands == a.player_commands
    assert other.player_commands != a.player_commands


def test_personalities_choose_different_speeds():
    v = {n: np.mean([s.agent(0).speed for s in _straight_drive(n, 0, 20.0).snapshots[100:]]) for n in ("calm", "sporty")}
    limit = 16.7
    assert v["sporty"] > v["calm"] + 1.5
    assert 0.75 * limit < v["calm"] < 1.0 * limit
    v_other = np.mean([s.agent(0).speed for s in _straight_drive("calm", 1, 20.0).snapshots[100:]])
    assert v_other != pytest.approx(v["calm"], abs=0.05)  # the chosen speed varies per driver


def test_slows_for_curves_and_keeps_its_lane():
    res = run_episode(get_scenario("curved_road"), seconds=30.0)
    lane = scenario_town("curved_road").road_lanes(0, 1)[0]
    geom = lane_geom(res.lanemap, lane)
    player = [s.agent(0) for s in res.snapshots]
    _, s_on, d = res.lanemap.project(np.array([[a.x, a.y] for a in player]), lane_id=lane)
    kappa = np.interp(s_on, geom.s, geom.kappa)  # the lane's curvature where the car is
    v = np.array([a.speed for a in player])
    assert v[kappa > 1 / 50].max() < v[kappa < 1 / 500].max() - 1.5  # slower in the R 43 m curve
    assert (v**2 * kappa).max() < PERSONALITIES["calm"].lat_accel + 0.3
    assert np.abs(d).max() < 0.8


def test_reaction_lag_delays_what_the_driver_perceives():
    ep = scenario_episode(get_scenario("curved_road"))
    drv = ep.controllers[0]
    assert isinstance(drv, HumanDriver)
    lag = round(drv.params.reaction_s / 0.1)
    for _ in range(20):
        ep.step()
    assert drv._perceive(ep.snapshot).frame == ep.snapshot.frame - 1 - lag


def test_stops_at_red_unless_it_decides_to_run():
    sc = get_scenario("red_light_offence")
    obeying = replace(sc, red_light_run_prob=0.0, player=replace(sc.player, events=()))
    town = scenario_town("intersection")
    app = town.approach(0, "W")[0]
    for scen, runs in ((obeying, False), (sc, True)):
        res = run_episode(scen, seconds=14.0)
        stop = res.lanemap.stop_lines_on(app)[0]
        assert all(s.light_phases[stop.light_id] == LightPhase.RED for s in res.snapshots)
        passed = any(s.agent(0).lane_id not in (app, -1) for s in res.snapshots)
        assert passed == runs
        if not runs:
            assert res.snapshots[-1].agent(0).speed < 0.2


def test_red_light_run_probability_is_per_light_and_seeded():
    lm = scenario_town("intersection").lanemap
    stop = lm.stop_lines[0]
    decisions = []
    for seed in range(60):
        d = HumanDriver(PERSONALITIES["calm"], red_light_run_prob=0.3)
        d.reset(lm, 0, seed)
        decisions.append(d._runs_red(stop))
    assert 8 <= sum(decisions) <= 30
    d = HumanDriver(PERSONALITIES["calm"], red_light_run_prob=0.0)
    d.reset(lm, 0, 0)
    assert not any(d._runs_red(stop) for _ in range(50))


def test_params_validation_and_presets():
    with pytest.raises(ValueError, match="reaction_s"):
        HumanParams(reaction_s=-0.1)
    with pytest.raises(ValueError, match="wander_tau_s"):
        HumanParams(wander_tau_s=0.0)
    with pytest.raises(ValueError, match="speed_factor"):
        HumanParams(speed_factor=math.nan)
    with pytest.raises(ValueError, match="calm"):
        personality("reckless")
    with pytest.raises(ValueError, match="red_light_run_prob"):
        HumanDriver(red_light_run_prob=2.0)
    with pytest.raises(ValueError, match="route"):
        HumanDriver(route=("around",))
    assert set(PERSONALITIES) == {"calm", "sporty", "distracted"}
    assert PERSONALITIES["distracted"].reaction_s > PERSONALITIES["sporty"].reaction_s
