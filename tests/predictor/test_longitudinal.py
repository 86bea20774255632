"""Longitudinal context reasoning: IDM rollout, stop decisions at lights, leaders, pedestrians, no reversing."""

import math
from dataclasses import replace

import numpy as np
import pytest

from predictor.base import stack_tracks
from predictor.interpreter import Scene, interpret, interpret_modes
from predictor.longitudinal import (
    CAR_FRONT,
    CAR_REAR,
    LEADER_EXTEND_M,
    LEADER_HALF_WIDTH,
    OVERLAP_M,
    DriverModel,
    Leader,
    accepted_headway,
    closing_scale,
    find_leader,
    follower_pace,
    idm_rollout,
    pedestrian_stop,
    project_track,
    run_probability,
    standstill_gap,
    stops_at,
)
from predictor.ours import forward_only, no_reversal, red_crossings
from sim.lanemap import Reference
from sim.types import LightPhase, Policy
from tests.predictor.test_interpreter import history as approach
from tests.predictor.test_interpreter import intersection, straight_road

H, N = 0.1, 40


def history(v: float, accel: float = 0.0, x_end: float = 50.0, frames: int = 40) -> np.ndarray:
    """An eastbound history in lane 0 (y = -1.75) ending at x_end with speed v and constant acceleration."""
    t = (np.arange(frames) - (frames - 1)) * H
    speed = np.maximum(v + accel * t, 0.0)
    x = x_end + v * t + 0.5 * accel * t * t
    return np.stack([x, np.full(frames, -1.75), np.zeros(frames), speed], axis=1)


def straight_ref(length: float = 200.0) -> Reference:
    s = np.arange(0.0, length, 0.5)
    return Reference(Policy.FORWARD, np.stack([s, np.zeros_like(s)], axis=1), (0,), 13.9)


def test_free_road_accelerates_to_the_desired_speed_and_never_exceeds_it():
    v = idm_rollout(5.0, 0.0, N, H, lambda s: 12.0, [], None, DriverModel())
    assert np.all(np.diff(v) >= -1e-9) and v[-1] > 8.0 and v.max() <= 12.0 + 1e-6


def test_stop_target_brings_the_car_to_rest_before_it():
    m = DriverModel()
    v = idm_rollout(10.0, 0.0, 80, H, lambda s: 12.0, [40.0], None, m)
    s = np.cumsum(0.5 * (np.concatenate([[10.0], v[:-1]]) + v) * H)
    assert v[-1] < 0.3 and s[-1] + 3.5 <= 40.0 + 0.5 and np.all(v >= 0)


def test_leader_is_followed_with_a_bumper_gap():
    ref = straight_ref()
    leader_track = np.stack([30.0 + 8.0 * H * np.arange(1, N + 1), np.zeros(N)], axis=1)
    lead = find_leader(ref, {7: leader_track}, N, H)
    assert lead is not None and lead.s[0] == pytest.approx(30.8, abs=0.1)
    v = idm_rollout(12.0, 0.0, N, H, lambda s: 14.0, [], lead, DriverModel())
    s = np.cumsum(0.5 * (np.concatenate([[12.0], v[:-1]]) + v) * H)
    gap = lead.s - 1.0 - s - 3.5
    assert gap.min() > 0.5 and v[-1] < 10.0  # slows towards the leader's 8 m/s, never into it


def test_a_leader_driving_past_the_end_of_the_reference_keeps_its_speed():
    ref = straight_ref(length=50.0)
    leader_track = np.stack([30.0 + 10.0 * H * np.arange(1, N + 1), np.zeros(N)], axis=1)  # reaches x = 70 m
    lead = find_leader(ref, {7: leader_track}, N, H)
    assert lead is not None and np.all(np.isfinite(lead.s))
    assert lead.s[-1] == pytest.approx(70.0, abs=0.1) and np.allclose(lead.v, 10.0, atol=0.05)  # no phantom stop


def test_a_car_overlapping_the_ego_along_the_path_is_beside_it_not_a_leader():
    ref = straight_ref()  # the ego's rear axle at s = 0: its front bumper at 3.5 m
    t = 8.0 * H * np.arange(N)  # row k at t + (k + 1) h
    beside = np.stack([3.6 + t, np.full(N, 1.4)], axis=1)  # rear bumper at 2.6 m: overlaps the ego by 0.9 m
    assert find_leader(ref, {4: beside}, N, H) is None
    close = np.stack([5.0 + t, np.zeros(N)], axis=1)  # a queue's bumper gap of 0.5 m: followed
    lead = find_leader(ref, {4: beside, 5: close}, N, H)
    assert lead is not None and lead.s[0] == pytest.approx(5.0, abs=0.1)


def test_oncoming_car_is_not_a_leader():
    ref = straight_ref()
    oncoming = np.stack([60.0 - 10.0 * H * np.arange(1, N + 1), np.zeros(N)], axis=1)
    assert find_leader(ref, {3: oncoming}, N, H) is None


def test_the_leader_is_the_nearest_ahead_of_many_scattered_vehicles_and_stacking_changes_nothing():
    """find_leader leaves far vehicles out before projecting (a bounding box): the leader must still be the one a
    brute-force check of every vehicle picks, from the dict and from its `stack_tracks` alike."""
    rng = np.random.default_rng(5)
    s = np.arange(0.0, 80.0, 0.5)
    ref = Reference(Policy.FORWARD, np.stack([s, 6.0 * np.sin(s / 25.0)], axis=1), (0,), 13.9)
    found = 0
    for _ in range(40):
        tracks = {}
        for aid in rng.permutation(60)[:25]:
            x0 = rng.uniform(-20.0, 120.0)
            p0 = np.array([x0, 6.0 * math.sin(x0 / 25.0) + rng.normal(0.0, 3.0)])
            vel = rng.choice([-1.0, 1.0], p=[0.2, 0.8]) * rng.uniform(0.0, 12.0) * np.array([1.0, rng.normal(0, 0.1)])
            tracks[int(aid)] = p0 + vel * H * np.arange(1, rng.integers(3, N + 8))[:, None]
        tracks[99] = np.full((N, 2), np.nan)  # malformed: left out
        lead = find_leader(ref, tracks, N, H)
        stacked = stack_tracks(tracks, N)
        assert 99 not in stacked.ids and list(stacked.ids) == sorted(k for k in tracks if k != 99)
        again = find_leader(ref, stacked, N, H)
        assert (lead is None) == (again is None)
        # brute force, every vehicle projected: the smallest first-point arc length among those within the half
        # width of the line, ahead of the ego (not beside it) and not oncoming
        tail = (ref.points[-1] - ref.points[-2]) / np.linalg.norm(ref.points[-1] - ref.points[-2])
        pts = np.vstack([ref.points, ref.points[-1] + LEADER_EXTEND_M * tail])
        cs, best = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]), None
        for aid, tr in zip(stacked.ids, stacked.points):
            sa, la = project_track(pts, cs, tr)
            if la[0] < LEADER_HALF_WIDTH and CAR_REAR + CAR_FRONT - OVERLAP_M <= sa[0] < cs[-2] - 1.0 \
                    and sa[-1] >= sa[0] - 1.0 and (best is None or sa[0] < best[0]):
                best = (sa[0], aid)
        assert (lead is None) == (best is None)
        if lead is not None:
            found += 1
            assert lead.s[0] == pytest.approx(best[0], abs=1e-9)
            assert np.array_equal(lead.s, again.s) and np.array_equal(lead.v, again.v)
    assert found >= 10  # the scenes do have leaders


