"""Perception scores: one-to-one matching, recall within range and visibility, precision, errors, id switches."""

import math

import numpy as np
import pytest

from predictor.perception_eval import PerceptionScore, match, silhouette_area, visible_fraction


def test_match_is_one_to_one_within_the_gate():
    truth = np.array([[0.0, 0.0], [5.0, 0.0], [50.0, 0.0]])
    est = np.array([[0.3, 0.0], [4.0, 0.0], [20.0, 0.0]])
    pairs = match(truth, est, gate=2.0)
    assert sorted((i, j) for i, j, _ in pairs) == [(0, 0), (1, 1)]
    assert match(truth, np.zeros((0, 2)), 2.0) == []


def test_recall_precision_errors_and_id_switches():
    s = PerceptionScore(gate=2.0, max_range=40.0, min_visible=0.5)
    eye = (0.0, 0.0)
    # frame 1: car 7 seen (track 1), car 8 half hidden (0.3 visible: not in the recall), car 9 beyond 40 m.
    truth = [(7, 10.0, 0.0, 0.0, 0.9), (8, 20.0, 3.0, 0.0, 0.3), (9, 50.0, 0.0, 0.0, 1.0)]
    s.add_frame(truth, [(1, 10.2, 0.0, math.radians(2)), (5, 30.0, -10.0, 0.0)], eye)
    # frame 2: car 7 now track 2 (a switch), car 8 matched by track 3.
    s.add_frame(truth, [(2, 10.0, 0.1, 0.0), (3, 20.0, 3.0, 0.0)], eye)
    out = s.summary()
    assert out["recall"] == 1.0 and out["n_truth"] == 2
    assert out["precision"] == pytest.approx(3 / 4)
    assert out["id_switches"] == 1
    assert out["pos_err_median_m"] == pytest.approx(0.1, abs=1e-9)
    assert out["heading_err_p95_deg"] == pytest.approx(1.8, abs=0.1)


def test_a_missed_car_lowers_the_recall():
    s = PerceptionScore()
    s.add_frame([(7, 10.0, 0.0, 0.0, 1.0)], [], (0.0, 0.0))
    assert s.summary()["recall"] == 0.0 and s.summary()["precision"] is None


def test_silhouette_area_shrinks_with_range_and_is_zero_behind_the_camera():
    rot = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # camera looking along +x, up +z
    pos = np.array([0.0, 0.0, 1.5])
    near = silhouette_area(10.0, 0.0, 0.0, 200.0, pos, rot)
    far = silhouette_area(20.0, 0.0, 0.0, 200.0, pos, rot)
    assert near > 0 and far == pytest.approx(near / 4, rel=0.15)
    assert silhouette_area(-10.0, 0.0, 0.0, 200.0, pos, rot) == 0.0
    assert visible_fraction(50, 100.0) == 0.5 and visible_fraction(10, 0.0) == 0.0
