"""`--perception camera` in the experiments: detections.csv from drive, reproduce's config and paired RMSE."""

import csv
import json

import numpy as np
import pytest

from experiments.perception import DETECTIONS_HEADER, camera_vs_truth, check_perception
from experiments.reproduce import ReproduceConfig
from predictor.evaluation import EpisodeLog


def test_drive_with_camera_perception_writes_detections_csv(tmp_path):
    from experiments.drive import drive

    summary = drive(None, tmp_path, town_seed=3, seconds=1.5, video=False, methods=(), perception="camera")
    assert "detections.csv" in summary["files"] and "perception.json" in summary["files"]
    lines = (tmp_path / "detections.csv").read_text().splitlines()
    assert lines[0] == DETECTIONS_HEADER == "frame,time_s,track_id,kind,x,y,yaw,length,width,speed"
    rows = list(csv.DictReader(lines))
    assert rows, "no tracks in 1.5 s of a town"
    assert {r["kind"] for r in rows} <= {"car", "pedestrian"}
    assert all(int(r["track_id"]) >= 1 and float(r["speed"]) >= 0 for r in rows)
    # Every reported car is within 2 m of a true car at that frame (tracks.csv, same rear-axle convention).
    truth = {}
    for r in csv.DictReader((tmp_path / "tracks.csv").read_text().splitlines()):
        truth.setdefault(int(r["frame"]), []).append((float(r["x"]), float(r["y"])))
    for r in rows:
        if r["kind"] == "car":
            d = min(np.hypot(float(r["x"]) - x, float(r["y"]) - y) for x, y in truth[int(r["frame"])])
            assert d < 2.0
    scores = json.loads((tmp_path / "perception.json").read_text())
    assert set(scores) == {"tracker", "detector"}


def test_reproduce_config_takes_the_perception_and_names_a_bad_one():
    cfg = ReproduceConfig(perception="camera", methods=("ours", "cv"))
    assert cfg.scored_methods == ("ours", "cv", "ours@camera")
    assert ReproduceConfig(methods=("ours", "cv")).scored_methods == ("ours", "cv")
    assert cfg.key() != ReproduceConfig(methods=("ours", "cv")).key()
    with pytest.raises(ValueError, match="ReproduceConfig.perception.*'lidar'"):
        ReproduceConfig(perception="lidar")
    with pytest.raises(ValueError, match="--perception"):
        check_perception("radar")


def test_camera_vs_truth_pairs_the_same_predictions():
    log = EpisodeLog(case="x")
    log.tracks[5] = {f: (float(f), 0.0, 0.0, 10.0, 0.0, 0.0) for f in range(100)}
    fut = np.c_[np.arange(1, 41, dtype=float), np.zeros(40)]
    for f in (0, 10):
        log.preds.append(("ours", f, 5, fut + [f + 1.0, 0.0]))  # 1 m off at 4 s
        log.preds.append(("ours@camera", f, 5, fut + [f + 2.0, 0.0]))  # 2 m off
    log.preds.append(("ours", 20, 5, fut + 20.0))  # no camera partner: left out
    out = camera_vs_truth([log])
    assert out["n"] == 2 and out["rmse_a"] == pytest.approx(1.0) and out["ratio"] == pytest.approx(2.0)


def test_drive_camera_predictions_are_scored_by_the_true_agent(tmp_path):
    from experiments.drive import drive

    drive(None, tmp_path, town_seed=3, seconds=9.0, video=False, methods=("cv",), perception="camera", score_all=True)
    rows = list(csv.DictReader((tmp_path / "predictions.csv").read_text().splitlines()))
    assert rows, "no scored camera-fed prediction in 9 s (4 s history, 4 s future)"
    ids = {int(r["agent_id"]) for r in (csv.DictReader((tmp_path / "tracks.csv").read_text().splitlines()))}
    assert {int(r["agent_id"]) for r in rows} <= ids
    first = [r for r in rows if r["step"] == "1"]
    # One step ahead the constant-velocity forecast of a matched track is near the true agent.
    assert np.median([np.hypot(float(r["x_pred"]) - float(r["x_true"]), float(r["y_pred"]) - float(r["y_true"]))
                      for r in first]) < 0.5