def test_stack_tracks_fast_path_equals_the_per_track_path():
    rng = np.random.default_rng(2)
    same = {k: rng.normal(size=(30, 2)) for k in (4, 1, 9)}
    same[9][3, 1] = np.inf
    mixed = {**same, 7: rng.normal(size=(12, 2)).tolist()}  # a list: the per-track path
    for n in (20, 30, 45):
        a, b = stack_tracks(same, n), stack_tracks(mixed, n)
        assert list(a.ids) == [1, 4] and list(b.ids) == [1, 4, 7] and a.points.shape == (2, n, 2)
        assert np.array_equal(a.points, b.points[:2])
        assert np.array_equal(a.points[1, : min(n, 30)], same[4][:n]) and np.all(a.points[1, 30:] == same[4][-1])
    assert stack_tracks({}, 10).points.shape == (0, 10, 2)
    assert list(stack_tracks({3: np.zeros((1, 2))}, 10).ids) == [] and list(stack_tracks({3: np.zeros((1, 2))}, 10,
                                                                                         min_rows=1).ids) == [3]


@pytest.mark.parametrize("phase", [LightPhase.RED, LightPhase.AMBER])
def test_stop_decision_is_velocity_dependent(phase):
    m = DriverModel()
    assert stops_at(60.0, 10.0, -1.0, phase, m)  # far and braking: stops
    assert not stops_at(5.0, 14.0, 0.0, phase, m)  # 20 m/s^2 to stop: goes through


def test_a_car_that_does_not_brake_close_to_a_red_line_is_predicted_to_run_it():
    m = DriverModel()
    gap, v = 35.0, 14.0  # needs 2.8 m/s^2 > run_decel
    assert not stops_at(gap, v, 0.0, LightPhase.RED, m)
    assert stops_at(gap, v, -2.5, LightPhase.RED, m)


def test_run_probability_weighs_the_measured_braking_against_the_prior():
    m = DriverModel(run_prior=0.05, run_sigma=1.0)
    far = run_probability(150.0, 10.0, 0.0, LightPhase.RED, m)  # needs 0.33 m/s^2: hardly any evidence
    assert far == pytest.approx(0.05, abs=0.02)
    gaps = [80.0, 60.0, 45.0, 35.0]  # closer and closer without braking: more and more likely to run
    p = [run_probability(g, 14.0, 0.0, LightPhase.RED, m) for g in gaps]
    assert all(a < b for a, b in zip(p, p[1:])) and p[-1] > 0.5
    braking = [run_probability(45.0, 14.0, a, LightPhase.RED, m) for a in (0.0, -1.0, -2.0, -3.0)]
    assert all(a > b for a, b in zip(braking, braking[1:])) and braking[-1] < 0.05
    assert run_probability(3.0, 14.0, -3.0, LightPhase.RED, m) == 1.0  # beyond stop_decel_max: through
    assert run_probability(20.0, 0.2, 0.0, LightPhase.RED, m) == 0.0  # standing: stays
    assert run_probability(10.0, 10.0, 0.0, LightPhase.AMBER, m) == 1.0  # AMBER, too close to stop comfortably
    assert run_probability(150.0, 10.0, 0.0, LightPhase.AMBER, m) == pytest.approx(far)  # else weighed as on RED
    assert run_probability(150.0, 10.0, 0.0, LightPhase.AMBER, DriverModel()) == 0.0  # prior 0: AMBER stops
    with pytest.raises(ValueError, match="DriverModel.run_prior"):
        DriverModel(run_prior=1.0)


def test_a_car_that_may_run_a_red_line_gets_a_stopping_and_a_running_mode():
    lm = straight_road(red_at=90.0)
    hist = history(14.0, x_end=45.0)  # 45 m before the line at 14 m/s, not braking
    scene = Scene(light_phases=(LightPhase.RED,), model=DriverModel(run_prior=0.05, run_sigma=1.0))
    p_run = run_probability(90.0 - 45.0 - 3.5, 14.0, 0.0, LightPhase.RED, scene.model)
    assert 0.05 < p_run < 0.95
    modes = interpret_modes(lm, hist, None, scene=scene, max_modes=1)
    assert [m.policy for m in modes] == [Policy.FORWARD, Policy.FORWARD]
    stop, run = modes
    assert stop.stop_ids == (0,) and run.stop_ids == ()
    assert stop.weight == pytest.approx(1.0 - p_run) and run.weight == pytest.approx(p_run)
    assert stop.guess[-1, 0] + 3.5 <= 90.5 and run.guess[-1, 0] > 100.0
    gated = interpret_modes(lm, hist, None, scene=scene, gate=True, max_modes=1)  # one mode: the likelier branch
    assert len(gated) == 1 and gated[0].stop_ids == ((0,) if p_run < 0.5 else ())
    hard = interpret_modes(lm, hist, None, scene=Scene(light_phases=(LightPhase.RED,)), max_modes=1)
    assert len(hard) == 1  # run_prior 0: the hard rule, no split


def test_a_car_not_braking_for_a_pedestrian_on_its_path_may_drive_on():
    lm = straight_road()
    ped = np.stack([np.full(N + 1, 40.0), 5.0 - 1.4 * H * np.arange(N + 1)], axis=1) + np.array([40.0, -1.75])
    scene = Scene(pedestrians={100: ped}, model=DriverModel(run_prior=0.1, run_sigma=1.5))
    cruising = interpret_modes(lm, history(10.0), None, scene=scene, max_modes=1)
    assert len(cruising) == 2 and sum(m.weight for m in cruising) == pytest.approx(1.0)
    stop, go = cruising
    assert stop.speeds[-1] < 3.0 and go.speeds[-1] > 8.0 and 0.05 < go.weight < 0.95
    braking = interpret_modes(lm, history(10.0, accel=-2.5), None, scene=scene, max_modes=1)
    assert sum(m.weight for m in braking if m.speeds[-1] > 5.0) < go.weight  # braking is evidence of the stop
    no_prior = interpret_modes(lm, history(10.0), None, scene=Scene(pedestrians={100: ped}), max_modes=1)
    assert len(no_prior) == 1 and no_prior[0].speeds[-1] < 3.0  # run_prior 0: always stops


