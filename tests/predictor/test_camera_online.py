"""The camera path end to end on real renders: tracks keep their ids over frames and feed the online predictor."""

import math

import pytest

from predictor.baselines import ConstantVelocity
from predictor.mot import CameraPerception
from predictor.online import OnlinePredictor
from sim.sensors import CameraSpec, SensorCamera
from sim.types import AgentKind
from sim.world import CarSpec, WorldSpec, build_world, snapshot, step
from tests.sim.test_world import W, two_lane_map


@pytest.fixture(scope="module")
def run():
    cars = (CarSpec(1, AgentKind.OBSERVER, 40.0, 0.0, 0.0, speed=6.0), CarSpec(0, AgentKind.PLAYER, 55.0, 0.0, 0.0, speed=6.0),
            CarSpec(2, AgentKind.AGENT, 62.0, W, 0.0, speed=8.0))
    world = build_world(two_lane_map(), WorldSpec(cars=cars))
    frames = []
    with SensorCamera(world, CameraSpec(width=320, height=240)) as cam:
        online = OnlinePredictor(world.lanemap, [ConstantVelocity()], t_obs=5, horizon=10,
                                 perception=CameraPerception(cam, world))
        snap = snapshot(world)
        for _ in range(12):
            out = online.update(snap, 1)
            frames.append((snap, list(online.perception.last_tracks), out))
            snap = step(world, {})
    return frames


def test_each_car_keeps_one_track_id_and_the_tracks_follow_it(run):
    ids_of = {0: set(), 2: set()}
    for snap, tracks, _ in run[3:]:
        assert len(tracks) == 2
        for aid in ids_of:
            a = snap.agent(aid)
            t = min(tracks, key=lambda t: math.hypot(t.x - a.x, t.y - a.y))
            assert math.hypot(t.x - a.x, t.y - a.y) < 0.4
            ids_of[aid].add(t.track_id)
    assert all(len(v) == 1 for v in ids_of.values()) and ids_of[0] != ids_of[2]
    _, tracks, _ = run[-1]
    assert sorted(t.speed for t in tracks) == pytest.approx([6.0, 8.0], abs=1.0)


def test_the_online_predictor_predicts_the_tracks_by_track_id(run):
    _, tracks, out = run[-1]
    assert set(out) == {t.track_id for t in tracks}
    for by_method in out.values():
        assert by_method["cv"].points.shape == (10, 2)
    _, _, early = run[3]
    assert early == {}  # histories shorter than t_obs are not predicted


def test_the_camera_path_is_deterministic():
    def tracks_of_a_run():
        cars = (CarSpec(1, AgentKind.OBSERVER, 40.0, 0.0, 0.0, speed=6.0), CarSpec(2, AgentKind.AGENT, 58.0, W, 0.2))
        world = build_world(two_lane_map(), WorldSpec(cars=cars))
        out = []
        with SensorCamera(world, CameraSpec(width=160, height=120, depth_sigma_m=0.05, seed=3)) as cam:
            perception = CameraPerception(cam, world)
            snap = snapshot(world)
            for _ in range(5):
                out.append(perception.observe(snap, 1))
                snap = step(world, {})
        return out

    first = tracks_of_a_run()
    assert first[-1], "no confirmed track"
    assert first == tracks_of_a_run()
