"""evaluate-real: windows, 0.1-0.5 s recordings, tracking front end, messy and unreadable files, moving-obstacle
context, metrics, outputs, CLI defaults and errors, determinism."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from experiments.cli import main
from experiments.commonroad_files import write_commonroad
from experiments.real import SHIPPED_POLICY_NET, SHIPPED_RNN, evaluate_real, shipped_files
from predictor.base import PredictContext, Prediction
from predictor.evaluation import CSV_HEADER, run_windows, summarize_windows, track_windows, vehicle_split
from sim.commonroad import Track, load_commonroad
from sim.lanemap import Lane, LaneMap
from sim.types import LightPhase, Policy
from tests.paths import COMMONROAD_DIR, ROOT, TEST_DATA

DATA = COMMONROAD_DIR
PEACH = DATA / "USA_Peach-4_8_T-1.xml"
LANKER = DATA / "USA_Lanker-1_1_T-1.xml"

try:  # the baselines of the predictor package; a local constant-velocity predictor stands in if absent
    from predictor.baselines import CTRV, ConstantVelocity, PolyFit
except ImportError:  # pragma: no cover
    ConstantVelocity = CTRV = PolyFit = None


class LocalCV:
    """Constant velocity from the last history row (independent of the predictor package)."""

    name = "cv_local"

    def predict(self, history, horizon, ctx):
        x, y, yaw, v = history[-1]
        t = ctx.dt * np.arange(1, horizon + 1)
        return Prediction(self.name, np.stack([x + v * t * math.cos(yaw), y + v * t * math.sin(yaw)], axis=1))


class Spy(LocalCV):
    """LocalCV that records every call's history and context, and reports a fixed policy distribution."""

    name = "spy"

    def __init__(self):
        self.calls = []

    def predict(self, history, horizon, ctx):
        self.calls.append((np.array(history), horizon, ctx))
        p = super().predict(history, horizon, ctx)
        probs = np.array([0.7, 0.1, 0.1, 0.05, 0.05, 0.0])
        return Prediction(self.name, p.points, policy=Policy.FORWARD, policy_probs=probs)


def _road() -> LaneMap:
    c = np.array([[-50.0, 0.0], [400.0, 0.0]])
    return LaneMap([Lane(1, c, c + [0, 1.75], c - [0, 1.75])], name="straight")


def _straight_tracks(dt: float, n: int, speeds=(10.0, 6.0), start_steps=(0, 5)) -> list[Track]:
    """Vehicles driving east at constant speed, each from its own start step."""
    out = []
    for i, (v, s0) in enumerate(zip(speeds, start_steps)):
        steps = np.arange(s0, s0 + n)
        x = -40.0 + 3.0 * i + v * dt * (steps - s0)
        out.append(Track(10 + i, steps, np.stack([x, np.full(n, 0.1 * i)], axis=1), np.zeros(n), np.full(n, v)))
    return out


def _file(tmp_path: Path, dt: float, n: int, name: str = "ZAM_Straight-1_1_T-1", **kw) -> Path:
    path = tmp_path / f"{name}.xml"
    write_commonroad(path, _road(), _straight_tracks(dt, n, **kw), dt, name)
    return path


