"""Detection from real rendered depth and segmentation: known poses, occlusion, truncation, limits, noise."""

import math

import numpy as np
import pytest

from predictor.detector import DetectorParams, detect
from predictor.perception_eval import silhouette_area, visible_fraction
from sim.geometry import wrap_angle
from sim.sensors import CAR, PEDESTRIAN, CameraSpec, SensorCamera
from sim.types import AgentKind
from sim.world import CarSpec, PedestrianSpec, WorldSpec, build_world, step
from tests.sim.test_world import W, two_lane_map

OBS = (40.0, 0.0)  # [m] observer's rear axle, heading +x; its camera is 1.6 m ahead of it
SMALL = CameraSpec(width=320, height=240)


def _frame(cars, peds=(), spec=SMALL):
    world = build_world(two_lane_map(), WorldSpec(cars=(CarSpec(1, AgentKind.OBSERVER, *OBS, 0.0),) + cars,
                                                   pedestrians=peds))
    step(world, {})
    with SensorCamera(world, spec) as cam:
        return cam.capture(world), world


def _nearest(dets, x, y, kind=CAR):
    cands = [d for d in dets if d.kind == kind]
    assert cands, "nothing detected"
    return min(cands, key=lambda d: math.hypot(d.best.x - x, d.best.y - y))


def _pose_of(world, aid):
    from sim.world import snapshot

    a = snapshot(world).agent(aid)
    return a.x, a.y, a.yaw


@pytest.mark.parametrize("yaw", [0.0, 0.5, math.pi / 2, 2.6, math.pi])
def test_a_car_at_a_known_pose_is_detected_within_tolerance(yaw):
    frame, world = _frame((CarSpec(2, AgentKind.AGENT, 60.0, 1.5, yaw),))
    x, y, true_yaw = _pose_of(world, 2)
    d = _nearest(detect(frame), x, y)
    assert math.hypot(d.best.x - x, d.best.y - y) < 0.3
    assert abs(float(wrap_angle(d.best.yaw - true_yaw))) < math.radians(4)
    assert d.best.length == 4.5 and d.best.width == 1.8
    assert not d.truncated


def test_a_partly_occluded_car_is_placed_by_its_seen_faces():
    # Car 3 is behind car 2 (from the camera), shifted left: its right part and lower body are hidden by car 2.
    frame, world = _frame((CarSpec(2, AgentKind.AGENT, 52.0, 0.0, 0.0), CarSpec(3, AgentKind.AGENT, 62.0, 2.0, 0.0)))
    x, y, yaw = _pose_of(world, 3)
    d = _nearest(detect(frame), x, y)
    assert d.occluded
    assert math.hypot(d.best.x - x, d.best.y - y) < 0.5
    assert abs(float(wrap_angle(d.best.yaw - yaw))) < math.radians(5)
    seen = visible_fraction(d.pixels, silhouette_area(x, y, yaw, frame.focal, frame.cam_pos, frame.cam_rot))
    assert 0.2 < seen < 0.8


def test_a_car_cut_by_the_image_border_is_truncated_and_still_placed():
    # Side-on car at the left edge of the 75 deg horizontal field of view, 12 m ahead.
    frame, world = _frame((CarSpec(2, AgentKind.AGENT, 53.5, 8.6, math.pi / 2),))
    x, y, yaw = _pose_of(world, 2)
    d = _nearest(detect(frame), x, y)
    assert d.truncated
    assert math.hypot(d.best.x - x, d.best.y - y) < 0.8
    assert abs(float(wrap_angle(d.best.yaw - yaw))) % math.pi < math.radians(6) or \
        abs(abs(float(wrap_angle(d.best.yaw - yaw))) - math.pi) < math.radians(6)


def test_pedestrians_are_detected_as_pedestrians_near_their_position():
    peds = (PedestrianSpec(100, ((55.0, 2.0), (55.0, 9.0)), speed=1.3, start_time_s=0.0),)
    frame, world = _frame((), peds)
    x, y, _ = _pose_of(world, 100)
    d = _nearest(detect(frame), x, y, kind=PEDESTRIAN)
    assert math.hypot(d.best.x - x, d.best.y - y) < 0.3
    assert math.isnan(d.best.yaw)


def test_range_and_pixel_limits_drop_far_and_tiny_objects():
    frame, world = _frame((CarSpec(2, AgentKind.AGENT, 60.0, 0.0, 0.0), CarSpec(3, AgentKind.AGENT, 100.0, W, 0.0)))
    dets = detect(frame)
    assert len([d for d in dets if d.kind == CAR]) == 2
    near_only = detect(frame, DetectorParams(max_range=40.0))
    assert len(near_only) == 1 and near_only[0].best.x < 70
    assert detect(frame, DetectorParams(min_pixels=10**6)) == []


def test_depth_noise_is_seeded_and_the_detection_stays_close():
    cars = (CarSpec(2, AgentKind.AGENT, 60.0, 1.5, 0.3),)
    noisy = CameraSpec(width=320, height=240, depth_sigma_m=0.02, depth_sigma_rel=0.005, seed=4)
    a, world = _frame(cars, spec=noisy)
    b, _ = _frame(cars, spec=noisy)
    clean, _ = _frame(cars)
    assert np.array_equal(a.depth, b.depth) and not np.array_equal(a.depth, clean.depth)
    x, y, yaw = _pose_of(world, 2)
    raw = _nearest(detect(a), x, y)
    d = _nearest(detect(a, DetectorParams(depth_smooth=7)), x, y)  # averaging the depth in the mask
    assert math.hypot(d.best.x - x, d.best.y - y) < 0.25
    assert math.hypot(d.best.x - x, d.best.y - y) < math.hypot(raw.best.x - x, raw.best.y - y)
    assert abs(float(wrap_angle(d.best.yaw - yaw))) < math.radians(6)


def test_bad_detector_params_name_the_field():
    with pytest.raises(ValueError, match="max_range"):
        DetectorParams(max_range=-1.0)
    with pytest.raises(ValueError, match="min_pixels"):
        DetectorParams(min_pixels=0)
