"""Time-step augmentation of the training windows: slower sensors through the same filter."""

import numpy as np

from predictor.dataset import build_samples, episode_from_arrays, synthetic_episode
from predictor.features import KINEMATIC_FEATURES
from predictor.tracking import SENSOR_NOISE


def test_slower_sensor_periods_change_the_histories_not_the_labels():
    eps = [episode_from_arrays(synthetic_episode(s, label_lookahead=0), f"e{s}") for s in (0, 1)]
    base = build_samples(eps, 20, stride=5, sensor=SENSOR_NOISE, noise_seed=3)
    again = build_samples(eps, 20, stride=5, sensor=SENSOR_NOISE, noise_seed=3, sensor_periods=(1,))
    slow = build_samples(eps, 20, stride=5, sensor=SENSOR_NOISE, noise_seed=3, sensor_periods=(5,))
    assert np.array_equal(base.features, again.features)
    assert np.array_equal(base.labels, slow.labels) and base.futures.shape == slow.futures.shape  # futures: true
    # positions, in the frame of the (filtered) current pose
    assert base.features.shape == slow.features.shape and not np.allclose(base.features, slow.features)
    v = KINEMATIC_FEATURES.index("v")
    true_v = np.median(base.features[:, -1, v])
    assert abs(np.median(slow.features[:, -1, v]) - true_v) < 1.0  # the filter still tracks the speed at 0.5 s