def _read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_outputs_and_exact_cv_on_constant_speed(tmp_path):
    src = _file(tmp_path, 0.1, 60)
    out = tmp_path / "out"
    res = evaluate_real([src], out, predictors=[LocalCV()], tracker="none")
    for name in ("predictions.csv", "results.json", "results.md", "birdseye_ZAM_Straight-1_1_T-1.png"):
        assert (out / name).stat().st_size > 0, name
    assert not list(out.glob(".*tmp"))
    rows = _read_csv(out / "predictions.csv")
    assert tuple(rows[0]) == CSV_HEADER
    # Windows: t = 19 .. 58 per track (20 states of history, >= 1 future state): 40 per track.
    per = res["files"]["ZAM_Straight-1_1_T-1"]
    assert per["n_windows"] == 80 and per["methods"]["cv_local"]["n_windows"] == 80
    # Steps per window: min(40, states left); rows = sum over windows.
    assert len(rows) == 2 * sum(min(40, 59 - k) for k in range(19, 59))
    err = [math.hypot(float(r["x_pred"]) - float(r["x_true"]), float(r["y_pred"]) - float(r["y_true"])) for r in rows]
    assert max(err) < 1e-9
    s = per["methods"]["cv_local"]
    assert s["ade"] < 1e-9 and s["miss_rate"] == 0.0 and s["n_full_horizon"] == 2 * (59 - 40 - 19 + 1)
    assert set(s["rmse_by_t"]) == {f"{k / 10:.1f}" for k in range(1, 41)}
    assert s["count_by_t"]["0.1"] == 80 and s["count_by_t"]["4.0"] == s["n_full_horizon"]
    js = json.loads((out / "results.json").read_text())
    assert js["all"]["methods"]["cv_local"]["n_windows"] == 80
    assert "| cv_local | 80 |" in (out / "results.md").read_text()
    first = rows[0]
    assert (first["case"], first["method"], first["frame"], first["step"], first["t_ahead"]) == (
        "ZAM_Straight-1_1_T-1", "cv_local", "19", "1", "0.1")


def test_recording_at_0_2_s_is_resampled_and_compared_at_recorded_times(tmp_path):
    src = _file(tmp_path, 0.2, 31, name="ZAM_Coarse-1_1_T-1")
    spy = Spy()
    res = evaluate_real([src], tmp_path / "out", predictors=[spy], tracker="none")
    rows = _read_csv(tmp_path / "out" / "predictions.csv")
    assert rows and {int(r["step"]) % 2 for r in rows} == {0}  # recorded times only: every 0.2 s
    assert max(int(r["step"]) for r in rows) == 40
    hist, horizon, ctx = spy.calls[0]
    assert horizon == 40 and ctx.dt == pytest.approx(0.1) and hist.shape == (20, 4)
    # History at 0.1 s steps, interpolated between the 0.2 s samples: x advances v * 0.1 per row.
    np.testing.assert_allclose(np.diff(hist[:, 0]), 10.0 * 0.1, atol=1e-9)
    # First window: the earliest step with 1.9 s of history is step 10 (2.0 s); frame counts 0.1 s frames.
    assert ctx.frame == 20 and int(rows[0]["frame"]) == 20
    assert res["files"]["ZAM_Coarse-1_1_T-1"]["methods"]["spy"]["ade"] < 1e-9
    # Same motion recorded at 0.1 s gives the same errors (zero) at the shared look-aheads.
    fine = evaluate_real([_file(tmp_path, 0.1, 60)], tmp_path / "fine", predictors=[LocalCV()], tracker="none")
    assert fine["all"]["methods"]["cv_local"]["rmse_by_t"]["4.0"] < 1e-9


def test_other_vehicles_are_previous_round_predictions_realigned(tmp_path):
    sc = load_commonroad(_file(tmp_path, 0.1, 50))
    spy = Spy()
    run_windows(sc, [spy])
    by = {}
    for hist, _, ctx in spy.calls:
        by.setdefault(ctx.frame, []).append((hist, ctx))
    # At frame 30 both vehicles (ids 10, 11) are predicted; each sees the other.
    (h0, c0), (h1, c1) = by[30]
    assert set(c0.others) == {11} and set(c1.others) == {10}
    np.testing.assert_allclose(c0.others_pos[11], h1[-1, :2])
    # Constant speed: the previous round's CV prediction, re-aligned to t + k * 0.1 s, equals the CV from now.
    want = h1[-1, :2] + np.outer(0.1 * np.arange(1, 41), [6.0, 0.0])
    np.testing.assert_allclose(c0.others[11], want, atol=1e-9)
    # Vehicle 11 starts at step 5 and has a full history from step 24; before that it is a CV obstacle.
    (only,) = by[20]
    assert set(only[1].others) == {11} and only[1].others[11].shape == (40, 2)


class StandStill(Spy):
    """A Spy that predicts every vehicle to stop where it is (a prediction no constant-velocity track equals)."""

    name = "stand"

    def predict(self, history, horizon, ctx):
        self.calls.append((np.array(history), horizon, ctx))
        return Prediction(self.name, np.repeat(np.asarray(history)[-1:, :2], horizon, axis=0))