def test_interpreter_stops_at_a_red_line_and_drives_through_green():
    lm = straight_road(red_at=90.0)
    hist = history(10.0, accel=-1.0)
    red = interpret(lm, hist, None, scene=Scene(light_phases=(LightPhase.RED,)))
    green = interpret(lm, hist, None, scene=Scene(light_phases=(LightPhase.GREEN,)))
    assert red.stop_ids == (0,) and green.stop_ids == ()
    assert red.guess[-1, 0] + 3.5 <= 90.5 and green.guess[-1, 0] > 90.0


def test_pedestrian_on_the_path_makes_the_car_stop():
    ref = straight_ref()
    ped = np.stack([np.full(N + 1, 40.0), 5.0 - 1.4 * H * np.arange(N + 1)], axis=1)  # walking into the road
    s = pedestrian_stop(ref, {100: ped}, H)
    assert s == pytest.approx(40.0, abs=1.0)
    assert math.isinf(pedestrian_stop(ref, {100: ped + np.array([0.0, 30.0])}, H))
    lm = straight_road()
    ahead = ped + np.array([40.0, -1.75])  # crossing 30 m ahead of the car at x = 50
    it = interpret(lm, history(10.0), None, scene=Scene(pedestrians={100: ahead}))
    assert it.speeds[-1] < 3.0 and np.all(np.diff(it.speeds) <= 1e-9) and it.guess[-1, 0] + 3.5 < 79.0


def test_forward_only_removes_backward_steps():
    guess = np.stack([np.linspace(1.0, 10.0, 10), np.zeros(10)], axis=1)
    pts = guess.copy()
    pts[5, 0] = pts[3, 0] - 1.0  # a step back
    out, fixed = forward_only(pts, guess, np.array([0.0, 0.0, 0.0, 10.0]))
    assert fixed == 1 and np.all(np.diff(np.concatenate([[0.0], out[:, 0]])) >= -1e-12)


def test_the_point_forecast_never_steps_back_against_its_own_previous_step():
    t = np.linspace(0.1, 4.0, 40)
    pts = np.stack([8.0 * t - 0.5 * np.maximum(t - 2.0, 0.0) ** 2 * 8.0, np.zeros(40)], axis=1)  # east, slowing
    pts[30:] = pts[29] + np.array([-0.1, 0.02]) * np.arange(1, 11)[:, None]  # the mean of modes drifting back
    state = np.array([0.0, 0.0, math.pi, 8.0])  # the first step is not judged (the tracked heading may be off)
    out = no_reversal(pts, state)
    steps = np.diff(out, axis=0)
    unit = steps[:-1] / np.maximum(np.linalg.norm(steps[:-1], axis=1, keepdims=True), 1e-9)
    assert np.all(np.sum(steps[1:] * unit, axis=1) >= -1e-9)
    assert np.array_equal(out[:30], pts[:30]) and np.allclose(out[30:, 0], pts[29, 0], atol=1e-3)  # sideways kept
    assert np.allclose(out[-1, 1] - out[29, 1], 0.2)
    assert np.array_equal(no_reversal(pts[:30], state), pts[:30])  # a forward forecast is left as it is


def test_driver_model_rejects_bad_values():
    with pytest.raises(ValueError, match="DriverModel.a_max"):
        DriverModel(a_max=-1.0)


def test_yield_guess_does_not_stop_a_car_measured_to_run_the_light():
    lm = straight_road(red_at=90.0)
    runner = history(14.0, x_end=60.0)  # 30 m before the line at 14 m/s, not braking: needs 3.9 m/s^2
    yield_probs = np.eye(6)[Policy.YIELD]
    it = interpret(lm, runner, yield_probs, scene=Scene(light_phases=(LightPhase.RED,)))
    assert it.stop_ids == () and it.guess[-1, 0] > 100.0
    braking = history(14.0, accel=-3.5, x_end=60.0)
    it = interpret(lm, braking, yield_probs, scene=Scene(light_phases=(LightPhase.RED,)))
    assert it.stop_ids == (0,) and it.guess[-1, 0] + 3.5 < 90.5


def test_desired_speed_blends_the_limit_with_the_vehicles_own_pace():
    lm = straight_road()  # limit 13.9 m/s
    steady = history(9.0)
    own = interpret(lm, steady, None, scene=Scene(model=DriverModel(limit_weight=1e-6)))
    limit = interpret(lm, steady, None, scene=Scene(model=DriverModel(limit_weight=1.0)))
    assert np.allclose(own.speeds, 9.0, atol=0.05) and limit.speeds[-1] > 11.0



def test_a_car_speeding_up_is_pulled_towards_the_limit_not_held_at_its_pace():
    lm = straight_road()  # limit 13.9 m/s
    rising = history(6.0, accel=2.0)
    m = DriverModel(limit_weight=0.5, cruise_factor=1.0, a_max=2.0, accel_tau_s=0.25)
    blend = interpret(lm, rising, None, scene=Scene(model=m)).speeds[-1]
    pulled = interpret(lm, rising, None, scene=Scene(model=replace(m, pace_accel=2.0))).speeds[-1]
    assert blend < 11.0 < pulled <= 13.9 + 1e-6  # the blend stops halfway between its pace and the limit
    steady = history(9.0)
    assert interpret(lm, steady, None, scene=Scene(model=replace(m, pace_accel=2.0))).speeds[-1] == pytest.approx(
        interpret(lm, steady, None, scene=Scene(model=m)).speeds[-1])  # not speeding up: the blend as before


def test_a_car_that_has_only_waited_takes_the_limit_as_its_pace():
    lm = straight_road()  # limit 13.9 m/s
    m = DriverModel(limit_weight=0.5, cruise_factor=1.0, a_max=2.0, accel_tau_s=0.25)
    on = replace(m, pace_min_speed=2.0)
    waiting = history(0.0, x_end=100.0)  # stood for its whole history: no pace of its own measured
    blend = interpret(lm, waiting, None, n=80, scene=Scene(model=m)).speeds
    limit = interpret(lm, waiting, None, n=80, scene=Scene(model=on)).speeds
    # The blend with the "own pace" of a standing car (1 m/s) halves the target (7.45 m/s); with the limit as the
    # target the car keeps accelerating past it.
    assert blend.max() <= 7.45 + 1e-6 < limit[-1] <= 13.9 + 1e-6 and np.all(limit >= blend - 1e-9)
    steady = history(9.0)  # has a measured pace: unchanged
    assert np.array_equal(interpret(lm, steady, None, scene=Scene(model=on)).speeds,
                          interpret(lm, steady, None, scene=Scene(model=m)).speeds)


