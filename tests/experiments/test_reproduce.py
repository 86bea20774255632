"""Tests of `trajpred reproduce`: scoring on constructed logs, the report, and one end-to-end quick run."""

import json
import math

import numpy as np
import pytest

from experiments import reproduce as rp
from experiments.report import evaluate_goals, render_markdown, write_results
from sim.types import LightPhase


def _straight_log(n_frames: int = 80, v: float = 10.0) -> rp.EpisodeLog:
    """Player driving straight along +x at v; cv predicts exactly, 'ours' 1 m off, 'poly' 2 m off."""
    log = rp.EpisodeLog(case="toy")
    for f in range(n_frames):
        log.tracks.setdefault(0, {})[f] = (v * f * 0.1, 0.0, 0.0, v, 0.0, 0.0)
        log.lights[f] = (LightPhase.GREEN,)
    for f in range(n_frames):
        t = 0.1 * np.arange(1, 41)
        exact = np.stack([v * (f * 0.1 + t), np.zeros(40)], axis=1)
        log.preds.append(("cv", f, 0, exact))
        log.preds.append(("ours", f, 0, exact + [0.0, 1.0]))
        log.preds.append(("poly", f, 0, exact + [0.0, 2.0]))
    return log


def test_pair_predictions_keeps_only_complete_futures():
    log = _straight_log(80)
    frames, ids, p, t = rp.pair_predictions(log, "ours")
    assert list(frames) == list(range(0, 40))  # frame 39 needs 40..79; frame 40 would need 80
    assert p.shape == t.shape == (40, 40, 2)
    assert set(ids) == {0}
    np.testing.assert_allclose(np.linalg.norm(p - t, axis=2), 1.0)


def test_csv_rows_header_fields_and_steps():
    log = _straight_log(45)
    text = rp.csv_rows(log, ("cv", "ours"))
    rows = [r.split(",") for r in text.strip().splitlines()]
    assert len(rows) == 2 * 5 * 40  # 5 complete predictions per method, 40 steps
    assert len(rows[0]) == len(rp.CSV_HEADER.split(","))
    steps = sorted({int(r[4]) for r in rows})
    assert steps == list(range(1, 41))
    assert {r[1] for r in rows} == {"cv", "ours"}
    last = [r for r in rows if r[4] == "40"][0]
    assert float(last[5]) == pytest.approx(4.0)


def test_summarize_improvement_and_curves():
    s = rp.summarize([_straight_log()], ("ours", "poly"), event=40)
    assert s["methods"]["ours"]["rmse_4s"] == pytest.approx(1.0)
    assert s["methods"]["poly"]["rmse_1s"] == pytest.approx(2.0)
    assert s["end_frame_improvement_pct"] == pytest.approx(50.0)
    assert s["best_baseline"] == "poly"
    assert s["max_inst_error_roi"]["ours"] == pytest.approx(1.0)
    assert len(s["curves"]["ours"]["rmse"]) == 40


def test_event_frame_finds_the_turn_and_the_braking():
    tr = {f: (0.0, 0.0, 0.0, 10.0, 0.5 if 50 <= f < 60 else 0.0, -4.0 if 20 <= f < 25 else 0.0) for f in range(100)}
    assert 50 <= rp.event_frame(tr) <= 60
    assert 20 <= rp.event_frame(tr, kind="brake") <= 25
    assert rp.event_frame(tr, frames=np.arange(70, 100)) >= 70
    with pytest.raises(ValueError, match="kind"):
        rp.event_frame(tr, kind="swerve")


class _Map:
    """A one-stop-line map stub for red_light_events: stop line at x = 50 across the +x lane."""

    class _SL:
        stop_id, lane_id, s, p0, p1, light_id = 0, 0, 50.0, (50.0, -2.0), (50.0, 2.0), 0

    stop_lines = (_SL(),)

    def lane_heading(self, lane_id, s):
        return np.zeros(len(s))


def test_red_light_offence_and_normal_stop():
    log = rp.EpisodeLog(case="toy")
    for f in range(100):  # agent 0 runs the red at 10 m/s; agent 2 stops 3 m before the line
        log.tracks.setdefault(0, {})[f] = (f * 1.0, 0.0, 0.0, 10.0, 0.0, 0.0)
        x2 = min(f * 1.0, 47.0)
        log.tracks.setdefault(2, {})[f] = (x2, 1.0, 0.0, 0.0 if x2 >= 47.0 else 10.0, 0.0, 0.0)
        log.lights[f] = (LightPhase.RED,)
    log.warnings = [(30, 0, 20.0), (31, 0, 19.0)]
    log.observed = {0: set(range(100)), 2: set(range(100))}
    ev = rp.red_light_events(log, _Map())
    assert [o["agent_id"] for o in ev["offences"]] == [0]
    assert ev["offences"][0]["frame"] == 50
    assert ev["offences"][0]["warning_lead_s"] == pytest.approx(2.0)
    assert ev["offences"][0]["warning_distance_m"] == pytest.approx(20.0)
    assert [s["agent_id"] for s in ev["stops"]] == [2]
    assert ev["stops"][0]["warned"] is False
    log.observed = {0: set(range(100))}  # agent 2 never seen: its stop does not count
    assert rp.red_light_events(log, _Map())["stops"] == []


def test_report_states_shortfalls(tmp_path):
    case = rp.summarize([_straight_log()], ("ours", "poly", "cv"), event=40)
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
    from predictor.dataset import build_samples, episode_from_arrays, synthetic_episode
    from predictor.train import TrainConfig, atomic_torch_save, fit_policy, fit_rnn

    eps = [episode_from_arrays(synthetic_episode(s, n_agents=3, n_frames=120)) for s in range(4)]
    tr, va = build_samples(eps[:3], stride=4), build_samples(eps[3:], stride=4)
    cfg = TrainConfig(epochs=2, hidden=16, layers=1, progress=False)
    d = tmp_path_factory.mktemp("ckpt")
    pnet, _ = fit_policy(tr, va, cfg)
    rnet, _ = fit_rnn(tr, va, cfg)
    atomic_torch_save(pnet.checkpoint(), d / "policy_net.pt")
    atomic_torch_save(rnet.checkpoint(), d / "rnn.pt")
    return str(d / "policy_net.pt"), str(d / "rnn.pt")


def test_reproduce_quick_end_to_end(tmp_path, checkpoints):
    cfg = rp.ReproduceConfig.make(quick=True, policy_net=checkpoints[0], rnn=checkpoints[1])
    res = rp.reproduce(tmp_path, config=cfg, progress=False)
    csv = (tmp_path / "predictions.csv").read_text().splitlines()
    assert csv[0] == rp.CSV_HEADER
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