@pytest.mark.parametrize("others", ["predicted", "cv"])
def test_other_vehicles_as_predictions_or_as_cv_of_their_tracked_states(tmp_path, others):
    stand = StandStill()
    evaluate_real([_file(tmp_path, 0.1, 50)], tmp_path / "out", predictors=[stand], others=others)
    by = {}
    for hist, _, ctx in stand.calls:  # per frame in the order of the windows: vehicle 10, then 11
        by.setdefault(ctx.frame, []).append((hist, ctx))
    (h0, c0), (h1, _) = by[30]
    (_, _), (p1, _) = by[29]
    if others == "predicted":  # the previous round's stand-still prediction of 11, from its position then
        np.testing.assert_allclose(c0.others[11], np.repeat(p1[-1:, :2], 40, axis=0), atol=1e-9)
    else:  # driving on from the tracked state that 11's own window hands its predictors now
        x, y, yaw, v = h1[-1]
        np.testing.assert_allclose(c0.others[11], np.array([x, y]) + v * np.outer(0.1 * np.arange(1, 41),
                                                                                  [math.cos(yaw), math.sin(yaw)]))
        assert v == pytest.approx(6.0, abs=0.1) and not np.allclose(c0.others[11], c0.others[11][0])
    with pytest.raises(ValueError, match="--others = 'bogus'"):
        run_windows(load_commonroad(_file(tmp_path, 0.1, 50)), [LocalCV()], others="bogus")


def test_with_cv_others_a_vehicle_is_predicted_alike_whichever_others_are_evaluated(tmp_path):
    src, bid = _file(tmp_path, 0.1, 50), "ZAM_Straight-1_1_T-1"
    seen = {}
    for others in ("predicted", "cv"):
        for agents in (None, {bid: {10}}):  # every vehicle, or vehicle 10 only (11 stays in the scene)
            stand = StandStill()
            evaluate_real([src], tmp_path / f"{others}{agents is None}", predictors=[stand], agents=agents,
                          others=others)
            seen[(others, agents is None)] = {c.frame: c.others[11] for _, _, c in stand.calls if 11 in c.others}
    for others in ("predicted", "cv"):
        alone, every = seen[(others, False)], seen[(others, True)]
        assert sorted(alone) == sorted(every) and len(alone) > 20
        same = all(np.array_equal(alone[f], every[f]) for f in alone)
        assert same == (others == "cv")  # predicted: 11's own (stand-still) prediction only when 11 is evaluated


def test_peachtree_context_has_light_phases_and_policy_summary(tmp_path):
    spy = Spy()
    res = evaluate_real([PEACH], tmp_path / "out", predictors=[spy])
    frames = {ctx.frame: ctx for _, _, ctx in spy.calls}
    ctx = frames[min(frames)]
    assert isinstance(ctx, PredictContext) and len(ctx.light_phases) == 4 and ctx.lanemap is not None
    # Light 43920 (index 2): timeOffset 590 of a 400/30/570-step cycle -> amber until step 20, then red.
    assert frames[19].light_phases[2] == LightPhase.AMBER and frames[40].light_phases[2] == LightPhase.RED
    s = res["files"]["USA_Peach-4_8_T-1"]["methods"]["spy"]
    assert s["policy_mean_probs"]["FORWARD"] == pytest.approx(0.7)
    assert s["policy_counts"]["FORWARD"] == s["n_windows"] == res["files"]["USA_Peach-4_8_T-1"]["n_windows"]
    assert "Predicted policy distribution" in (tmp_path / "out" / "results.md").read_text()


@pytest.mark.skipif(ConstantVelocity is None, reason="predictor.baselines not available")
def test_baselines_on_real_file_and_determinism(tmp_path):
    preds = [ConstantVelocity(), CTRV(), PolyFit()]
    a = evaluate_real([LANKER], tmp_path / "a", predictors=preds)
    b = evaluate_real([LANKER], tmp_path / "b", predictors=preds)
    assert (tmp_path / "a" / "predictions.csv").read_bytes() == (tmp_path / "b" / "predictions.csv").read_bytes()
    assert a == b
    m = a["files"]["USA_Lanker-1_1_T-1"]["methods"]
    for name in ("cv", "ctrv", "poly"):
        s = m[name]
        assert s["n_windows"] > 300 and 0 < s["ade"] < s["fde"] < 10
        assert s["rmse_by_t"]["0.1"] < s["rmse_by_t"]["1.0"] < s["rmse_by_t"]["2.0"]
        assert 0 <= s["miss_rate"] <= 1
    assert "4.0" not in m["cv"]["rmse_by_t"]  # Lanker tracks are 4 s long: horizons end at 2.1 s


