"""Multimodal forecasts: the Modes record, the min-k metrics, pairing, predictions_multi.csv, the episode cache,
lane_cv over every reachable lane sequence, the K-mode RNN, ours' modes, and the report's tables and goals."""

import math

import numpy as np
import pytest
import torch

from experiments.episode_cache import load_log, save_log
from experiments.report import multimodal_goals, multimodal_table, real_multimodal_markdown
from predictor import metrics
from predictor.base import Modes, PredictContext, Prediction
from predictor.baselines import LaneCV
from predictor.evaluation import (
    MULTI_CSV_HEADER,
    EpisodeLog,
    mode_errors,
    mode_rows,
    modes_of,
    multi_csv_rows,
    multi_csv_text,
    pack_modes,
    pair_modes,
    record_prediction,
    summarize,
    summarize_modes,
    summarize_windows,
)
from predictor.modes import ModeSpec, multimodal_set, speed_variant
from predictor.ours import OursPredictor, heading_anchor
from predictor.rnn import RNNEncoderDecoder, RNNPredictor, rnn_from_checkpoint
from predictor.train import TrainConfig, fit_rnn, unpack_heads, wta_loss
from tests.factories import four_way, straight_road


def _line(v, n=40, y=0.0, dt=0.1):
    """(n, 2) positions of straight motion at v along +x from (0, y)."""
    t = dt * np.arange(1, n + 1)
    return np.stack([v * t, np.full(n, y)], axis=1)


# ------------------------------------------------------------------------------------------- Modes
def test_modes_validate_and_top_k_renormalises():
    m = Modes(np.zeros((3, 4, 2)), [0.2, 0.5, 0.3], labels=("a", "b", "c"))
    top = m.top(2)
    assert top.labels == ("b", "c") and np.allclose(top.probs, [0.625, 0.375])
    assert len(m.top(10)) == 3
    with pytest.raises(ValueError, match="summing to 1"):
        Modes(np.zeros((2, 4, 2)), [0.5, 0.6])
    with pytest.raises(ValueError, match=r"\(K, H, 2\)"):
        Modes(np.zeros((4, 2)), [1.0])
    with pytest.raises(ValueError, match="covariances"):
        Modes(np.zeros((1, 4, 2)), [1.0], cov=np.zeros((1, 4, 2, 2)))
    with pytest.raises(ValueError, match="horizon 5"):
        Prediction("x", np.zeros((5, 2)), modes=m)


# ----------------------------------------------------------------------------------------- metrics
def test_min_k_scores_by_hand():
    e = np.array([[[1.0, 2.0, 3.0], [0.5, 0.5, 0.5], [np.nan] * 3]])  # mode 2 absent
    p = np.array([[0.6, 0.4, 0.0]])
    k1 = metrics.multimodal_scores(e, p, 1)
    assert k1["min_fde"][0] == 3.0 and k1["min_ade"][0] == 2.0 and k1["miss"][0] == 1.0
    assert k1["brier_min_fde"][0] == pytest.approx(3.0)  # one mode renormalised to p = 1
    k6 = metrics.multimodal_scores(e, p, 6)
    assert k6["min_fde"][0] == 0.5 and k6["miss"][0] == 0.0
    assert k6["brier_min_fde"][0] == pytest.approx(0.5 + 0.6**2)


def test_end_point_nll_is_the_gaussian_mixture():
    e = np.array([[[1.0], [2.0]]])
    p = np.array([[0.7, 0.3]])
    diff = np.array([[[1.0, 0.0], [0.0, 2.0]]])
    cov = np.array([[np.diag([1.0, 4.0]), np.diag([2.0, 2.0])]])
    ll = metrics.gaussian_log_pdf(diff, cov)
    pdf = [math.exp(-0.5 * 1.0) / (2 * math.pi * 2.0), math.exp(-0.5 * 4.0 / 2.0) / (2 * math.pi * 2.0)]
    want = -math.log(0.7 * pdf[0] + 0.3 * pdf[1])
    assert metrics.multimodal_scores(e, p, 6, end_log_lik=ll)["nll"][0] == pytest.approx(want, rel=1e-9)
    with pytest.raises(ValueError, match="positive definite"):
        metrics.gaussian_log_pdf(diff, np.zeros((1, 2, 2, 2)))


