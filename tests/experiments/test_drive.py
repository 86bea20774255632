"""`trajpred drive`: tracks.csv for presets, determinism, mp4 / rrd media, atomic outputs, CommonRoad replay."""

from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np
import pytest

from experiments.cli import main
from experiments.drive import drive
from experiments.io import AtomicVideoWriter, atomic_savez, atomic_write_text
from experiments.media import FrameMedia
from sim.recording import TRACKS_HEADER, validate_episode
from tests.paths import COMMONROAD_DIR

CR_FILE = COMMONROAD_DIR / "USA_Peach-4_8_T-1.xml"


def _no_temp_files(folder: Path) -> bool:
    return not [p for p in folder.iterdir() if p.name.startswith(".") or p.name.endswith(".tmp")]


def test_foundation_form_is_bit_identical_over_30_seconds(tmp_path):
    a = drive(None, tmp_path / "a", town_seed=3, seconds=30, video=False, methods=())
    drive(None, tmp_path / "b", town_seed=3, seconds=30, video=False, methods=())
    text = (tmp_path / "a" / "tracks.csv").read_bytes()
    assert text == (tmp_path / "b" / "tracks.csv").read_bytes()
    lines = text.decode().splitlines()
    assert lines[0] == TRACKS_HEADER
    assert a["scenario"] == "random_town" and a["town_seed"] == 3 and a["frames"] == 301
    assert len(lines) == 1 + sum(1 for _ in lines[1:]) and len(lines) > 301 * 3
    kinds = {ln.split(",")[3] for ln in lines[1:]}
    assert {"player", "observer", "agent"} <= kinds


@pytest.mark.parametrize(
    "name",
    [
        "curved_road",
        "intersection_construction",
        "red_light_construction",
        "pedestrian_crossing",
        "red_light_offence",
        "lane_change",
    ],
)
def test_every_preset_writes_identical_tracks_for_the_same_seed(tmp_path, name):
    drive(name, tmp_path / "a", seconds=2.0)
    drive(name, tmp_path / "b", seconds=2.0)
    a = (tmp_path / "a" / "tracks.csv").read_bytes()
    assert a == (tmp_path / "b" / "tracks.csv").read_bytes()
    assert a.decode().splitlines()[0] == TRACKS_HEADER
    with np.load(tmp_path / "a" / "episode.npz") as d:
        assert validate_episode(d).scenario == name


def test_video_and_rerun_outputs_open_and_have_every_frame(tmp_path):
    out = tmp_path / "media"
    s = drive("lane_change", out, seconds=1.0, video=True, rerun=True, width=160, height=120)
    assert s["frames"] == 11
    for name in ("observer.mp4", "birdseye.mp4"):
        cap = cv2.VideoCapture(str(out / name))
        assert cap.isOpened()
        assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 11
        ok, frame = cap.read()
        assert ok and frame.shape == (120, 160, 3) and frame.std() > 5  # a scene, not a blank image
    rrd = (out / "episode.rrd").read_bytes()
    assert rrd[:4] == b"RRF2" and len(rrd) > 10_000  # a rerun recording with the images in it
    assert {"tracks.csv", "episode.npz", "summary.json"} <= {p.name for p in out.iterdir()}
    assert _no_temp_files(out)


def test_the_player_is_boxed_in_the_observer_image(tmp_path, monkeypatch):
    seen = []
    orig = FrameMedia.__call__

    def spy(self, snap, world, predictions=None):
        orig(self, snap, world, predictions)
        obs = self.renderer.observer(world, seg=True)
        seen.append(int(np.count_nonzero(obs.seg == 0)))

    monkeypatch.setattr(FrameMedia, "__call__", spy)
    drive("lane_change", tmp_path, seconds=0.3, video=True, width=160, height=120, camera="observer")
    assert min(seen) > 30  # the player car ahead covers pixels: it gets an annotated box


def test_an_interrupted_drive_leaves_no_half_file(tmp_path, monkeypatch):
    orig = FrameMedia.__call__

    def boom(self, snap, world, predictions=None):
        if snap.frame == 3:
            raise KeyboardInterrupt
        orig(self, snap, world, predictions)

    monkeypatch.setattr(FrameMedia, "__call__", boom)
    with pytest.raises(KeyboardInterrupt):
        drive("lane_change", tmp_path, seconds=1.0, video=True, rerun=True, width=160, height=120)
    assert list(tmp_path.iterdir()) == []