def test_a_car_speeding_up_shows_its_desired_speed_through_the_idm():
    lm = straight_road()  # limit 13.9 m/s
    m = DriverModel(limit_weight=0.5, cruise_factor=0.73, a_max=2.4, accel_tau_s=0.25)  # limit target 10.1 m/s
    on = replace(m, idm_pace=0.9)
    rising = history(11.0, accel=1.8)  # already above the limit target and still speeding up
    off_v = interpret(lm, rising, None, n=60, scene=Scene(model=m)).speeds
    on_v = interpret(lm, rising, None, n=60, scene=Scene(model=on)).speeds
    # Without the inversion the blend holds it at about its speed; 1.8 of 2.4 m/s^2 says its own pace is
    # 11 / 0.25^(1/4) = 15.6 m/s, and the blend with the limit target (about 12.9 m/s) is approached from below.
    assert off_v[-1] < 11.6 < 12.5 < on_v[-1] <= 11.0 / 0.25 ** 0.25 + 1e-6 and np.all(on_v >= off_v - 1e-9)
    assert np.array_equal(interpret(lm, history(9.0), None, scene=Scene(model=on)).speeds,
                          interpret(lm, history(9.0), None, scene=Scene(model=m)).speeds)  # steady: unchanged
    braking = history(9.0, accel=-1.0)
    assert np.array_equal(interpret(lm, braking, None, scene=Scene(model=on)).speeds,
                          interpret(lm, braking, None, scene=Scene(model=m)).speeds)
    with pytest.raises(ValueError, match="idm_pace"):
        DriverModel(idm_pace=1.0)


def test_curve_envelope_of_a_short_finely_sampled_reference():
    from predictor.interpreter import curve_envelope

    pts = np.stack([np.linspace(0.0, 1.0, 6), np.zeros(6)], axis=1)  # 6 points 0.2 m apart: a 4 m window is wider
    cs, env = curve_envelope(pts)
    assert cs.shape == env.shape == (6,)


def test_a_fast_car_is_not_pulled_down_by_a_low_or_defaulted_limit():
    # A highway car at 35 m/s on a road whose (e.g. defaulted) limit is 13.9 m/s keeps its speed when not braking.
    lm = straight_road()
    it = interpret(lm, history(35.0, x_end=20.0), None, scene=Scene(model=DriverModel(limit_weight=1.0)))
    assert np.all(it.speeds > 34.5)
    braking = interpret(lm, history(35.0, accel=-3.0, x_end=20.0), None, scene=Scene(model=DriverModel(limit_weight=1.0)))
    assert braking.speeds[-1] < 30.0  # a braking car still slows towards the limit


def test_in_traffic_the_limit_does_not_pull_a_steady_follower():
    # A steady car 15 m behind a leader at its own speed keeps its pace; on a free road the limit pulls it up.
    lm = straight_road()
    model = DriverModel(limit_weight=1.0, free_headway_s=3.0)
    steady = history(9.0)
    lead = {7: np.stack([50.0 + 28.0 + 9.0 * H * np.arange(1, N + 1), np.full(N, -1.75)], axis=1)}  # 23.5 m gap
    follow = interpret(lm, steady, None, scene=Scene(vehicles=lead, model=model))
    free = interpret(lm, steady, None, scene=Scene(model=model))
    assert follow.speeds.max() < 9.2 and free.speeds[-1] > 11.0
    accelerating = interpret(lm, history(9.0, accel=1.5), None, scene=Scene(vehicles=lead, model=replace_accel(model)))
    assert accelerating.speeds[5] > 9.0


def replace_accel(model: DriverModel) -> DriverModel:
    import dataclasses

    return dataclasses.replace(model, limit_accel=1.0)


def test_a_stop_target_younger_than_the_reaction_time_gives_no_evidence():
    m = DriverModel(run_prior=0.1, run_sigma=1.5, reaction_s=1.0)
    old = run_probability(35.0, 14.0, 0.0, LightPhase.RED, m)  # not braking although it should: likely to run
    fresh = run_probability(35.0, 14.0, 0.0, LightPhase.RED, m, age=0.4)  # the light has just turned
    assert old > 0.3 and fresh == pytest.approx(0.1)
    assert run_probability(35.0, 14.0, 0.0, LightPhase.RED, m, age=1.0) == pytest.approx(old)
    assert run_probability(3.0, 14.0, 0.0, LightPhase.RED, m, age=0.0) == 1.0  # too close to stop: through anyway
    assert run_probability(35.0, 14.0, 0.0, LightPhase.RED, DriverModel(run_prior=0.1, run_sigma=1.5), age=0.0) == old
    lm = straight_road()
    ped = np.stack([np.full(N + 1, 40.0), 5.0 - 1.4 * H * np.arange(N + 1)], axis=1) + np.array([40.0, -1.75])
    go_weight = {}
    for age in (0.3, math.inf):
        scene = Scene(pedestrians={100: ped}, model=m, pedestrian_ages={100: age})
        modes = interpret_modes(lm, history(12.0, x_end=50.0), None, scene=scene, max_modes=1)
        go_weight[age] = sum(x.weight for x in modes if x.speeds[-1] > 8.0)
    assert go_weight[0.3] == pytest.approx(0.1) and go_weight[math.inf] > 0.3  # just stepped out: likely stops


def test_a_steady_follower_keeps_the_gap_it_is_measured_to_accept():
    m = DriverModel(a_max=2.4, b_comf=2.45, headway_s=1.5, s0=0.5, headway_min_s=0.3)
    v, gap = 12.0, 9.0  # 0.75 s behind its leader, both at 12 m/s, not braking
    t = accepted_headway(v, 0.0, gap, 0.0, 15.0, m)
    assert 0.3 <= t < 1.5
    leader = Leader(s=4.5 + gap + v * H * np.arange(1, N + 1), v=np.full(N, v))
    calibrated = idm_rollout(v, 0.0, N, H, lambda s: 15.0, [], leader, m, t)
    fixed = idm_rollout(v, 0.0, N, H, lambda s: 15.0, [], leader, m)
    assert abs(calibrated[9] - v) < 0.5 < v - fixed[9]  # with the fixed 1.5 s it would fall back at once
    assert accepted_headway(v, 0.0, gap, 3.0, 15.0, m) == 1.5  # closing in: no evidence of an accepted gap
    assert accepted_headway(v, 0.0, gap, 0.0, 15.0, DriverModel(headway_s=1.5)) == 1.5  # off by default
    assert accepted_headway(v, 0.0, 40.0, 0.0, 15.0, m) == 1.5  # a long gap never lengthens the headway
    assert accepted_headway(v, 0.0, 1.0, 0.0, 15.0, m) == 0.3  # never below headway_min_s