def test_results_md_section_pools_the_towns_and_shows_the_paired_rmse():
    from experiments.report import perception_markdown

    sc = {"recall": 1.0, "precision": 0.5, "pos_err_median_m": 0.02, "pos_err_p95_m": 0.1, "heading_err_median_deg": 0.3,
          "heading_err_p95_deg": 2.0, "id_switches": 1, "n_truth": 10, "n_estimates": 10}
    res = {"perception": {"random_town_100000": sc, "random_town_100001": dict(sc, recall=0.5, n_truth=30, precision=1.0),
                          "curved_road": sc},
           "camera_vs_truth_rmse_4s": {"random_towns": {"rmse_a": 5.0, "rmse_b": 4.0, "ratio": 0.8}}}
    md = "\n".join(perception_markdown(res))
    towns = next(ln for ln in md.splitlines() if ln.startswith("| `random_towns`"))
    assert "| 0.625 | 0.750 |" in towns and "| 2 |" in towns and "5.00 -> 4.00 (0.80x)" in towns
    assert "| `curved_road` | 1.000 | 0.500 |" in md and md.count("\n| `") == 2


def test_depth_noise_reaches_the_camera_of_drive_and_reproduce_and_needs_camera_perception(tmp_path):
    from types import SimpleNamespace

    from experiments.drive import drive
    from experiments.perception import camera_scoring, camera_spec, parse_depth_noise

    assert parse_depth_noise("0.05,0.01") == (0.05, 0.01) and camera_spec("camera", (0.0, 0.0)) is None
    spec = camera_spec("camera", (0.05, 0.01))
    assert (spec.depth_sigma_m, spec.depth_sigma_rel) == (0.05, 0.01)
    with pytest.raises(ValueError, match="--depth-noise = 0.05,0.01 with perception 'truth'"):
        camera_spec("truth", (0.05, 0.01))
    with pytest.raises(ValueError, match="ReproduceConfig.depth_noise"):
        ReproduceConfig(depth_noise=(0.0, 0.02))
    cfg = ReproduceConfig(perception="camera", depth_noise=(0.0, 0.02), methods=("ours", "cv"))
    assert cfg.key() != ReproduceConfig(perception="camera", methods=("ours", "cv")).key()
    live = SimpleNamespace(predictors=[SimpleNamespace(name="ours")])  # camera_scoring reads only the predictors
    assert camera_scoring(cfg, EpisodeLog(case="x"), live, True, 10).spec.depth_sigma_rel == 0.02
    # End to end: the same drive with and without depth noise; the noisy detections differ but stay near the cars.
    rows = {}
    for name, noise in (("exact", (0.0, 0.0)), ("noisy", (0.05, 0.01))):
        drive(None, tmp_path / name, town_seed=3, seconds=1.0, video=False, methods=(), perception="camera",
              depth_noise=noise)
        rows[name] = list(csv.DictReader((tmp_path / name / "detections.csv").read_text().splitlines()))
    assert rows["exact"] and rows["noisy"] and rows["exact"] != rows["noisy"]
    truth = {}
    for r in csv.DictReader((tmp_path / "noisy" / "tracks.csv").read_text().splitlines()):
        truth.setdefault(int(r["frame"]), []).append((float(r["x"]), float(r["y"])))
    off = [min(np.hypot(float(r["x"]) - x, float(r["y"]) - y) for x, y in truth[int(r["frame"])])
           for r in rows["noisy"] if r["kind"] == "car"]
    assert off and np.median(off) < 0.5 and max(off) < 5.0  # a far car's few pixels can be metres off
