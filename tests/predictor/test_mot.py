"""Multi-object tracking: ids kept over frames, births after confirmation, deaths after misses, hypotheses."""

import math

import numpy as np
import pytest

from predictor.detector import Box, BoxDetection
from predictor.mot import MotParams, MultiObjectTracker
from sim.sensors import CAR, PEDESTRIAN

DT = 0.1
REAR = 1.35  # [m] footprint centre to the rear axle (the tracker default)


def _car(cx, cy, yaw, alt_yaw=None):
    hyps = [Box(cx - REAR * math.cos(yaw), cy - REAR * math.sin(yaw), cx, cy, yaw, 4.5, 1.8, 0.0)]
    if alt_yaw is not None:
        hyps.append(Box(cx - REAR * math.cos(alt_yaw), cy - REAR * math.sin(alt_yaw), cx, cy, alt_yaw, 4.5, 1.8, 0.5))
    return BoxDetection(CAR, tuple(hyps), 500, False, False)


def _ped(x, y):
    return BoxDetection(PEDESTRIAN, (Box(x, y, x, y, math.nan, 0.6, 0.6, 0.0),), 100, False, False)


def test_two_crossing_cars_keep_their_ids_and_a_track_reports_its_rear_axle():
    mot = MultiObjectTracker()
    seen = []
    for k in range(30):  # car A east at 10 m/s, car B north at 8 m/s; they pass within 3 m of each other
        a, b = (10.0 + 1.0 * k, 0.0), (25.0, -12.0 + 0.8 * k)
        tracks = mot.step(k, [_car(*b, math.pi / 2), _car(*a, 0.0)], DT)
        seen.append({t.track_id: (t.x, t.y, t.yaw, t.speed) for t in tracks})
    assert len(seen[0]) == 0 and len(seen[2]) == 2  # confirmed at the third hit
    ids = [sorted(s) for s in seen[2:]]
    assert all(i == ids[0] for i in ids)
    last = seen[-1]
    east = min(last.values(), key=lambda s: abs(s[1]))
    assert east[0] == pytest.approx(10.0 + 29 - REAR, abs=0.3) and abs(east[2]) < 0.05
    assert east[3] == pytest.approx(10.0, abs=1.0)


def test_a_missed_object_is_bridged_then_dies_and_a_new_one_gets_a_new_id():
    p = MotParams(max_missed=3)
    mot = MultiObjectTracker(p)
    for k in range(5):
        tracks = mot.step(k, [_car(10.0 + k, 0.0, 0.0)], DT)
    (tid,) = [t.track_id for t in tracks]
    for k in range(5, 8):  # three misses: still reported, coasting
        tracks = mot.step(k, [], DT)
        assert [t.track_id for t in tracks] == [tid] and not tracks[0].detected
    assert mot.step(8, [], DT) == []  # the fourth miss kills it
    for k in range(9, 12):
        tracks = mot.step(k, [_car(50.0, 5.0, 0.0)], DT)
    assert [t.track_id for t in tracks] != [tid] and len(tracks) == 1


def test_a_single_false_detection_never_becomes_a_track():
    mot = MultiObjectTracker()
    assert mot.step(0, [_car(5.0, 5.0, 0.0)], DT) == []
    for k in range(1, 6):
        assert mot.step(k, [], DT) == []


def test_the_hypothesis_continuing_the_track_is_taken():
    mot = MultiObjectTracker()
    for k in range(10):
        yaw_alt = math.pi if k % 3 == 2 else None  # every third frame the detector's best guess is flipped
        det = _car(10.0 + k, 0.0, math.pi, alt_yaw=0.0) if yaw_alt else _car(10.0 + k, 0.0, 0.0)
        tracks = mot.step(k, [det], DT)
    (t,) = tracks
    assert abs(t.yaw) < 0.1 and t.x == pytest.approx(19.0 - REAR, abs=0.3)


def test_classes_are_not_mixed():
    mot = MultiObjectTracker()
    for k in range(4):
        tracks = mot.step(k, [_car(10.0, 0.0, 0.0) if k % 2 == 0 else _ped(10.0, 0.0)], DT)
    assert tracks == []  # neither class was seen three times in a row


def test_bad_params_name_the_field():
    with pytest.raises(ValueError, match="car_gate"):
        MotParams(car_gate=0.0)
    with pytest.raises(ValueError, match="confirm_hits"):
        MotParams(confirm_hits=0)
    assert np.isfinite(MotParams().ped_gate)


def test_a_track_born_backwards_turns_round_on_the_evidence():
    def det(front_yaw, confidence):
        cx, cy = 20.0, 3.0
        boxes = [Box(cx - REAR * math.cos(y), cy - REAR * math.sin(y), cx, cy, y, 4.5, 1.8, s)
                 for y, s in ((front_yaw, 0.0), (front_yaw + math.pi, confidence))]
        return BoxDetection(CAR, tuple(boxes), 500, False, False)

    mot = MultiObjectTracker()
    for k in range(3):  # first seen end-on: a weak wrong guess (a parked car: no motion to tell)
        tracks = mot.step(k, [det(math.pi, 0.1)], DT)
    assert abs(abs(tracks[0].yaw) - math.pi) < 0.1
    for k in range(3, 12):  # then the cabin says clearly which end is the front
        tracks = mot.step(k, [det(0.0, 1.0)], DT)
    (t,) = tracks
    assert abs(t.yaw) < 0.1 and t.x == pytest.approx(20.0 - REAR, abs=0.1) and t.track_id == 1


def test_a_walking_pedestrian_gets_its_walking_direction_and_speed():
    mot = MultiObjectTracker()
    for k in range(15):  # walking north at 1.3 m/s (slower than the car filter's course threshold)
        tracks = mot.step(k, [_ped(5.0, 1.3 * k * DT)], DT)
    (t,) = tracks
    assert t.kind == PEDESTRIAN and t.speed == pytest.approx(1.3, abs=0.15)
    assert t.yaw == pytest.approx(math.pi / 2, abs=0.1)