def test_a_late_braker_closing_in_is_predicted_to_brake_later_and_never_to_hit_or_reverse():
    m = DriverModel(a_max=2.4, b_comf=2.45, headway_s=1.08, s0=0.25, headway_min_s=0.3, closing_scale_min=0.3)
    v, dv, gap = 28.0, 3.0, 35.0  # 3 m/s faster than its leader, 35 m behind it, not braking (a0 = 0)
    c = closing_scale(v, 0.0, gap, dv, 30.0, m)
    assert 0.3 <= c < 1.0
    n = 150  # 15 s: long enough to settle behind the leader
    leader = Leader(s=4.5 + gap + (v - dv) * H * np.arange(1, n + 1), v=np.full(n, v - dv))
    late = idm_rollout(v, 0.0, n, H, lambda s: 30.0, [], leader, m, leader_scale=c)
    early = idm_rollout(v, 0.0, n, H, lambda s: 30.0, [], leader, m)
    assert abs(late[4] - v) < 0.3 < v - early[4]  # the model's own gap brakes at once; the measured pace does not
    assert abs(late[-1] - (v - dv)) < 0.5 and np.all(late >= 0.0)  # it brakes to the leader's speed in the end
    s_late = np.cumsum(0.5 * (np.r_[v, late[:-1]] + late) * H)
    assert np.all(leader.s - CAR_REAR - s_late - CAR_FRONT > 2.0)  # never into the leader
    # braking as hard as the model asks (or harder), steady followers, falling back, slow cars, off: the model's gap
    assert closing_scale(v, -5.0, gap, dv, 30.0, m) == 1.0
    assert closing_scale(v, 0.0, gap, 1.0, 30.0, m) == 1.0 and closing_scale(v, 0.0, gap, -3.0, 30.0, m) == 1.0
    assert closing_scale(1.5, 0.0, 5.0, dv, 30.0, m) == 1.0 and closing_scale(v, 0.0, math.inf, dv, 30.0, m) == 1.0
    assert closing_scale(v, 0.0, gap, dv, 30.0, replace(m, closing_scale_min=0.0)) == 1.0
    assert closing_scale(v, 2.0, 5.0, dv, 30.0, m) == 0.3  # never below closing_scale_min
    assert np.array_equal(idm_rollout(v, 0.0, n, H, lambda s: 30.0, [], leader, m, leader_scale=1.0), early)
    with pytest.raises(ValueError, match="closing_scale_min"):
        DriverModel(closing_scale_min=1.5)


def _road(limit: float | None):
    """The straight test road, or (with `limit` [m/s]) one 300 m lane of that speed limit."""
    from tests.predictor.test_interpreter import _lane, _line

    if limit is None:
        return straight_road()
    return type(straight_road())([_lane(0, _line(0, -1.75, 300, -1.75), speed_limit=limit)], name="fast")


def test_the_late_braker_calibration_is_for_fast_roads_only():
    on = DriverModel(a_max=2.4, b_comf=2.45, headway_s=1.08, s0=0.25, headway_min_s=0.3, closing_scale_min=0.3)
    off = replace(on, closing_scale_min=0.0)
    lead = {7: np.stack([50.0 + 4.5 + 35.0 + 25.0 * H * np.arange(1, N + 1), np.full(N, -1.75)], axis=1)}
    hist = history(28.0, x_end=50.0)  # 3 m/s faster than the leader 35 m ahead, not braking
    fast = {m.closing_scale_min: interpret(_road(30.0), hist, None, scene=Scene(vehicles=lead, model=m)).speeds
            for m in (on, off)}
    assert abs(fast[0.3][4] - 28.0) < 0.3 < 28.0 - fast[0.0][4]
    town = [interpret(_road(None), hist, None, scene=Scene(vehicles=lead, model=m)).speeds for m in (on, off)]
    assert np.array_equal(town[0], town[1])  # a town street's limit: the model's own gap
    # In slow traffic on the same fast road (a queue: below hold_fast_limit) a follower that has not braked yet has
    # mostly not reacted yet: the model's own gap (simulated queues of drivers with reaction times, highway_jam_reactive).
    slow_lead = {7: np.stack([50.0 + 4.5 + 12.0 + 9.0 * H * np.arange(1, N + 1), np.full(N, -1.75)], axis=1)}
    queue = [interpret(_road(30.0), history(12.0, x_end=50.0), None, scene=Scene(vehicles=slow_lead, model=m)).speeds
             for m in (on, off)]
    assert np.array_equal(queue[0], queue[1]) and queue[1][9] < 11.0


def test_a_standing_follower_keeps_the_standstill_gap_it_stands_at():
    m = DriverModel(s0=2.0, stand_calibrate_speed=1.0)
    gap = 6.0  # [m] bumper gap behind a standing leader
    leader = Leader(s=np.full(N, 4.5 + gap), v=np.zeros(N))

    def travel(v0, s0):
        v = idm_rollout(v0, 0.0, N, H, lambda s: 12.0, [], leader, m, leader_s0=s0)
        return float(np.sum(0.5 * (np.concatenate([[v0], v[:-1]]) + v) * H))

    assert standstill_gap(0.0, 0.0, gap, m) == pytest.approx(gap)  # at rest: the gap it chose
    assert standstill_gap(0.0, 1.2, gap, m) < gap  # starting to move: accepts less
    assert standstill_gap(0.0, 0.0, 30.0, m) == 10.0  # never more than a queue's gap
    assert standstill_gap(5.0, 0.0, gap, m) == 2.0  # moving: the model's s0
    assert standstill_gap(0.0, 0.0, gap, replace(m, stand_calibrate_speed=0.0)) == 2.0  # off: s0
    assert travel(0.0, standstill_gap(0.0, 0.0, gap, m)) < 0.05  # stays where it stands
    assert 2.5 < travel(0.0, None) <= gap - 2.0 + 0.1  # uncalibrated: closes up towards s0
    moving_off = Leader(s=4.5 + gap + 0.5 * 1.5 * (H * np.arange(1, N + 1)) ** 2, v=1.5 * H * np.arange(1, N + 1))
    v = idm_rollout(0.0, 0.0, N, H, lambda s: 12.0, [], moving_off, m, leader_s0=gap)
    assert v[-1] > 1.0 and np.all(v >= 0)  # the queue moves off: so does the follower


def test_a_hard_brake_at_speed_with_nothing_in_view_is_carried_on():
    m = DriverModel(accel_tau_s=0.25, hard_brake=3.0, hard_brake_tau_s=4.0, hard_brake_speed=10.0)
    off = replace(m, hard_brake=0.0)
    carried = idm_rollout(30.0, -5.0, N, H, lambda s: 30.0, [], None, m)
    faded = idm_rollout(30.0, -5.0, N, H, lambda s: 30.0, [], None, off)
    assert carried[19] < 30.0 - 5.0 < faded[19] and np.all(np.diff(carried[:10]) < 0)  # still braking after 1 s
    assert np.all(carried >= 0.0)
    slow = (idm_rollout(6.0, -5.0, N, H, lambda s: 10.0, [], None, m), idm_rollout(6.0, -5.0, N, H, lambda s: 10.0, [], None, off))
    assert np.array_equal(*slow)  # a slow car braking hard: stopping or turning, left to the context
    mild = (idm_rollout(30.0, -2.0, N, H, lambda s: 30.0, [], None, m), idm_rollout(30.0, -2.0, N, H, lambda s: 30.0, [], None, off))
    assert np.array_equal(*mild)  # within the tracker's noise at speed: faded as before
    leader = Leader(s=4.5 + 40.0 + 25.0 * H * np.arange(1, N + 1), v=np.full(N, 25.0))
    assert np.array_equal(idm_rollout(30.0, -5.0, N, H, lambda s: 30.0, [], leader, m),
                          idm_rollout(30.0, -5.0, N, H, lambda s: 30.0, [], leader, off))  # explained by the leader


