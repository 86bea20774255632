"""Tests of `trajpred reproduce`: scoring on constructed logs, the report, and one end-to-end quick run."""

import json
import math

import numpy as np
import pytest

from experiments import reproduce as rp
from experiments.report import evaluate_goals, render_markdown, write_results
from predictor.evaluation import CSV_HEADER, summarize
from tests.predictor.test_evaluation import _straight_log


def test_report_states_shortfalls(tmp_path):
    case = summarize([_straight_log()], ("ours", "poly", "cv"), event=40)
    results = {"cases": {"curved_road": {"title": "Curved road", "kind": "paper", "files": {}, **case}},
               "runtime": {"count": 3, "stages": {k: {"avg": 1.0, "std": 0.1, "max": 2.0} for k in
                                                 ("network_ms", "cost_map_ms", "optimization_ms", "total_ms")}}}
    goals = evaluate_goals(results)
    missed = [g for g in goals if not g["met"]]
    assert any("cv" in g["goal"] for g in missed)  # cv is exact here, so ours falls short of it
    md, js = write_results(tmp_path, results)
    text = md.read_text()
    assert "Where ours falls short" in text and "22.6" in text and "44 %" in text
    data = json.loads(js.read_text())
    assert data["cases"]["curved_road"]["methods"]["ours"]["rmse_4s"] == pytest.approx(1.0)
    assert "paper" in data and render_markdown(data)


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    """The shipped checkpoints when present, else a tiny policy net and RNN trained here on synthetic episodes."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    net, rnn = root / "assets" / "policy_net.pt", root / "assets" / "rnn.pt"
    if net.exists() and rnn.exists():
        return str(net), str(rnn)
    from experiments.checkpoints import save_checkpoint
    from predictor.dataset import build_samples, episode_from_arrays, synthetic_episode
    from predictor.train import TrainConfig, fit_policy, fit_rnn

    eps = [episode_from_arrays(synthetic_episode(s, n_agents=3, n_frames=120)) for s in range(4)]
    tr, va = build_samples(eps[:3], stride=4), build_samples(eps[3:], stride=4)
    cfg = TrainConfig(epochs=2, hidden=16, layers=1, progress=False)
    d = tmp_path_factory.mktemp("ckpt")
    pnet, _ = fit_policy(tr, va, cfg)
    rnet, _ = fit_rnn(tr, va, cfg)
    save_checkpoint(pnet.checkpoint(), d / "policy_net.pt")
    save_checkpoint(rnet.checkpoint(), d / "rnn.pt")
    return str(d / "policy_net.pt"), str(d / "rnn.pt")


def test_reproduce_quick_end_to_end(tmp_path, checkpoints):
    import pickle

    from tests.experiments.test_episode_cache import _Payload

    cfg = rp.ReproduceConfig.make(quick=True, policy_net=checkpoints[0], rnn=checkpoints[1])
    marker = tmp_path / "PWNED"
    old = tmp_path / "cache" / cfg.key() / "curved_road.pkl"  # where the pickle cache of an older version lived
    old.parent.mkdir(parents=True)
    old.write_bytes(pickle.dumps(_Payload(marker)))
    res = rp.reproduce(tmp_path, config=cfg, progress=False)
    assert not marker.exists()
    csv = (tmp_path / "predictions.csv").read_text().splitlines()
    assert csv[0] == ",".join(CSV_HEADER)
    rows = [r.split(",") for r in csv[1:]]
    assert rows, "no prediction rows"
    assert {int(r[4]) for r in rows} == set(range(1, 41))
    assert {r[1] for r in rows} == set(cfg.methods)
    assert any(r[0].startswith("random_town_1000") for r in rows)
    assert all(math.isfinite(float(v)) for r in rows[:: max(1, len(rows) // 2000)] for v in r[5:])
    data = json.loads((tmp_path / "results.json").read_text())

    def finite(x):
        if isinstance(x, dict):
            return all(finite(v) for v in x.values())
        if isinstance(x, list):
            return all(finite(v) for v in x)
        return not isinstance(x, float) or math.isfinite(x)

    for name in cfg.cases + ("random_towns",):
        c = data["cases"][name]
        assert set(c["methods"]) == set(cfg.methods), name
        assert finite(c["methods"]) and finite(c["curves"]), name
        assert c["methods"]["ours"]["rmse_4s"] > 0
        for key in ("lookahead", "sensor", "birdseye") + (("instantaneous",) if name != "random_towns" else ()):
            assert (tmp_path / c["files"][key]).stat().st_size > 1000, (name, key)
        assert (tmp_path / c["files"]["video"]).stat().st_size > 1000
        assert (tmp_path / c["files"]["rrd"]).stat().st_size > 1000
    assert data["runtime"]["count"] > 0 and finite(data["runtime"])
    assert "red_light" in data and data["red_light"]["normal_red_stops"] >= 0
    md = (tmp_path / "results.md").read_text()
    assert "Runtime" in md and "curved_road" in md
    assert (tmp_path / "fig5.png").stat().st_size > 1000
    assert res["files"]["results_md"].endswith("results.md")
    # A rerun reads every episode from the cache (npz + JSON) and writes the same numbers.
    csv_before = (tmp_path / "predictions.csv").read_bytes()
    rp.reproduce(tmp_path, config=cfg, progress=False)
    assert (tmp_path / "predictions.csv").read_bytes() == csv_before
    again = json.loads((tmp_path / "results.json").read_text())
    drop = ("runtime", "elapsed_s", "episode_seconds", "machine")
    assert {k: v for k, v in again.items() if k not in drop} == {k: v for k, v in data.items() if k not in drop}


def test_zoom_window_keeps_points_and_aspect():
    from experiments.figures import zoom_window

    pts = [np.array([[300.0, 200.0], [350.0, 240.0]]), np.array([[420.0, 230.0]])]
    u0, v0, u1, v1 = zoom_window((480, 640, 3), pts)
    assert 0 <= u0 < u1 <= 640 and 0 <= v0 < v1 <= 480
    assert (u1 - u0) / (v1 - v0) == pytest.approx(640 / 480, rel=0.02)
    allp = np.concatenate(pts)
    assert (allp[:, 0] >= u0).all() and (allp[:, 0] <= u1).all() and (allp[:, 1] >= v0).all() and (allp[:, 1] <= v1).all()
    assert zoom_window((480, 640, 3), []) == (0, 0, 640, 480)


def test_closed_loop_episode_is_deterministic(checkpoints):
    cfg = rp.ReproduceConfig(methods=("ours", "cv", "ours_no_opt"), policy_net=checkpoints[0], rnn=checkpoints[1])
    a = rp.run_case_episode("red_light_offence", None, cfg, None, seconds=5.5)
    b = rp.run_case_episode("red_light_offence", None, cfg, None, seconds=5.5)
    assert len(a.preds) > 0 and len(a.preds) == len(b.preds)
    for (ma, fa, ia, pa), (mb, fb, ib, pb) in zip(a.preds, b.preds):
        assert (ma, fa, ia) == (mb, fb, ib)
        np.testing.assert_array_equal(pa, pb)
    assert a.tracks == b.tracks and a.warnings == b.warnings
    assert len(a.timings) > 0


def test_residual_flag_corrects_the_live_predictors_and_the_camera_gets_its_own(checkpoints):
    from types import SimpleNamespace

    from experiments.live import case_predictors
    from experiments.perception import camera_scoring
    from predictor.residual import ResidualCorrected

    net, rnn = checkpoints
    off = rp.ReproduceConfig(methods=("ours", "cv"), policy_net=net, rnn=rnn)
    on = rp.ReproduceConfig(methods=("ours", "cv"), policy_net=net, rnn=rnn, residual=True, perception="camera")
    assert off.key() != on.key()
    assert not any(isinstance(p, ResidualCorrected) for p in case_predictors(off))
    live = case_predictors(on)
    assert isinstance(live[0], ResidualCorrected) and not isinstance(live[1], ResidualCorrected)
    (cam,) = camera_scoring(on, None, SimpleNamespace(predictors=live), town=False, stride=1).predictors
    assert isinstance(cam, ResidualCorrected) and cam is not live[0] and cam.calib is not live[0].calib
    assert cam.inner is live[0].inner and cam.name == "ours"
    assert rp.ReproduceConfig.make(quick=True, residual=True).residual


def test_validation_run_is_a_tuning_run_on_training_seeds(tmp_path, checkpoints):
    for bad in ({"validation_seeds": (rp.EVAL_SEED0,), "cases": (), "n_towns": 0},  # an evaluation seed
                {"validation_seeds": (6000,), "cases": ()},  # beside the held-out towns
                {"validation_seeds": (6000,), "n_towns": 0}):  # beside the paper cases
        with pytest.raises(ValueError, match="validation_seeds"):
            rp.ReproduceConfig(**bad)
    cfg = rp.ReproduceConfig.make(validation=1, validation_seed0=6001, seeds=0, methods=("ours", "cv"),
                                  policy_net=checkpoints[0], rnn=checkpoints[1])
    assert cfg.cases == () and cfg.validation_seeds == (6001,)
    rp.reproduce(tmp_path, config=cfg, progress=False)
    data = json.loads((tmp_path / "results.json").read_text())
    assert set(data["cases"]) == set(rp.VALIDATION_CASES) and "crosswalk_town" in rp.VALIDATION_CASES
    for name in rp.VALIDATION_CASES:
        c = data["cases"][name]
        assert c["kind"] == "validation" and c["seeds"] == [6001, 6001] and c["methods"]["ours"]["rmse_4s"] > 0
    rows = [r.split(",") for r in (tmp_path / "predictions.csv").read_text().splitlines()[1:]]
    assert {r[0] for r in rows} == {f"{n}_6001" for n in rp.VALIDATION_CASES}
    assert {int(r[3]) for r in rows} == {0}  # the player only, as in the paper cases
    assert "--validation 1 --validation-seed0 6001" in data["command"]


def test_a_case_name_selects_its_scene_and_seed():
    from experiments.live import scenario_of

    assert scenario_of("overtake_road_6006", 6006) == scenario_of("overtake_road", 6006)  # named or bare: seed 6006
    assert scenario_of("overtake_road", 6006).town_seed == 6006 != scenario_of("overtake_road", None).town_seed
    assert scenario_of("random_town_7", 7).town_seed == 7 and scenario_of("curved_road", None).seed == 0