def test_summarize_counts_variable_horizons():
    e = [np.array([1.0, 2.0]), np.array([3.0])]
    s = [np.array([1, 2]), np.array([1])]
    out = summarize_windows(e, s, horizon=2)
    assert out["rmse_by_t"] == {"0.1": pytest.approx(math.sqrt(5.0)), "0.2": pytest.approx(2.0)}
    assert out["ade"] == pytest.approx(2.25) and out["fde"] == pytest.approx(2.5)
    assert out["miss_rate"] == pytest.approx(0.5) and out["n_full_horizon"] == 1 and out["fde_full_horizon"] == 2.0


def test_cli_evaluate_real(tmp_path, capsys):
    src = _file(tmp_path, 0.1, 30)
    rc = main(["evaluate-real", str(src), "--out", str(tmp_path / "cli"), "--methods", "cv", "--quiet"])
    assert rc == 0 and (tmp_path / "cli" / "results.md").exists()
    assert "cv:" in capsys.readouterr().out
    assert main(["evaluate-real", str(src), "--out", str(tmp_path / "cli"), "--methods", "nope", "--quiet"]) == 2


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="no files"):
        evaluate_real([], tmp_path)
    src = _file(tmp_path, 0.1, 30)
    with pytest.raises(ValueError, match="unique"):
        evaluate_real([src], tmp_path, predictors=[LocalCV(), LocalCV()])
    res = evaluate_real([src, src], tmp_path / "twice", predictors=[LocalCV()])
    assert list(res["files"]) == ["ZAM_Straight-1_1_T-1"] and "repeats" in res["skipped"][str(src)]
    with pytest.raises(ValueError, match=r"--obs-s = nan; expected a finite multiple of 0.1 s"):
        evaluate_real([src], tmp_path, obs_s=float("nan"), predictors=[LocalCV()])


def test_vehicle_split_and_agent_selection(tmp_path):
    sc = load_commonroad(LANKER)
    train, test = vehicle_split(sc, 0.5, seed=3)
    assert train.isdisjoint(test) and train | test == {tr.obstacle_id for tr in sc.tracks} and len(test) == 12
    assert vehicle_split(sc, 0.5, seed=3) == (train, test) and vehicle_split(sc, 0.5, seed=4) != (train, test)
    spy = Spy()
    res = evaluate_real([LANKER], tmp_path / "out", predictors=[spy], agents={sc.benchmark_id: test})
    block = res["files"][sc.benchmark_id]
    assert block["agents"] == sorted(test)
    assert block["n_windows"] == len(track_windows(sc, agents=test)) < len(track_windows(sc))
    # Train-side vehicles are not predicted but remain moving obstacles in the context.
    seen_others = set().union(*(ctx.others for _, _, ctx in spy.calls))
    assert seen_others & train
    rows = _read_csv(tmp_path / "out" / "predictions.csv")
    assert {int(r["agent_id"]) for r in rows} <= test


def test_cli_runs_the_two_level_predictor_on_a_commonroad_map(tmp_path):
    pytest.importorskip("predictor.ours")
    src = _file(tmp_path, 0.1, 26)
    out = tmp_path / "ours"
    assert main(["evaluate-real", str(src), "--out", str(out), "--ours", "--methods", "cv,ours_no_policy", "--quiet"]) == 0
    m = json.loads((out / "results.json").read_text())["all"]["methods"]
    assert m["ours_no_policy"]["n_windows"] == m["cv"]["n_windows"] == 2 * 6
    assert m["ours_no_policy"]["ade"] < 1.0  # constant speed on a straight lane