def test_a_left_turn_waits_for_oncoming_traffic_then_goes():
    lm = intersection()
    hist = approach(-15.0, -1.75, 2.0, accel=-0.5)  # rolling up to the junction entry (x = -10)
    left = np.zeros(6)
    left[Policy.TURN_LEFT] = 1.0
    m = DriverModel(gap_accept_s=5.0, a_max=2.5)
    steps = np.arange(1, N + 1)[:, None] * H
    oncoming = {7: np.array([20.0, 1.75]) + steps * np.array([-10.0, 0.0])}  # westbound, past the junction in 3 s
    departing = {7: np.array([-15.0, 1.75]) + steps * np.array([-10.0, 0.0])}  # already past: heading away
    waits = interpret(lm, hist, left, scene=Scene(vehicles=oncoming, model=m))
    goes = interpret(lm, hist, left, scene=Scene(vehicles=departing, model=m))
    off = interpret(lm, hist, left, scene=Scene(vehicles=oncoming, model=replace(m, gap_accept_s=0.0)))
    assert waits.policy == goes.policy == Policy.TURN_LEFT
    assert waits.speeds[19] < 1.0 < goes.speeds[19]  # still waiting after 2 s while the oncoming car passes
    assert waits.speeds[-1] > 1.0  # then it turns
    assert np.allclose(off.speeds, goes.speeds)  # gap_accept_s 0: left turns never wait
    from predictor.longitudinal import left_turn_wait

    ref = waits.reference
    alone = left_turn_wait(lm, ref, oncoming, N, H, m).s
    short = left_turn_wait(lm, ref, {8: oncoming[7][:10]}, N, H, m).s  # a track of 10 steps blocks those steps only
    assert np.isfinite(alone[:10]).all() and np.array_equal(short[:10], alone[:10]) and np.isinf(short[10:]).all()
    mixed = left_turn_wait(lm, ref, {**departing, 8: oncoming[7][:10], 9: oncoming[7] + [0.0, 60.0]}, N, H, m).s
    assert np.array_equal(mixed, short)  # the departing and the far car block nothing; tracks judged together


def test_a_whole_approach_without_braking_is_stronger_evidence_of_running_than_one_moment():
    from predictor.interpreter import approach_samples

    v = 10.0
    hist = np.column_stack([v * 0.1 * np.arange(40), np.zeros(40), np.zeros(40), np.full(40, v)])
    past = approach_samples(hist)
    assert [p[0] for p in past] == [1.0, 2.0, 3.0]  # whole seconds back with a full trend window before them
    assert [p[1] for p in past] == pytest.approx([10.0, 20.0, 30.0]) and all(p[3] == pytest.approx(0.0) for p in past)
    m = DriverModel(run_prior=0.1, run_sigma=1.5, reaction_s=1.0, approach_evidence=1.0)
    now = run_probability(40.0, v, 0.0, LightPhase.RED, replace(m, approach_evidence=0.0), past=past)
    assert now == pytest.approx(run_probability(40.0, v, 0.0, LightPhase.RED, m))  # no past: the current evidence
    kept = run_probability(40.0, v, 0.0, LightPhase.RED, m, past=past)
    assert kept > now  # kept its speed for 3 s towards the red line
    braked = tuple((b, d, vb, -v * v / (2 * (40.0 + d))) for b, d, vb, _ in past)
    assert run_probability(40.0, v, 0.0, LightPhase.RED, m, past=braked) < now  # it was braking for the line before
    # A light red for 2.5 s: only the moment 1 s back had seen it for the reaction time.
    young = run_probability(40.0, v, 0.0, LightPhase.RED, m, age=2.5, past=past)
    assert now < young < kept
    assert young == pytest.approx(run_probability(40.0, v, 0.0, LightPhase.RED, m, past=past[:1]))


def test_a_slow_car_with_nothing_in_view_to_explain_its_pace_keeps_it():
    lm = straight_road()
    m = DriverModel(accel_tau_s=0.25, a_max=2.4, hold_speed=2.0)
    off = replace(m, hold_speed=0.0)
    creeping = history(1.0, x_end=100.0)
    held = interpret(lm, creeping, None, scene=Scene(model=m))
    pulled = interpret(lm, creeping, None, scene=Scene(model=off))
    assert np.allclose(held.speeds, 1.0, atol=1e-6) and pulled.speeds[-1] > 5.0  # held at its pace, not the limit's
    starting = history(1.0, accel=1.0, x_end=100.0)  # measured speeding up: a start-up, which the limit explains
    assert np.array_equal(interpret(lm, starting, None, scene=Scene(model=m)).speeds,
                          interpret(lm, starting, None, scene=Scene(model=off)).speeds)
    red = straight_road(red_at=110.0)  # a stop line in reach explains it (waiting, or starting on green)
    green = Scene(model=m, light_phases=(LightPhase.GREEN,))
    assert np.array_equal(interpret(red, creeping, None, scene=green).speeds,
                          interpret(red, creeping, None, scene=replace(green, model=off)).speeds)
    fast = history(8.0, x_end=100.0)
    assert np.array_equal(interpret(lm, fast, None, scene=Scene(model=m)).speeds,
                          interpret(lm, fast, None, scene=Scene(model=off)).speeds)


def test_on_a_fast_road_a_slow_car_with_nothing_in_view_keeps_its_pace_in_town_it_speeds_up():
    from sim.lanemap import LaneMap

    town = straight_road()  # 13.9 m/s
    highway = LaneMap([replace(ln, speed_limit=27.8) for ln in town.lanes], name="fast")
    m = DriverModel(accel_tau_s=0.25, a_max=2.4, hold_speed=2.0, hold_speed_fast=15.0, hold_fast_limit=20.0)
    off = replace(m, hold_speed_fast=0.0)
    queued = history(8.0, x_end=100.0)  # 8 m/s, steady, nothing ahead
    held = interpret(highway, queued, None, scene=Scene(model=m))
    assert np.allclose(held.speeds, 8.0, atol=1e-6)  # congestion out of view holds it
    assert interpret(highway, queued, None, scene=Scene(model=off)).speeds[-1] > 9.0  # before: pulled towards the limit
    assert np.array_equal(interpret(town, queued, None, scene=Scene(model=m)).speeds,
                          interpret(town, queued, None, scene=Scene(model=off)).speeds)  # a town street: unchanged
    fast = history(18.0, x_end=100.0)  # faster than hold_speed_fast: the limit's pull as before
    assert np.array_equal(interpret(highway, fast, None, scene=Scene(model=m)).speeds,
                          interpret(highway, fast, None, scene=Scene(model=off)).speeds)
    starting = history(8.0, accel=1.0, x_end=100.0)  # measured speeding up: not held
    assert np.array_equal(interpret(highway, starting, None, scene=Scene(model=m)).speeds,
                          interpret(highway, starting, None, scene=Scene(model=off)).speeds)


