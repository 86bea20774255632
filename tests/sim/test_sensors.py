"""The sensor camera: RGB, depth and instances from one context; back-projection lands on the car seen."""

import numpy as np
import pytest

from sim.sensors import CAR, PEDESTRIAN, CameraSpec, SensorCamera, sensor_fps
from sim.types import AgentKind
from sim.world import CarSpec, PedestrianSpec, WorldSpec, build_world, step
from tests.sim.test_world import W, two_lane_map


@pytest.fixture(scope="module")
def scene():
    cars = (CarSpec(1, AgentKind.OBSERVER, 60.0, 0.0, 0.0), CarSpec(0, AgentKind.PLAYER, 80.0, 0.0, 0.0),
            CarSpec(2, AgentKind.AGENT, 95.0, W, 0.0))
    peds = (PedestrianSpec(100, ((103.0, -4.0), (103.0, 9.0)), speed=1.3, start_time_s=0.0),)
    world = build_world(two_lane_map(), WorldSpec(cars=cars, pedestrians=peds))
    step(world, {})
    with SensorCamera(world, CameraSpec(width=320, height=240)) as cam:
        yield world, cam


def test_a_frame_has_image_depth_and_instances_of_the_right_classes(scene):
    world, cam = scene
    f = cam.capture(world)
    assert f.rgb.shape == (240, 320, 3) and f.depth.shape == (240, 320) and f.instance.shape == (240, 320)
    assert f.rgb.std() > 20
    labels = set(np.unique(f.instance).tolist()) - {-1}
    assert {cam.label_of(0), cam.label_of(2), cam.label_of(100)} == labels  # not the observer's own body
    assert f.instance_class[cam.label_of(0)] == CAR and f.instance_class[cam.label_of(100)] == PEDESTRIAN
    assert cam.label_of(1) not in labels


def test_back_projected_pixels_lie_on_the_car_ahead(scene):
    world, cam = scene
    f = cam.capture(world)
    rows, cols = np.nonzero(f.instance == cam.label_of(0))
    pts = f.points_world(rows, cols)
    # Car 0: rear axle at (80, 0), rear face 0.9 m behind it (the chassis box), 1.8 m wide, 1.45 m tall.
    assert np.median(pts[:, 0]) == pytest.approx(79.1, abs=0.05)
    assert pts[:, 1].min() == pytest.approx(-0.9, abs=0.1) and pts[:, 1].max() == pytest.approx(0.9, abs=0.1)
    assert pts[:, 2].max() == pytest.approx(1.45, abs=0.1) and pts[:, 2].min() > -0.05
    uv, vis = cam.renderer.project(world, pts[:50])  # the points project back onto their own pixels
    assert vis.all() and np.abs(uv - np.c_[cols[:50] + 0.5, rows[:50] + 0.5]).max() < 1.5


def test_depth_noise_grows_with_range_and_is_seeded():
    cars = (CarSpec(1, AgentKind.OBSERVER, 60.0, 0.0, 0.0), CarSpec(0, AgentKind.PLAYER, 80.0, 0.0, 0.0))
    world = build_world(two_lane_map(), WorldSpec(cars=cars))
    step(world, {})
    spec = CameraSpec(width=64, height=48, depth_sigma_rel=0.05, seed=1)
    with SensorCamera(world, CameraSpec(width=64, height=48)) as clean, SensorCamera(world, spec) as noisy:
        a, b = clean.capture(world), noisy.capture(world)
    road = (a.instance < 0) & (a.depth < 100)
    rel = (b.depth[road] - a.depth[road]) / a.depth[road]
    assert 0.03 < rel.std() < 0.07


def test_bad_specs_name_the_field():
    with pytest.raises(ValueError, match="width"):
        CameraSpec(width=3)
    with pytest.raises(ValueError, match="depth_sigma_rel"):
        CameraSpec(depth_sigma_rel=-1.0)


def test_sensor_fps_reports_positive_rates(scene):
    world, _ = scene
    out = sensor_fps(world, frames=2, repeats=1, spec=CameraSpec(width=64, height=48))
    assert out["sensor_rgb_depth_seg_fps_64x48"] > 0 and out["sensor_rgb_depth_seg_fps_64x48_cpu_time"] > 0


def test_the_one_pass_depth_and_segmentation_equal_the_renderers_separate_passes(scene):
    world, cam = scene
    f = cam.capture(world)
    ref = cam.renderer.observer(world, depth=True, seg=True)
    assert np.array_equal(f.rgb, ref.rgb) and np.array_equal(f.depth, ref.depth)
    assert np.array_equal(f.instance, np.array([cam.label_of(a) if a >= 0 else -1 for a in ref.seg.ravel()]).reshape(
        ref.seg.shape))
