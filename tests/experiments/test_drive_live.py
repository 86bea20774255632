"""`trajpred drive` with the predictor live: reproduce's rows, drawn predictions, scenario files, drive scripts, cameras."""

from __future__ import annotations

import inspect
import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from experiments.cli import main
from experiments.drive import drive
from experiments.drive_media import draw_paths, prediction_paths
from predictor.base import Prediction
from sim.types import PLAYER_ID

ROOT = Path(__file__).resolve().parents[2]
SCRIPTED = ROOT / "sim" / "scenarios" / "scripted_left_turn.toml"
REPLAYED = ROOT / "sim" / "scenarios" / "replayed_left_turn.toml"
WHEEL = ROOT / "assets" / "drives" / "wheel_left_turn.toml"


def test_drive_writes_reproduces_ours_rows_for_the_same_case_and_frames(tmp_path):
    from experiments.live import run_case_episode
    from experiments.reproduce import ReproduceConfig
    from predictor.evaluation import CSV_HEADER, csv_rows

    s = drive("curved_road", tmp_path, seconds=9.0)
    lines = (tmp_path / "predictions.csv").read_text().splitlines()
    assert lines[0] == ",".join(CSV_HEADER)
    # reproduce's case runner, with more methods than the drive (ours goes first, so they do not change it)
    cfg = ReproduceConfig(methods=("ours", "cv"), cases=("curved_road",), n_towns=0)
    log = run_case_episode("curved_road", None, cfg, None, seconds=9.0)
    expected = csv_rows(log, ("ours",)).splitlines()
    assert len(expected) >= 40 * 10 and lines[1:] == expected
    from predictor.evaluation import MULTI_CSV_HEADER, multi_csv_rows

    multi = (tmp_path / "predictions_multi.csv").read_text().splitlines()  # every mode, as reproduce writes it
    assert multi[0] == ",".join(MULTI_CSV_HEADER) and multi[1:] == multi_csv_rows(log, ("ours",)).splitlines()
    assert len(multi) > len(lines)
    assert s["predictions"]["methods"] == ["ours"] and s["predictions"]["rounds_with_predictions"] > 40
    assert json.loads((tmp_path / "summary.json").read_text())["predictions"]["red_light_warnings"] == []


def test_no_predict_writes_no_predictions_and_the_same_tracks(tmp_path):
    a = drive("lane_change", tmp_path / "a", seconds=9.0, methods=("ours", "cv"))
    b = drive("lane_change", tmp_path / "b", seconds=9.0, methods=())
    assert (tmp_path / "a" / "tracks.csv").read_bytes() == (tmp_path / "b" / "tracks.csv").read_bytes()
    assert not (tmp_path / "b" / "predictions.csv").exists() and "predictions" not in b
    methods = {ln.split(",")[1] for ln in (tmp_path / "a" / "predictions.csv").read_text().splitlines()[1:]}
    assert methods == {"ours", "cv"} and a["predictions"]["methods"] == ["ours", "cv"]


