"""The collection-rate benchmark of `bench sim`."""

import pytest

from controllers.bench import collection_rate


def test_collection_rate_runs_the_collection_loop_with_14_cars():
    out = collection_rate(town_seed=3, n_cars=14, seconds=2.0)
    assert out["cars"] == 14 and out["frames"] == 20
    assert out["frames_per_s_per_core"] > 0


def test_collection_rate_needs_player_and_observer():
    with pytest.raises(ValueError, match="n_cars"):
        collection_rate(n_cars=1)