# ------------------------------------------------------------------------------------------ signal timing (SPaT)
def test_time_to_green_agrees_with_the_phase_sequence():
    from sim.lanes import TrafficLight

    for lt in (TrafficLight(0, (0.0, 0.0)), TrafficLight(1, (0.0, 0.0), green_s=7.5, amber_s=2.0, red_s=11.3, offset_s=4.2)):
        for step in range(0, 400, 7):
            t = lt.time_to_green(step)
            k = round(t / 0.1)
            assert t >= 0 and abs(t - 0.1 * k) < 1e-6 and (t == 0) == (lt.phase(step) == LightPhase.GREEN)
            assert lt.phase(step + k) == LightPhase.GREEN and all(lt.phase(step + j) != LightPhase.GREEN for j in range(k))
    assert math.isinf(TrafficLight(2, (0.0, 0.0), green_s=0.0).time_to_green(5))


def test_a_stop_target_released_at_green_holds_until_then_and_the_car_sets_off_after():
    m = DriverModel()
    held = idm_rollout(0.0, 0.0, N, H, lambda s: 12.0, [6.0], None, m)
    released = idm_rollout(0.0, 0.0, N, H, lambda s: 12.0, [6.0], None, m, releases=[2.0])
    assert held.max() < 0.5  # standing 2.5 m behind the line: it stays
    assert np.all(released[:20] == held[:20]) and released[-1] > 2.0  # the same until 2 s, then it pulls away


def test_with_the_signal_timing_a_car_at_a_red_line_sets_off_when_it_turns_green():
    from predictor.base import PredictContext
    from predictor.ours import OursPredictor

    lm = straight_road(red_at=90.0)  # light 0: green 12 s, amber 3 s, red 15 s
    hist = history(0.0, x_end=86.0)  # standing 0.5 m behind the line (front bumper)
    frame = 285  # 28.5 s into the cycle: RED, GREEN in 1.5 s
    assert lm.lights[0].phase(frame) == LightPhase.RED and lm.lights[0].time_to_green(frame) == pytest.approx(1.5)
    ctx = PredictContext(lanemap=lm, frame=frame, light_phases=(LightPhase.RED,))
    driver = DriverModel(a_max=3.0)
    spat = OursPredictor(driver=driver).predict(hist, N, ctx)
    phases_only = OursPredictor(driver=driver, use_spat=False).predict(hist, N, ctx)
    assert OursPredictor(use_spat=False).name == "ours_no_spat"
    assert np.abs(phases_only.points[:, 0] - 86.0).max() < 0.6  # held at the line all along
    go = np.hypot(*(spat.points - hist[-1, :2]).T)
    assert go[14] < 0.6 and spat.points[-1, 0] > 91.0  # still at 1.5 s (green) + reaction; past the line at 4 s
    assert spat.info["red_crossings"] == []  # it crosses on green: no red-light warning
    lines = (np.array([[90.0, -1.75]]), np.array([[1.0, 0.0]]), (0,))
    assert red_crossings(lines, lm, (LightPhase.RED,), hist[-1], spat.points, H)  # without the timing it would be one


def test_a_follower_held_back_by_a_slower_leader_is_predicted_at_the_pace_its_acceleration_shows():
    m = DriverModel(a_max=2.4, b_comf=2.45, headway_s=1.08, s0=0.25, headway_min_s=0.3, follow_pace=0.9)
    v, dv, gap = 25.0, 2.0, 60.0  # 2 m/s faster than its leader, 60 m (2.4 s) behind it, not braking (a0 = 0)
    vd = follower_pace(v, 0.0, gap, dv, 33.0, m)
    s_star = m.s0 + v * m.headway_s + v * dv / (2.0 * math.sqrt(m.a_max * m.b_comf))
    assert v < vd <= 33.0 and 1.0 - (v / vd) ** 4 - (s_star / gap) ** 2 == pytest.approx(0.0, abs=1e-9)  # a0 reproduced
    n = 300  # 30 s: long enough to settle behind the leader
    leader = Leader(s=4.5 + gap + (v - dv) * H * np.arange(1, n + 1), v=np.full(n, v - dv))
    paced = idm_rollout(v, 0.0, n, H, lambda s: vd, [], leader, m)
    own = idm_rollout(v, 0.0, n, H, lambda s: v, [], leader, m)
    assert abs(paced[9] - v) < 0.15 < v - own[9]  # its own pace as the desired speed brakes it at once
    assert abs(paced[-1] - (v - dv)) < 0.5 and np.all(paced >= 0.0)  # in the end it follows at the leader's speed
    s_paced = np.cumsum(0.5 * (np.r_[v, paced[:-1]] + paced) * H)
    assert np.all(leader.s - CAR_REAR - s_paced - CAR_FRONT > 2.0)  # never into the leader
    assert follower_pace(v, -3.0, gap, dv, 33.0, m) == v  # braking harder than the model asks: no higher pace
    assert follower_pace(v, 0.0, 5.0, dv, 33.0, m) == 33.0  # too close to explain: capped at the limit
    assert follower_pace(40.0, 0.0, 5.0, dv, 33.0, m) == 40.0  # ... or at its own speed above it
    assert follower_pace(1.0, 0.0, gap, dv, 33.0, m) == 0.0 and follower_pace(v, 0.0, math.inf, dv, 33.0, m) == 0.0
    assert follower_pace(v, 0.0, gap, dv, 33.0, replace(m, follow_pace=0.0)) == 0.0  # off
    with pytest.raises(ValueError, match="follow_pace"):
        DriverModel(follow_pace=1.0)


def test_the_follower_pace_is_for_fast_roads_only():
    on = DriverModel(a_max=2.4, b_comf=2.45, headway_s=1.08, s0=0.25, headway_min_s=0.3, free_headway_s=3.0,
                     follow_pace=0.9)  # in traffic (a leader within 3 s) the limit does not pull: its own pace
    off = replace(on, follow_pace=0.0)
    lead = {7: np.stack([50.0 + 4.5 + 60.0 + 23.0 * H * np.arange(1, N + 1), np.full(N, -1.75)], axis=1)}
    hist = history(25.0, x_end=50.0)  # 2 m/s faster than the leader 60 m ahead, not braking
    fast = {m.follow_pace: interpret(_road(33.0), hist, None, scene=Scene(vehicles=lead, model=m)).speeds for m in (on, off)}
    assert abs(fast[0.9][9] - 25.0) < 0.2 < 25.0 - fast[0.0][9]
    town = [interpret(_road(None), hist, None, scene=Scene(vehicles=lead, model=m)).speeds for m in (on, off)]
    assert np.array_equal(town[0], town[1])  # a town street's limit: its own pace