def test_cli_finetune_rows_on_test_vehicles_only(tmp_path):
    pytest.importorskip("predictor.ours")
    import torch

    from predictor.network import load_policy_net
    from tests.predictor.test_finetune import tiny_net

    src_net = tmp_path / "net.pt"
    torch.save(tiny_net().checkpoint(), src_net)
    out = tmp_path / "ft"
    assert main(["evaluate-real", str(PEACH), "--out", str(out), "--policy-net", str(src_net), "--finetune",
                 "--finetune-epochs", "1", "--finetune-lr", "1e-3", "--methods", "cv,ours,ours_finetuned",
                 "--quiet"]) == 0
    tuned = load_policy_net(out / "policy_net_finetuned.pt")  # weights_only load
    orig = load_policy_net(src_net)
    assert any(not torch.equal(v, orig.state_dict()[k]) for k, v in tuned.state_dict().items())
    js = json.loads((out / "results.json").read_text())
    sc = load_commonroad(PEACH)
    train, test = vehicle_split(sc, 0.5, 0)
    assert js["finetune"]["finetune_vehicles"][sc.benchmark_id] == sorted(train) and js["finetune"]["n_windows"] > 0
    block = js["files"][sc.benchmark_id]
    assert block["agents"] == sorted(test)
    m = js["all"]["methods"]
    assert m["ours"]["n_windows"] == m["ours_finetuned"]["n_windows"] == m["cv"]["n_windows"] == block["n_windows"] > 0
    rows = _read_csv(out / "predictions.csv")
    assert {r["method"] for r in rows} == {"cv", "ours", "ours_finetuned"}
    assert {int(r["agent_id"]) for r in rows} <= test and not {int(r["agent_id"]) for r in rows} & train
    md = (out / "results.md").read_text()
    assert "sim-to-real" in md and "| ours_finetuned |" in md and "| ours |" in md
    assert main(["evaluate-real", str(PEACH), "--out", str(out), "--finetune", "--obs-s", "nan", "--quiet"]) == 2


# ------------------------------------------------------------------------------------------ tracking front end
def test_every_method_gets_the_same_tracked_history(tmp_path):
    a, b = Spy(), Spy()
    b.name = "spy2"
    evaluate_real([_file(tmp_path, 0.1, 40)], tmp_path / "out", predictors=[a, b])
    raw = Spy()
    evaluate_real([_file(tmp_path, 0.1, 40)], tmp_path / "raw", predictors=[raw], tracker="none")
    assert len(a.calls) == len(b.calls) == len(raw.calls) > 0
    for (ha, _, ca), (hb, _, cb), (hr, _, _) in zip(a.calls, b.calls, raw.calls):
        assert ca.frame == cb.frame and np.array_equal(ha, hb)  # the same input for every method
        assert ha.shape == hr.shape and not np.array_equal(ha, hr)  # smoothed, not the recording
        np.testing.assert_allclose(ha[:, :2], hr[:, :2], atol=0.05)  # noise-free constant speed: kept
        np.testing.assert_allclose(ha[:, 3], hr[:, 3], atol=0.1)  # speed from the positions


def test_recorded_pedestrians_enter_as_pedestrians_not_vehicles(tmp_path):
    n = 60
    steps = np.arange(n)
    walker = Track(50, steps, np.stack([np.full(n, 60.0), -6.0 + 1.4 * 0.1 * steps], axis=1), np.full(n, math.pi / 2),
                   np.full(n, 1.4), 0.5, 0.5, "pedestrian")  # walks north across the road at x = 60
    path = tmp_path / "ZAM_Walk-1_1_T-1.xml"
    write_commonroad(path, _road(), [*_straight_tracks(0.1, n), walker], 0.1, "ZAM_Walk-1_1_T-1")
    sc = load_commonroad(path)
    assert {t.obstacle_id: t.kind for t in sc.tracks}[50] == "pedestrian"
    spy = Spy()
    run_windows(sc, [spy], obs_s=2.0, horizon_s=1.0)
    assert spy.calls and all(50 not in ctx.others and 50 not in ctx.others_pos for _, _, ctx in spy.calls)
    seen = [(horizon, ctx) for _, horizon, ctx in spy.calls if ctx.frame < n]  # the walker's steps
    assert len(seen) > 40 and all(not ctx.pedestrians for _, _, ctx in spy.calls if ctx.frame >= n)
    for horizon, ctx in seen:
        ped = ctx.pedestrians[50]
        f = ctx.frame
        assert ped.shape == (horizon + 1, 2)
        np.testing.assert_allclose(ped[0], walker.xy[f], atol=1e-9)  # row 0 now, then walking on north
        np.testing.assert_allclose(ped[1] - ped[0], [0.0, 0.14], atol=1e-6)
        assert 50 in ctx.pedestrian_ages
    on_road = [ctx.pedestrian_ages[50] for _, ctx in seen if np.isfinite(ctx.pedestrian_ages[50])]
    assert on_road and max(on_road) > 0  # its walk reached the road while observed: the clock runs
    assert 50 not in {w["agent_id"] for w in track_windows(sc)}  # not evaluated as a vehicle