def test_cli_drive_and_a_clear_error_for_an_unknown_scenario(tmp_path, capsys):
    assert main(["drive", "red_light_offence", "--seconds", "0.5", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "tracks.csv").exists() and not (tmp_path / "observer.mp4").exists()
    assert main(["drive", "no_such_case", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "no_such_case" in err and "lane_change" in err
    assert main(["drive", "lane_change", "--town-seed", "3", "--out", str(tmp_path / "y")]) == 2


@pytest.mark.skipif(not CR_FILE.exists(), reason="shared CommonRoad data not present")
def test_commonroad_replay_follows_a_recorded_vehicle_and_exports(tmp_path):
    from sim.commonroad import load_commonroad

    s = drive(None, tmp_path, commonroad=CR_FILE, seconds=1.5, export_commonroad=True)
    assert s["reason"] == "duration" and s["frames"] == 16
    rows = [ln.split(",") for ln in (tmp_path / "tracks.csv").read_text().splitlines()[1:]]
    player = np.array([[float(r[4]), float(r[5])] for r in rows if r[3] == "player"])
    observer = np.array([[float(r[4]), float(r[5])] for r in rows if r[3] == "observer"])
    assert len(player) == len(observer) == 16
    gap = np.linalg.norm(player - observer, axis=1)
    assert np.all((gap > 10.0) & (gap < 40.0))  # the observer follows at its gap
    cr = load_commonroad(CR_FILE)
    followed = cr.track(int(next(k for k, v in s["followed"].items() if v == 0)))
    first = followed.xy[0] - 0.6 * followed.length / 2 * np.array([np.cos(followed.yaw[0]), np.sin(followed.yaw[0])])
    assert np.allclose(player[0], first, atol=1e-3)  # replayed exactly (rear axle of the recorded centre)
    back = load_commonroad(tmp_path / "episode.xml")
    assert len(back.tracks) == len(s["agents"]) and len(back.lanemap.lanes) == len(cr.lanemap.lanes)


def test_a_drive_exports_at_a_real_dataset_time_step_and_a_bad_step_is_one_line(tmp_path, capsys):
    from sim.commonroad import load_commonroad

    args = ["drive", "random_highway", "--seed", "3", "--seconds", "2.4", "--no-predict", "--export-commonroad"]
    assert main([*args, "--out", str(tmp_path / "a")]) == 0
    assert main([*args, "--export-dt", "0.5", "--out", str(tmp_path / "b")]) == 0
    fine, coarse = (load_commonroad(tmp_path / d / "episode.xml") for d in ("a", "b"))
    assert coarse.dt == pytest.approx(0.5) and fine.dt == pytest.approx(0.1)
    for tr in coarse.tracks:  # every 5th frame of the same drive, at time step frame / 5
        ref = next(t for t in fine.tracks if t.obstacle_id == tr.obstacle_id)
        at = {int(k): i for i, k in enumerate(ref.time_steps)}
        rows = [at[5 * int(k)] for k in tr.time_steps]
        assert np.allclose(tr.xy, ref.xy[rows], atol=1e-6) and len(tr.time_steps) >= 4
    other = [a if a != "3" else "4" for a in args]
    assert main([*other, "--out", str(tmp_path / "d")]) == 0  # another highway: another recording
    ids = {load_commonroad(tmp_path / d / "episode.xml").benchmark_id for d in ("a", "d")}
    assert len(ids) == 2, ids
    assert main([*args, "--export-dt", "0.25", "--out", str(tmp_path / "c")]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--export-dt" in err[0] and "0.25" in err[0]


def test_an_exported_drive_keeps_its_pedestrians_as_commonroad_pedestrians(tmp_path):
    from sim.commonroad import load_commonroad

    args = ["drive", "pedestrian_crossing", "--seconds", "1.0", "--no-predict", "--no-video", "--export-commonroad"]
    assert main([*args, "--out", str(tmp_path / "p")]) == 0
    sc = load_commonroad(tmp_path / "p" / "episode.xml")
    kinds = {t.obstacle_id: t.kind for t in sc.tracks}
    assert "pedestrian" in kinds.values() and "car" in kinds.values()
    rows = list(csv.DictReader(open(tmp_path / "p" / "tracks.csv")))
    walker = next(r for r in rows if r["kind"] == "pedestrian")  # written where it walked, not shifted as a car
    tr = next(t for t in sc.tracks if t.obstacle_id == int(walker["agent_id"]))
    assert tr.kind == "pedestrian" and tr.length == pytest.approx(0.5)
    k = tr.index_of(int(walker["frame"]))
    assert np.allclose(tr.xy[k], [float(walker["x"]), float(walker["y"])], atol=1e-6)


def test_atomic_writers_leave_no_partial_files(tmp_path):
    atomic_write_text(tmp_path / "a.txt", "hello")
    atomic_savez(tmp_path / "b.npz", x=np.arange(3))
    assert (tmp_path / "a.txt").read_text() == "hello"
    with np.load(tmp_path / "b.npz") as d:
        assert d["x"].tolist() == [0, 1, 2]
    with pytest.raises(RuntimeError):
        with AtomicVideoWriter(tmp_path / "v.mp4", 10.0, (32, 24)) as w:
            w.write(np.zeros((24, 32, 3), np.uint8))
            raise RuntimeError("interrupted")
    assert not (tmp_path / "v.mp4").exists() and _no_temp_files(tmp_path)
    with pytest.raises(ValueError, match="frame shape"):
        with AtomicVideoWriter(tmp_path / "w.mp4", 10.0, (32, 24)) as w:
            w.write(np.zeros((10, 10, 3), np.uint8))


def test_npz_files_do_not_depend_on_the_write_time(tmp_path, monkeypatch):
    import time

    arrays = {"a": np.arange(12, dtype=np.float32).reshape(3, 4), "b": np.array([1, 2], dtype=np.int64), "e": np.zeros(0)}
    atomic_savez(tmp_path / "one.npz", **arrays)
    monkeypatch.setattr(time, "time", lambda: 2.0e9)  # 2033: a different zip time stamp, if one were written
    atomic_savez(tmp_path / "two.npz", **arrays)
    assert (tmp_path / "one.npz").read_bytes() == (tmp_path / "two.npz").read_bytes()
    with np.load(tmp_path / "two.npz", allow_pickle=False) as z:
        assert sorted(z.files) == ["a", "b", "e"] and all(np.array_equal(z[k], v) and z[k].dtype == v.dtype for k, v in arrays.items())
    with pytest.raises(ValueError):
        atomic_savez(tmp_path / "obj.npz", o=np.array([{"x": 1}], dtype=object))  # nothing is pickled