def test_a_yield_at_a_signalised_line_can_be_released_as_the_lights_own_stop():
    lm = straight_road(red_at=90.0)
    standing = history(0.0, x_end=86.0)  # 0.5 m behind the line (front bumper)

    def guess(policy, phase, green_in, release):
        scene = Scene(light_phases=(phase,), green_in=green_in, yield_release=release)
        return interpret(lm, standing, np.eye(6)[policy], scene=scene).guess

    assert guess(Policy.YIELD, LightPhase.RED, (1.5,), False)[-1, 0] < 86.6  # the YIELD holds over the whole horizon
    assert guess(Policy.YIELD, LightPhase.GREEN, (0.0,), False)[-1, 0] < 86.6
    assert guess(Policy.YIELD, LightPhase.RED, (), True)[-1, 0] < 86.6  # without the signal timing RED holds
    for phase, green_in in ((LightPhase.RED, (1.5,)), (LightPhase.GREEN, (0.0,))):  # released: sets off as FORWARD
        released = guess(Policy.YIELD, phase, green_in, True)
        assert released[-1, 0] > 88.0 and np.array_equal(released, guess(Policy.FORWARD, phase, green_in, True))
    over = history(0.0, x_end=87.0)  # front bumper 0.5 m over the line: still standing at it
    scene = Scene(light_phases=(LightPhase.RED,), green_in=(1.5,), yield_release=True)
    assert interpret(lm, over, np.eye(6)[Policy.YIELD], scene=scene).guess[-1, 0] > 89.0


def test_a_lane_change_mode_can_follow_its_target_lanes_leader_instead_of_the_car_it_passes():
    lm = straight_road()  # lanes 0 (y = -1.75) and 1 (y = +1.75), eastbound, a broken line between
    t = H * np.arange(1, N + 1)

    def car(x0, y, v):
        return np.stack([x0 + v * t, np.full(N, y)], axis=1)

    change = np.eye(6)[Policy.LANE_CHANGE_LEFT]
    hist = history(10.0)  # x = 50 in lane 0 at 10 m/s

    def end_x(vehicles, own_leader):
        scene = Scene(vehicles=vehicles, lane_change_leader=own_leader)
        it = interpret(lm, hist, change, scene=scene)
        assert it.policy == Policy.LANE_CHANGE_LEFT
        return it.guess[-1, 0]

    slow_ahead = {1: car(62.0, -1.75, 3.0)}  # the slow car it pulls out to pass, 12 m ahead in the old lane
    free = end_x({}, True)
    assert end_x(slow_ahead, False) < 70.0  # held behind it
    assert end_x(slow_ahead, True) == pytest.approx(free)  # passes it as on a free road
    in_target = {2: car(62.0, 1.75, 3.0)}  # a slow car ahead on the target lane is followed either way
    assert end_x(in_target, True) < 70.0 and lm.target_lane_line(50.0, -1.75, 0.0, Policy.FORWARD, 50.0) is None


def test_turn_beliefs_can_be_weighed_by_whether_the_car_slows_enough_for_the_turn():
    from predictor.interpreter import turn_speed_likelihood

    lm = intersection()  # the left turn's radius is 11.75 m, the right turn's 8.25 m: about 5.4 and 4.5 m/s
    m = DriverModel(run_sigma=1.5)
    p = np.array([0.5, 0.0, 0.25, 0.25, 0.0, 0.0])  # FORWARD, TURN_LEFT, TURN_RIGHT

    def weights(v, x_end, accel, on):
        modes = interpret_modes(lm, approach(x_end, -1.75, v, accel=accel), p, scene=Scene(model=m, turn_speed=on),
                                max_modes=3)
        return {c.policy: c.probability for c in modes[0].candidates if c.probability > 0}

    slow = weights(4.0, -40.0, 0.0, True)  # slow enough for either turn: the network's beliefs stand
    assert slow == pytest.approx(weights(4.0, -40.0, 0.0, False))
    fast = weights(12.0, -30.0, 0.0, True)  # 20 m before the box at 12 m/s, not braking: a turn is unlikely
    base = weights(12.0, -30.0, 0.0, False)
    assert fast[Policy.TURN_RIGHT] < fast[Policy.TURN_LEFT] < 0.6 * base[Policy.TURN_LEFT]  # the tighter turn less
    assert fast[Policy.FORWARD] > base[Policy.FORWARD] and sum(fast.values()) == pytest.approx(1.0)
    braking = weights(12.0, -30.0, -3.5, True)  # braking hard enough for the turn: no penalty
    assert braking == pytest.approx(weights(12.0, -30.0, -3.5, False))
    ref = lm.reference_line(-30.0, -1.75, 0.0, Policy.TURN_LEFT, 60.0)
    like = [turn_speed_likelihood(ref, v, 0.0, m) for v in (0.0, 4.0, 8.0, 12.0, 16.0)]
    assert like[:2] == [1.0, 1.0] and like[1] > like[2] > like[3] > like[4] > 0.0  # falls with speed
    straight = lm.reference_line(-30.0, -1.75, 0.0, Policy.FORWARD, 60.0)
    assert turn_speed_likelihood(straight, 16.0, 0.0, m) == 1.0  # no curve ahead


def test_a_turn_modes_run_branch_at_a_red_line_can_be_weighed_by_the_braking_the_turn_needs():
    lm = intersection()
    m = DriverModel(run_prior=0.1, run_sigma=1.5)
    p = np.array([0.5, 0.0, 0.25, 0.25, 0.0, 0.0])  # FORWARD, TURN_LEFT, TURN_RIGHT
    hist = approach(-30.0, -1.75, 12.0)  # 20 m before the box at 12 m/s, not braking: it may run the light

    def branches(phase, on):
        modes = interpret_modes(lm, hist, p, scene=Scene(light_phases=(phase,), model=m, turn_run_speed=on),
                                max_modes=3)
        return [(mo.policy, bool(mo.stop_ids), mo.weight) for mo in modes]

    off, on = branches(LightPhase.RED, False), branches(LightPhase.RED, True)
    assert [b[:2] for b in off] == [b[:2] for b in on] and len(off) == 6  # three policies, each stopping or running
    for (policy, stops, w_off), (_, _, w_on) in zip(off, on):
        if policy == Policy.FORWARD or stops:
            assert w_on == w_off  # the straight modes and every stopping branch as they were
        else:
            assert 0.0 < w_on < 0.6 * w_off  # running the red into a turn at 12 m/s without braking: unlikely
    assert branches(LightPhase.GREEN, True) == branches(LightPhase.GREEN, False)  # no line to run: unchanged