@pytest.mark.parametrize("dt", [0.04, 0.05, 0.1, 0.2, 0.25, 0.5])
def test_any_time_step_that_divides_the_horizon(tmp_path, dt):
    n = round(8.0 / dt) + 1  # 8 s of constant-speed driving
    res = evaluate_real([_file(tmp_path, dt, n, name="ZAM_Step-1_1_T-1")], tmp_path / "out", predictors=[LocalCV()])
    rows = _read_csv(tmp_path / "out" / "predictions.csv")
    starts = {(r["frame"], r["agent_id"]) for r in rows}
    assert len({(r["frame"], r["agent_id"], r["step"]) for r in rows}) == len(rows)  # one window per 0.1 s frame
    assert len(starts) == res["all"]["methods"]["cv_local"]["n_windows"]
    if dt < 0.1:  # about one window per frame and vehicle, not one per recorded step
        assert len({f for f, _ in starts}) == pytest.approx((8.0 - 2.0) / 0.1, abs=3)
    s = res["all"]["methods"]["cv_local"]
    recorded = {f"{t:.1f}" for t in (0.5, 1.0, 2.0, 3.0, 4.0) if abs(t / dt - round(t / dt)) < 1e-9}
    assert recorded <= set(s["rmse_by_t"]) and "4.0" in recorded
    assert s["n_windows"] > 0 and s["rmse_by_t"]["4.0"] < 0.2  # the tracked history keeps the constant speed
    assert res["files"]["ZAM_Step-1_1_T-1"]["untracked_windows"] == 0


# ------------------------------------------------------------------------------------------ messy and bad files
def test_messy_files_are_read_with_warnings_and_unreadable_ones_skipped(tmp_path):
    files = [TEST_DATA / "messy_duplicate_ids.xml", TEST_DATA / "truncated.xml", tmp_path, TEST_DATA / "messy_tracks.xml",
             TEST_DATA / "entity_bomb.xml"]
    res = evaluate_real(files, tmp_path / "out", predictors=[LocalCV()])
    assert sorted(res["files"]) == ["ZAM_MessyIds-1_1_T-1", "ZAM_MessyTracks-1_1_T-1"]
    assert set(res["skipped"]) == {str(TEST_DATA / "truncated.xml"), str(tmp_path), str(TEST_DATA / "entity_bomb.xml")}
    assert "is a folder" in res["skipped"][str(tmp_path)] and "DOCTYPE" in res["skipped"][str(TEST_DATA / "entity_bomb.xml")]
    ids = res["files"]["ZAM_MessyIds-1_1_T-1"]
    assert ids["warning_counts"] == {"duplicate id": 3}
    assert any('messy_duplicate_ids.xml: <dynamicObstacle id="373"> id 373 repeats' in w for w in ids["warnings"])
    js = json.loads((tmp_path / "out" / "results.json").read_text())
    assert js["files"]["ZAM_MessyTracks-1_1_T-1"]["warning_counts"]["track gap"] == 2 and len(js["skipped"]) == 3
    md = (tmp_path / "out" / "results.md").read_text()
    assert "3 x duplicate id" in md and "SKIPPED" in md and "truncated.xml" in md