# ------------------------------------------------------------------------------ pairing, CSV, cache
def _log_with_modes():
    log = EpisodeLog(case="c")
    true = _line(10.0, 50)
    log.tracks[0] = {f: (*true[f], 0.0, 10.0, 0.0, 0.0) for f in range(50)}
    pts = true[1:41]
    near = Modes(np.stack([pts + [0.0, 3.0], pts + [0.0, 0.1]]), [0.8, 0.2], labels=("FORWARD", "LANE_CHANGE_LEFT"))
    record_prediction(log, "multi", 0, 0, Prediction("multi", pts + [0.0, 1.5], modes=near))
    cov = np.broadcast_to(np.eye(2), (1, 40, 2, 2))
    record_prediction(log, "gauss", 0, 0, Prediction("gauss", pts, modes=Modes(pts[None] + [0.0, 1.0], [1.0], cov=cov)))
    record_prediction(log, "single", 0, 0, Prediction("single", pts + [0.0, 1.5]))
    return log


def test_pairing_scores_modes_and_a_single_method_as_one_mode():
    log = _log_with_modes()
    out = summarize([log], ("multi", "single"))
    mm = out["multimodal"]
    assert mm["multi"]["k1"]["min_fde"] == pytest.approx(3.0) and mm["multi"]["k6"]["min_fde"] == pytest.approx(0.1)
    assert mm["multi"]["k6"]["brier_min_fde"] == pytest.approx(0.1 + 0.8**2)
    assert mm["single"]["k6"]["min_fde"] == pytest.approx(out["methods"]["single"]["fde"])
    assert mm["multi"]["mean_modes"] == 2.0 and mm["single"]["mean_modes"] == 1.0


def test_multi_csv_rows_and_the_cache_keep_every_mode(tmp_path):
    log = _log_with_modes()
    text = multi_csv_rows(log)
    rows = [r.split(",") for r in text.strip().split("\n")]
    assert len(rows) == 3 * 40 and len(rows[0]) == len(MULTI_CSV_HEADER)
    assert rows[0][4:7] == ["0", "0.800000", "1"] and rows[40][4:6] == ["1", "0.200000"]
    assert multi_csv_text((), header=True).strip() == ",".join(MULTI_CSV_HEADER)
    assert multi_csv_rows(log, ("gauss",)).count("\n") == 40
    pack_modes(log)
    assert log.modes == [] and multi_csv_rows(log) == text
    save_log(tmp_path / "c.npz", log, "k")
    back = load_log(tmp_path / "c.npz", "k", "c")
    assert multi_csv_rows(back) == text
    (m,) = [v for key, v in modes_of(back).items() if key[0] == "multi"]
    assert np.allclose(m.probs, [0.8, 0.2])
    assert len(pair_modes(back, "single")) == 1
    nll = summarize([back], ("gauss", "multi"))["multimodal"]
    assert nll["gauss"]["k6"]["nll"] == pytest.approx(0.5 + math.log(2 * math.pi))  # unit Gaussian 1 m off
    assert "nll" not in nll["multi"]["k6"]


def test_mode_rows_without_truth_and_window_summaries():
    p = Prediction("x", _line(5.0, 4), modes=Modes(np.stack([_line(5.0, 4), _line(6.0, 4)]), [0.5, 0.5]))
    rows = mode_rows("case", "x", 7, 3, p)
    assert len(rows) == 8 and rows[0][-2:] == ("", "")
    items = [mode_errors(p, np.array([1, 2]), _line(6.0, 2))]
    s = summarize_windows([np.array([0.1, 0.2])], [np.array([1, 2])], 4, modes=items)
    assert s["multimodal"]["k6"]["min_fde"] == pytest.approx(0.0) and s["multimodal"]["k1"]["min_fde"] > 0
    assert summarize_modes([]) == {}


# ------------------------------------------------------------------------------------------ lane_cv
def _history_towards(lm, lane_id, s_end, v, n=40):
    ln = lm.lane(lane_id)
    c = ln.centerline
    seg = np.cumsum(np.r_[0, np.hypot(*np.diff(c, axis=0).T)])
    s = s_end - v * 0.1 * np.arange(n - 1, -1, -1)
    x, y = np.interp(s, seg, c[:, 0]), np.interp(s, seg, c[:, 1])
    yaw = np.full(n, math.atan2(c[-1, 1] - c[0, 1], c[-1, 0] - c[0, 0]))
    return np.stack([x, y, yaw, np.full(n, v)], axis=1)


