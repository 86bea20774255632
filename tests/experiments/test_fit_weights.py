"""fit-weights: the coordinate search never raises the objective; --start is checked."""

from __future__ import annotations

import json

import pytest

from experiments.cli import main
from experiments.fit_weights import collect_problems, fit, objective
from predictor.longitudinal import DriverModel
from predictor.ours import OursPredictor
from predictor.registry import FITTED_PARAMS, build_predictors, load_fitted


@pytest.fixture(scope="module")
def problems_and_base():
    net = build_predictors(["ours"], FITTED_PARAMS.parent / "policy_net.pt")[0].policy_net
    base = OursPredictor.variant("ours_handset", policy_net=net)
    problems = collect_problems([3], 9.0, base, stride=20)
    return problems, base


def test_the_search_only_keeps_steps_that_lower_the_objective(problems_and_base):
    problems, base = problems_and_base
    assert problems and all(fut.shape == (40, 2) for *_, fut in problems)
    weights, driver, fields, j0, j1 = fit(problems, base, passes=1, log=lambda *_: None)
    assert j1 <= j0 and j0 == pytest.approx(objective(base, problems))
    DriverModel(**driver)  # a valid model
    fitted = OursPredictor.variant("ours", policy_net=base.policy_net, driver=DriverModel(**driver), **fields)
    assert fitted.policy_temperature > 0 and set(weights) == set(base.params.weights)


def test_start_from_a_missing_file_is_one_line(tmp_path, capsys):
    code = main(["fit-weights", "--start", str(tmp_path / "nope.json"), "--towns", "1", "--out", str(tmp_path / "o.json")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code != 0 and len(err) == 1 and "--start" in err[0] and "nope.json" in err[0]
    assert not (tmp_path / "o.json").exists()


def test_the_shipped_fit_loads_and_records_its_provenance():
    data = json.loads(FITTED_PARAMS.read_text())
    assert data["towns"][1] < 100_000 and data["objective_fitted_m2"] <= data.get("objective_start_m2", data.get("objective_handset_m2"))
    assert set(load_fitted()) >= {"params", "driver", "policy_temperature", "lane_change_scale", "yield_scale"}
    assert 0.0 <= load_fitted()["lane_change_scale"] <= 1.0 and 0.0 <= load_fitted()["yield_scale"] <= 1.0


def test_a_bad_lane_change_scale_is_one_line_naming_the_file_and_field(tmp_path):
    data = json.loads(FITTED_PARAMS.read_text())
    bad = tmp_path / "params.json"
    bad.write_text(json.dumps(dict(data, lane_change_scale=-1.0)))
    with pytest.raises(ValueError, match=r"params\.json.*lane_change_scale = -1\.0, expected >= 0"):
        load_fitted(bad)


def test_problems_can_come_from_highways(problems_and_base):
    import numpy as np

    _, base = problems_and_base
    problems = collect_problems([3], 10.0, base, stride=20, scenario="random_highway")
    assert problems and all(fut.shape == (40, 2) for *_, fut in problems)
    assert float(np.median([hist[-1, 3] for hist, *_ in problems])) > 15.0  # 80-120 km/h scenes, not towns


def test_objective_scores_only_the_rows_a_recording_has():
    import numpy as np

    from predictor.base import Prediction

    class Fixed:
        def _low_level(self, hist, probs, n, ctx, net):
            return Prediction("fixed", np.zeros((n, 2)))

    full = np.ones((40, 2))  # squared error 2 on every scored row
    partial = np.full((40, 2), np.nan)
    partial[9] = [3.0, 0.0]  # only 1 s ahead recorded: squared error 9
    short = np.full((25, 2), 2.0)  # a 2.5 s window: 1 and 2 s scored, squared error 8 each
    assert objective(Fixed(), [(None, None, None, full)]) == pytest.approx(2.0)
    assert objective(Fixed(), [(None, None, None, full), (None, None, None, partial), (None, None, None, short)]) == \
        pytest.approx((4 * 2.0 + 9.0 + 2 * 8.0) / 7)
    with pytest.raises(ValueError, match="no problem"):
        objective(Fixed(), [(None, None, None, np.full((40, 2), np.nan))])


def test_cv_others_replace_only_the_predicted_vehicles_tracks(problems_and_base):
    import numpy as np

    _, base = problems_and_base
    problems = collect_problems([4000], 16.0, base, stride=10)  # a training town with several cars in view
    cv = collect_problems([4000], 16.0, base, stride=10, others="cv")
    assert len(cv) == len(problems) > 0
    changed = 0
    for (h0, p0, c0, f0), (h1, p1, c1, f1) in zip(problems, cv):
        assert np.array_equal(h0, h1) and np.array_equal(f0, f1) and set(c0.others) == set(c1.others)
        assert (p0 is None and p1 is None) or np.array_equal(p0, p1)
        for oid, track in c1.others.items():
            step = np.diff(track, axis=0)
            if not np.array_equal(track, c0.others[oid]):
                changed += 1
                assert np.allclose(step, step[0], atol=1e-9)  # a constant-velocity track
    assert changed > 0