def test_cli_exit_code_is_nonzero_only_when_nothing_could_be_evaluated(tmp_path, capsys):
    ok, bad = TEST_DATA / "messy_tracks.xml", TEST_DATA / "truncated.xml"
    assert main(["evaluate-real", str(ok), str(bad), "--out", str(tmp_path / "a"), "--methods", "cv", "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "skipped" in err and "truncated.xml" in err and "warning" in err
    assert main(["evaluate-real", str(bad), str(tmp_path), "--out", str(tmp_path / "b"), "--methods", "cv", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "FILES: no file could be evaluated" in err[0] and "is a folder" in err[0]
    assert not (tmp_path / "b").exists()


@pytest.mark.parametrize("flag, value", [("--obs-s", "nan"), ("--horizon-s", "1e308"), ("--obs-s", "0.15"),
                                         ("--horizon-s", "-1")])
def test_cli_window_flags_are_one_line_errors(tmp_path, capsys, flag, value):
    src = _file(tmp_path, 0.1, 30)
    assert main(["evaluate-real", str(src), "--out", str(tmp_path / "o"), flag, value, "--methods", "cv", "--quiet"]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert f"{flag} = {float(value)!r}" in line and "expected a finite multiple of 0.1 s" in line


def test_defaults_run_every_method_from_the_shipped_checkpoints(tmp_path):
    assert [p.name for p in shipped_files()] == ["USA_Lanker-1_1_T-1.xml", "USA_Peach-4_8_T-1.xml", "USA_US101-4_1_T-1.xml"]
    assert all(ROOT in p.parents for p in shipped_files() + [SHIPPED_POLICY_NET, SHIPPED_RNN])
    src = _file(tmp_path, 0.1, 26)
    out = tmp_path / "all"
    assert main(["evaluate-real", str(src), "--out", str(out), "--quiet"]) == 0
    js = json.loads((out / "results.json").read_text())
    assert js["methods"] == ["cv", "ctrv", "poly", "lane_cv", "rnn", "ours", "ours_no_residual"] and js["tracker"] == "kalman"
    assert js["residual_corrected"] == ["ours"]
    assert all(s["n_windows"] == 12 for s in js["all"]["methods"].values())
    off = tmp_path / "off"  # --residual off: ours is the plain predictor, so it equals what ours_no_residual was
    assert main(["evaluate-real", str(src), "--out", str(off), "--quiet", "--residual", "off"]) == 0
    js_off = json.loads((off / "results.json").read_text())
    assert js_off["methods"] == ["cv", "ctrv", "poly", "lane_cv", "rnn", "ours"] and js_off["residual_corrected"] == []
    assert js_off["all"]["methods"]["ours"]["rmse_by_t"] == js["all"]["methods"]["ours_no_residual"]["rmse_by_t"]
    auto = tmp_path / "auto"  # the file's own position noise: estimated (a constant-speed file: the floor), reported
    assert main(["evaluate-real", str(src), "--out", str(auto), "--quiet", "--tracker", "kalman-auto", "--methods", "cv"]) == 0
    block = next(iter(json.loads((auto / "results.json").read_text())["files"].values()))
    assert 0 < block["tracker_pos_sigma_m"] <= 0.01 and "estimated" in (auto / "results.md").read_text()


# ------------------------------------------------------------------------ fine-tuning and calibration on a split
def test_real_problems_are_what_evaluate_real_scores(tmp_path):
    from experiments.fit_weights import objective
    from experiments.real import real_problems
    from predictor.registry import build_predictors

    src = _file(tmp_path, 0.1, 70, speeds=(10.0, 6.0, 8.0), start_steps=(0, 5, 12))
    sc = load_commonroad(src)
    ours = build_predictors(["ours"], SHIPPED_POLICY_NET)[0]  # the fit's problems: ours without its residual correction
    problems = real_problems(sc, ours, {11, 12})
    windows = track_windows(sc, agents={11, 12})
    assert len(problems) == len(windows) > 0 and all(fut.shape == (40, 2) for *_, fut in problems)
    evaluate_real([src], tmp_path / "out", predictors=[ours], agents={sc.benchmark_id: {11, 12}})
    err = [(float(r["x_pred"]) - float(r["x_true"])) ** 2 + (float(r["y_pred"]) - float(r["y_true"])) ** 2
           for r in _read_csv(tmp_path / "out" / "predictions.csv") if int(r["step"]) in (10, 20, 30, 40)]
    assert objective(ours, problems) == pytest.approx(float(np.mean(err)), rel=1e-9)


def test_cli_finetune_calibrates_ours_and_finetunes_the_rnn(tmp_path):
    from predictor.rnn import load_rnn

    src = _file(tmp_path, 0.1, 80, speeds=(10.0, 6.0, 8.0, 9.0), start_steps=(0, 5, 12, 3))
    out = tmp_path / "ft"
    assert main(["evaluate-real", str(src), "--out", str(out), "--finetune", "--finetune-epochs", "2",
                 "--methods", "cv,ours,ours_calibrated,rnn,rnn_finetuned", "--quiet"]) == 0
    js = json.loads((out / "results.json").read_text())
    cal = json.loads((out / "ours_params_calibrated.json").read_text())
    assert cal["problems"] == js["finetune"]["calibration"]["problems"] > 0
    assert cal["objective_fitted_m2"] <= cal["objective_start_m2"]
    tuned, orig = load_rnn(out / "rnn_finetuned.pt"), load_rnn(SHIPPED_RNN)  # weights_only loads
    assert any(not np.array_equal(v.numpy(), orig.state_dict()[k].numpy()) for k, v in tuned.state_dict().items())
    assert js["finetune"]["rnn_finetune"]["n_windows"] > 0
    sc = load_commonroad(src)
    train, test = vehicle_split(sc, 0.5, 0)
    m = js["all"]["methods"]
    assert {m[k]["n_windows"] for k in ("cv", "ours", "ours_calibrated", "rnn", "rnn_finetuned")} == {
        js["files"][sc.benchmark_id]["n_windows"]}
    assert {int(r["agent_id"]) for r in _read_csv(out / "predictions.csv")} <= test
    md = (out / "results.md").read_text()
    assert "`ours_calibrated`" in md and "`rnn_finetuned`" in md and "| ours_calibrated |" in md
    assert main(["evaluate-real", str(src), "--out", str(out), "--finetune", "--calibrate-passes", "-1",
                 "--quiet"]) == 2


def test_fold_1_tests_the_other_side_and_folds_pool(tmp_path, capsys):
    from experiments.real_report import main as report_main
    from experiments.real_report import pool_folds

    src = _file(tmp_path, 0.1, 80, speeds=(10.0, 6.0, 8.0, 9.0), start_steps=(0, 5, 12, 3))
    sc = load_commonroad(src)
    train, test = vehicle_split(sc, 0.5, 0)
    for fold, side in ((0, test), (1, train)):
        assert main(["evaluate-real", str(src), "--out", str(tmp_path / f"f{fold}"), "--finetune", "--finetune-fold",
                     str(fold), "--finetune-epochs", "1", "--methods", "cv", "--calibrate-passes", "0", "--quiet"]) == 0
        js = json.loads((tmp_path / f"f{fold}" / "results.json").read_text())
        assert js["files"][sc.benchmark_id]["agents"] == sorted(side) and js["finetune"]["fold"] == fold
    a, b = (json.loads((tmp_path / f"f{k}" / "results.json").read_text()) for k in (0, 1))
    pooled = pool_folds([a, b])["cv"]
    whole = evaluate_real([src], tmp_path / "whole", predictors=[ConstantVelocity()])["all"]["methods"]["cv"]
    assert pooled["count_by_t"] == whole["count_by_t"]  # the folds test every vehicle once
    for t, r in whole["rmse_by_t"].items():
        assert pooled["rmse_by_t"][t] == pytest.approx(r, rel=1e-9)
    capsys.readouterr()
    assert report_main(["pool", str(tmp_path / "f0"), str(tmp_path / "f1")]) == 0 and "| cv |" in capsys.readouterr().out
    assert report_main(["pool", str(tmp_path / "nope")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nope" in err[0] and "results.json" in err[0]
    assert main(["evaluate-real", str(src), "--out", str(tmp_path / "x"), "--finetune", "--finetune-fold", "2",
                 "--quiet"]) == 2