def test_lane_cv_modes_cover_every_reachable_lane_sequence():
    town = four_way(2)
    lm = town.lanemap
    app = town.approach(0, "W")[0]
    hist = _history_towards(lm, app, lm.lane(app).length - 30.0, 10.0)
    ctx = PredictContext(lanemap=lm)
    p = LaneCV().predict(hist, 40, ctx)
    assert p.modes is not None and len(p.modes) >= 3  # straight on and at least one turn and a lane change
    assert "FORWARD" in p.modes.labels and abs(p.modes.probs.sum() - 1) < 1e-12
    fwd = p.modes.labels.index("FORWARD")
    assert np.array_equal(p.modes.points[fwd], p.points)  # the point forecast is the straight-on mode
    assert p.modes.probs[fwd] == p.modes.probs.max()  # curvature weighting: straight on is the most likely
    turns = [i for i, q in enumerate(p.modes.labels) if q.startswith("TURN")]
    assert turns and all(p.modes.probs[i] < p.modes.probs[fwd] for i in turns)
    uni = LaneCV(weighting="uniform").predict(hist, 40, ctx)
    assert np.allclose(uni.modes.probs, 1.0 / len(uni.modes))
    assert LaneCV().predict(hist, 40, PredictContext()).modes is None  # no map: plain cv
    with pytest.raises(ValueError, match="weighting"):
        LaneCV(weighting="bogus")


# ---------------------------------------------------------------------------------------------- rnn
def test_rnn_k_mode_head_checkpoint_and_predictor():
    torch.manual_seed(0)
    net = RNNEncoderDecoder(8, 1, 20, 40, 6)
    back = rnn_from_checkpoint(net.checkpoint())
    x = torch.randn(2, 20, 7)
    with torch.no_grad():
        a, b = net.forward_modes(x), back.forward_modes(x)
    assert all(torch.equal(u, v) for u, v in zip(a, b)) and a[1].shape == (2, 6, 40, 2)
    h = np.c_[np.linspace(0, 10, 40), np.zeros(40), np.zeros(40), np.full(40, 25.0)]  # faster than SPEED_REF
    p = RNNPredictor(back).predict(h, 45, PredictContext())
    assert p.modes.points.shape == (6, 45, 2) and abs(p.modes.probs.sum() - 1) < 1e-9
    old = RNNEncoderDecoder(8, 1, 20, 40).checkpoint()
    old["config"].pop("modes")  # a checkpoint from before the multi-head decoder
    assert RNNPredictor(rnn_from_checkpoint(old)).predict(h, 40, PredictContext()).modes is None
    with pytest.raises(ValueError, match="modes"):
        RNNEncoderDecoder(8, 1, 20, 40, -1)


def test_winner_takes_all_trains_only_the_closest_mode():
    y = torch.zeros(1, 3, 2)
    modes = torch.stack([torch.full((3, 2), 1.0), torch.full((3, 2), 0.1)])[None].requires_grad_()
    logits = torch.zeros(1, 2, requires_grad=True)
    wta_loss(modes, logits, y).backward()
    assert modes.grad[0, 0].abs().sum() == 0 and modes.grad[0, 1].abs().sum() > 0
    assert logits.grad[0, 1] < 0 < logits.grad[0, 0]  # the winner's logit goes up


def test_fit_rnn_with_modes_keeps_the_single_head_training_as_top_1():
    from predictor.dataset import build_samples, episode_from_arrays, split_episodes, synthetic_episode

    eps = [episode_from_arrays(synthetic_episode(s, label_lookahead=0)) for s in range(6)]
    tr, va = split_episodes(eps, 0.34, 0)
    tr, va = build_samples(tr, 20, stride=8), build_samples(va, 20, stride=8)
    cfg = TrainConfig(epochs=2, hidden=8, layers=1, progress=False)
    single, _ = fit_rnn(tr, va, cfg)
    net, rep = fit_rnn(tr, va, TrainConfig(epochs=2, hidden=8, layers=1, modes=3, progress=False))
    assert net.config["modes"] == 3 and math.isfinite(rep.val_min_fde) and rep.val_min_fde > 0
    assert rep.mode_epochs_run >= 1 and len(rep.mode_history) == rep.mode_epochs_run
    trunk = single.state_dict()
    assert all(torch.equal(v, net.state_dict()[key]) for key, v in trunk.items())  # top-1: bit-identical
    assert all(q.requires_grad for q in net.parameters())
    m, lg = unpack_heads(torch.zeros(4, 2 * 40 * 3 + 3), 3, 40)
    assert m.shape == (4, 3, 40, 2) and lg.shape == (4, 3)


