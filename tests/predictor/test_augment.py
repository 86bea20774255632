"""Time-step augmentation of the training windows: slower sensors through the same filter."""

import numpy as np
import pytest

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


def test_lane_offset_augmentation_shifts_only_the_lane_offset():
    from predictor.dataset import LANE_D
    from sim.bench import flat_road

    eps = [episode_from_arrays(synthetic_episode(s, label_lookahead=0), f"e{s}") for s in (0, 1)]
    road = flat_road(2000.0)
    kw = dict(stride=5, lanemap_fn=lambda meta: road, sensor=SENSOR_NOISE, noise_seed=3)
    base = build_samples(eps, 20, **kw)
    moved = build_samples(eps, 20, lane_offset_sigma=0.3, **kw)
    again = build_samples(eps, 20, lane_offset_sigma=0.3, **kw)
    assert np.array_equal(moved.features, again.features)  # seeded
    col = len(KINEMATIC_FEATURES) + LANE_D
    others = np.delete(np.arange(base.features.shape[-1]), col)
    assert np.array_equal(base.features[..., others], moved.features[..., others])
    shift = moved.features[:, -1, col] - base.features[:, -1, col]
    assert len(shift) > 50 and 0.2 < float(np.std(shift)) < 0.4 and abs(float(np.mean(shift))) < 0.1
    # one offset per window, the same on every row of it
    assert np.allclose(moved.features[:, :, col] - base.features[:, :, col], shift[:, None], atol=1e-5)
    with pytest.raises(ValueError, match="lane_offset_sigma"):
        build_samples(eps, 20, lane_offset_sigma=-0.1, **kw)