def test_red_light_offence_warns_in_the_summary_and_on_the_console(tmp_path, capsys):
    assert main(["drive", "red_light_offence", "--out", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    warns = summary["predictions"]["red_light_warnings"]
    assert warns and all(w["agent_id"] == PLAYER_ID and w["method"] == "ours" for w in warns)
    assert "red-light warning at t = " in capsys.readouterr().out


def test_videos_and_rerun_show_the_predictions(tmp_path):
    out = tmp_path / "m"
    drive("curved_road", out, seconds=5.0, video=True, rerun=True, width=160, height=120, inset=True)
    drive("curved_road", tmp_path / "n", seconds=5.0, video=True, width=160, height=120, inset=True, methods=())
    for name in ("observer.mp4", "birdseye.mp4"):
        caps = [cv2.VideoCapture(str(d / name)) for d in (out, tmp_path / "n")]
        assert int(caps[0].get(cv2.CAP_PROP_FRAME_COUNT)) == 51
        for c in caps:
            c.set(cv2.CAP_PROP_POS_FRAMES, 45)
        (ok0, f0), (ok1, f1) = (c.read() for c in caps)
        assert ok0 and ok1 and np.abs(f0.astype(int) - f1.astype(int)).max() > 100  # the paths are drawn
    rerun = Path(sys.executable).parent / "rerun"
    if rerun.exists():
        text = subprocess.run([str(rerun), "rrd", "print", str(out / "episode.rrd")], capture_output=True,
                              text=True, timeout=120).stdout
        assert "/predictions/ours/0" in text and "/policy/0/FORWARD" in text


def test_modes_are_drawn_with_opacity_by_probability():
    pts = np.c_[np.arange(1, 41) * 1.0, np.zeros(40)]
    modes = [("FORWARD", 0.7, pts), ("TURN_LEFT", 0.3, pts + [0, 2.0]), ("YIELD", 0.01, pts * 0.5)]
    pred = Prediction("ours", pts, info={"modes": modes})
    paths = prediction_paths({0: {"ours": pred, "cv": Prediction("cv", pts)}})
    alphas = sorted(a for _, m, _, a in paths if m == "ours_mode")
    assert alphas == pytest.approx([0.15, 0.3, 0.7])  # the least probable mode is still visible
    assert [a for _, m, _, a in paths if m in ("ours", "cv")] == [1.0, 1.0]
    if "modes" in inspect.signature(Prediction).parameters:  # the multimodal field, where the predictor has it
        from predictor.base import Modes

        multi = Prediction("ours", pts, modes=Modes(np.stack([pts, pts + [0, 2.0]]), np.array([0.75, 0.25])))
        assert sorted(a for _, m, _, a in prediction_paths({0: {"ours": multi}}) if m == "ours_mode") == [0.25, 0.75]
    img = np.zeros((50, 80, 3), np.uint8)
    faint = draw_paths(img, [(np.array([[5.0, 10.0], [70.0, 10.0]]), (255, 255, 255), 0.3)])
    solid = draw_paths(img, [(np.array([[5.0, 10.0], [70.0, 10.0]]), (255, 255, 255), 1.0)])
    assert 60 < faint[10, 40].max() < 100 and solid[10, 40].max() == 255 and img.max() == 0


def test_a_scenario_file_runs_and_a_recording_script_goes_on_any_preset(tmp_path):
    # the scripted left turn's start with the wheel recording put on it = the shipped replayed file
    a = drive(str(REPLAYED), tmp_path / "a", seconds=3.0, methods=())
    b = drive(str(SCRIPTED), tmp_path / "b", seconds=3.0, methods=(), script=WHEEL)
    assert a["scenario"] == "replayed_left_turn" and b["scenario"] == "scripted_left_turn"
    assert (tmp_path / "a" / "tracks.csv").read_bytes() == (tmp_path / "b" / "tracks.csv").read_bytes()
    c = drive("curved_road", tmp_path / "c", methods=(), script=WHEEL)  # a recording's length by default
    assert c["frames"] == 201


def test_a_timeline_script_changes_the_preset_drive(tmp_path):
    drive("lane_change", tmp_path / "a", seconds=8.0, methods=())
    drive("lane_change", tmp_path / "b", seconds=8.0, methods=(), script=ROOT / "assets" / "drives" / "overtake.toml")
    assert (tmp_path / "a" / "tracks.csv").read_bytes() != (tmp_path / "b" / "tracks.csv").read_bytes()


def test_bad_scenario_files_and_scripts_are_one_line_errors(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    text = SCRIPTED.read_text().replace("../../assets/drives/left_turn.toml", (ROOT / "assets/drives/left_turn.toml").as_posix())
    bad.write_text(text.replace("duration_s = 24.0", "duration_s = -2.0"))
    assert main(["drive", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "bad.toml" in err and "duration_s" in err and "-2.0" in err
    assert main(["drive", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "missing.toml" in capsys.readouterr().err
    script = tmp_path / "s.toml"
    script.write_text("[recording]\nsteer = [0.0, 2.0]\npedal = [0.1, 0.1]\n")
    assert main(["drive", "curved_road", "--script", str(script), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "s.toml" in err and "steer[1]" in err and "2.0" in err
    assert main(["drive", "curved_road", "--methods", "ours,nope", "--out", str(tmp_path / "o")]) == 2
    assert "nope" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_scenarios_lists_presets_files_and_scripts_one_line_each(capsys):
    from sim.scenario import PRESETS

    assert main(["scenarios"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert {ln.split()[1] for ln in lines if ln.startswith("preset")} == set(PRESETS)
    assert any("sim/scenarios/scripted_left_turn.toml" in ln for ln in lines)
    assert any("assets/drives/wheel_left_turn.toml" in ln and "(recording)" in ln for ln in lines)


def test_the_chase_camera_frames_the_player_larger_than_the_observer_camera():
    from controllers.build import scenario_episode
    from sim.render import RenderSettings, SceneRenderer
    from sim.scenario import get_scenario

    ep = scenario_episode(get_scenario("curved_road"))
    for _ in range(5):
        ep.step()
    me = ep.snapshot.agent(PLAYER_ID)
    with SceneRenderer(ep.world, RenderSettings(width=160, height=120)) as r:
        chase = np.count_nonzero(r.chase(ep.world, (me.x, me.y, me.yaw), seg=True).seg == PLAYER_ID)
        observer = np.count_nonzero(r.observer(ep.world, seg=True).seg == PLAYER_ID)
        uv, vis = r.project(ep.world, np.array([[me.x, me.y, 0.5]]), "chase")
    assert chase > 3 * observer > 0
    assert vis[0] and 40 < uv[0, 0] < 120  # the player is in the middle of the chase image