# --------------------------------------------------------------------------------------------- ours
def test_ours_modes_are_its_policies_and_their_variants_and_the_point_forecast_stays_the_anchored_mean():
    lm = straight_road().lanemap
    hist = np.c_[np.linspace(40, 50, 40), np.full(40, -5.25), np.zeros(40), np.full(40, 10.0)]
    probs = np.array([0.5, 0.0, 0.0, 0.0, 0.5, 0.0])  # FORWARD vs LANE_CHANGE_LEFT
    ours = OursPredictor()
    p = ours._low_level(hist, probs, 40, PredictContext(lanemap=lm), (0.0, 0.0))
    raw = p.info["modes"]
    assert len(raw) == 2 and len(p.modes) == ours.mode_spec.k
    w = np.array([wk for _, wk, _ in raw])
    blend = heading_anchor(np.tensordot(w, np.stack([t for *_, t in raw]), axes=1), hist[-1], 0.1, ours.anchor_tau_s)
    assert np.array_equal(p.points, blend)  # the point forecast: the weighted mean of the policy modes
    at = {q: i for i, q in enumerate(p.modes.labels)}
    for q, _wk, t in raw:
        assert np.allclose(p.modes.points[at[q]], heading_anchor(t, hist[-1], 0.1, ours.anchor_tau_s))
    assert p.modes.probs[at["FORWARD"]] / p.modes.probs[at["LANE_CHANGE_LEFT"]] == pytest.approx(w[0] / w[1])
    assert p.modes.cov is not None and p.modes.cov[0, -1, 0, 0] > p.modes.cov[0, 0, 0, 0] > 0  # grows with t
    slow = p.modes.points[at["FORWARD a=-1.0"]]
    assert np.linalg.norm(slow[-1] - hist[-1, :2]) < np.linalg.norm(p.modes.points[at["FORWARD"]][-1] - hist[-1, :2])


def test_lane_change_and_yield_scales_discount_their_modes_by_their_factors():
    lm = straight_road().lanemap
    hist = np.c_[np.linspace(40, 50, 40), np.full(40, -5.25), np.zeros(40), np.full(40, 10.0)]
    probs = np.array([0.5, 0.0, 0.0, 0.0, 0.5, 0.0])  # FORWARD vs LANE_CHANGE_LEFT

    def weights(scale):
        p = OursPredictor(lane_change_scale=scale)._low_level(hist, probs, 40, PredictContext(lanemap=lm), (0.0, 0.0))
        return {q: wk for q, wk, _ in p.info["modes"]}

    full, half, none = weights(1.0), weights(0.5), weights(0.0)
    ratio = full["FORWARD"] / full["LANE_CHANGE_LEFT"]
    assert half["FORWARD"] / half["LANE_CHANGE_LEFT"] == pytest.approx(2.0 * ratio)
    assert list(none) == ["FORWARD"]  # no lane-change belief left: FORWARD alone
    only = np.array([0.0, 0.0, 0.0, 0.0, 1.0, 0.0])  # nothing but a lane change: kept rather than nothing at all
    assert np.array_equal(OursPredictor(lane_change_scale=0.0)._tempered(only), only)
    for bad in (-0.5, float("nan")):
        with pytest.raises(ValueError, match="lane_change_scale"):
            OursPredictor(lane_change_scale=bad)
        with pytest.raises(ValueError, match="yield_scale"):
            OursPredictor(yield_scale=bad)
    probs3 = np.array([0.4, 0.2, 0.1, 0.1, 0.1, 0.1])  # FORWARD, YIELD, the turns, the lane changes
    t = OursPredictor(yield_scale=0.5, lane_change_scale=0.5)._tempered(probs3)
    assert t.sum() == pytest.approx(1.0) and t[1] / t[0] == pytest.approx(0.25) and t[4] / t[2] == pytest.approx(0.5)


def test_speed_variant_retimes_the_path_and_never_reverses():
    state = np.array([0.0, 0.0, 0.0, 10.0])
    path = _line(10.0)
    fast = speed_variant(path, state, 1.0, 0.1)
    t = 0.1 * np.arange(1, 41)
    assert np.allclose(fast[:, 0], 10.0 * t + 0.5 * t**2) and np.allclose(fast[:, 1], 0.0)  # beyond the end too
    stop = speed_variant(path, state, -5.0, 0.1)
    assert np.all(np.diff(stop[:, 0]) >= 0) and stop[-1, 0] == pytest.approx(stop[25, 0])  # stops at t = 2 s
    standing = speed_variant(np.zeros((5, 2)), np.array([0.0, 0.0, np.pi / 2, 0.0]), 2.0, 0.1)
    assert np.allclose(standing[:, 0], 0.0, atol=1e-12) and standing[-1, 1] == pytest.approx(0.25)
    m = multimodal_set([path, path + [0.0, 3.5]], np.array([0.7, 0.3]), ("FORWARD", "LANE_CHANGE_LEFT"), state, 0.1,
                       ModeSpec(k=3, accels=(-1.0, 1.0), share=0.4))
    assert m.labels == ("FORWARD", "LANE_CHANGE_LEFT", "FORWARD a=-1.0")
    assert np.allclose(m.probs, np.array([0.42, 0.18, 0.14]) / 0.74)
    with pytest.raises(ValueError, match="share"):
        ModeSpec(share=1.0)


# ------------------------------------------------------------------------------------------- report
def test_report_table_and_goals():
    k = {"min_ade": 1.0, "min_fde": 2.0, "miss_rate": 0.3, "brier_min_fde": 2.5}
    mm = {"ours": {"n": 5, "mean_modes": 3.0, "k1": k, "k3": k, "k6": k},
          "lane_cv": {"n": 5, "mean_modes": 2.0, "k6": dict(k, min_fde=3.0, brier_min_fde=2.4)},
          "cv": {"n": 5, "mean_modes": 1.0, "k6": dict(k, brier_min_fde=1.0)}}
    lines = multimodal_table(mm)
    assert "minFDE_6" in lines[0] and lines[2].startswith("| **ours** | 5 | 3.0 |")
    res = {"cases": {"random_towns": {"kind": "towns", "held_out": True, "methods": {"ours": {"fde": 5.0}},
                                      "multimodal": mm}}}
    goals = {g["goal"]: g["met"] for g in multimodal_goals(res)}
    assert goals == {"minFDE_6 ours <= 0.5 x its top-1 FDE": True, "minFDE_6 ours <= 0.8 x lane_cv's": True,
                     "Brier-minFDE_6 ours < lane_cv's": False}  # cv has one mode: not a multimodal baseline
    real = {"all": {"methods": {"ours": {"multimodal": mm["ours"]}, "cv": {}}}, "files": {}}
    md = real_multimodal_markdown(real)
    assert "### all files" in md and "| **ours** | 5 |" in md and "| cv |" not in md
    assert real_multimodal_markdown({"all": {"methods": {"cv": {}}}}) == ""


def test_reproduce_writes_predictions_multi_csv_of_the_main_methods(tmp_path):
    from experiments.reproduce import _write_csv

    log = _log_with_modes()
    record_prediction(log, "lane_cv", 0, 0, Prediction("lane_cv", _line(10.0, 50)[1:41],
                                                       modes=Modes(_line(10.0, 50)[None, 1:41], [1.0])))
    n = _write_csv(tmp_path / "predictions_multi.csv", [log], ("lane_cv", "multi"), multi=True)
    lines = (tmp_path / "predictions_multi.csv").read_text().splitlines()
    assert lines[0] == ",".join(MULTI_CSV_HEADER) and n == 40 == len(lines) - 1  # "multi" is no main method
    assert all(ln.startswith("c,lane_cv,0,0,0,1.000000,") for ln in lines[1:])


def test_shipped_rnn_has_six_modes_on_its_single_head_network():
    from pathlib import Path

    ckpt = torch.load(Path(__file__).resolve().parents[2] / "assets" / "rnn.pt", weights_only=True)
    net = rnn_from_checkpoint(ckpt)
    assert net.config["modes"] == 6
    rep = ckpt["extra"]["report"]
    assert rep["val_min_fde"] < 0.5 * rep["val_fde"]  # the best of 6 modes vs the top-1 head, validation windows
    h = np.c_[np.linspace(0, 10, 40), np.zeros(40), np.zeros(40), np.full(40, 10.0)]
    p = RNNPredictor(net).predict(h, 40, PredictContext())
    assert len(p.modes) == 6 and np.all(p.modes.probs > 0)
