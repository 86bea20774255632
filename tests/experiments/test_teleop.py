"""`trajpred teleop`: keys -> commands within the driver's limits, a session replayed bit-identically, the display check."""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from experiments import teleop as tp
from experiments.cli import main
from experiments.drive import drive
from sim.car import CarParams

ROOT = Path(__file__).resolve().parents[2]


def test_keys_steer_and_pedal_within_the_scripted_drivers_limits():
    kd = tp.KeyboardDriver(steer_lag_s=0.2)
    assert kd.key(tp.KEY_LEFT) and kd.key(tp.KEY_A) and not kd.key(ord("Z"))
    cmd = kd.command()
    assert cmd.steer == pytest.approx(0.1 / 3)  # the first-order lag: 1/3 of the way in one 0.1 s frame
    for _ in range(40):
        kd.key(tp.KEY_LEFT)
    for _ in range(30):
        cmd = kd.command()
    assert kd.steer_target == CarParams().max_steer and 0.99 * CarParams().max_steer < cmd.steer <= CarParams().max_steer
    for _ in range(9):
        kd.key(tp.KEY_UP)
    assert kd.command().pedal == 1.0
    kd.key(tp.KEY_DOWN)  # from throttle straight to the first brake step
    assert kd.command().pedal == -tp.BRAKE_STEP
    for _ in range(9):
        kd.key(tp.KEY_S)
    assert kd.command().pedal == -1.0
    kd.key(tp.KEY_SPACE)
    assert kd.steer_target == 0.0 and kd.command().pedal == 0.0
    assert not kd.quit and kd.key(tp.KEY_BACKSPACE) and kd.quit


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_a_session_driven_by_key_events_replays_bit_identically(tmp_path):
    from sim.scenario import get_scenario, with_duration

    session = tp.TeleopSession(with_duration(get_scenario("curved_road"), 9.0))
    keys = {5: [tp.KEY_UP] * 2, 20: [tp.KEY_LEFT], 35: [tp.KEY_RIGHT] * 2, 50: [tp.KEY_DOWN], 70: [tp.KEY_SPACE]}
    while not session.done:
        for k in keys.get(len(session.steer), []):
            session.key_callback(k)  # as the viewer calls it
        session.step()
    assert len(session.steer) == 90 and len(set(session.steer)) > 10 and set(session.pedal) >= {0.4, -0.25, 0.0}
    files = session.save(tmp_path / "t")
    assert {p.name for p in files} == {"recording.toml", "tracks.csv", "predictions.csv", "summary.json"}
    s = drive("curved_road", tmp_path / "d", script=tmp_path / "t" / "recording.toml")
    assert s["frames"] == 91
    assert _sha(tmp_path / "t" / "tracks.csv") == _sha(tmp_path / "d" / "tracks.csv")
    assert _sha(tmp_path / "t" / "predictions.csv") == _sha(tmp_path / "d" / "predictions.csv")
    assert len((tmp_path / "d" / "predictions.csv").read_text().splitlines()) > 40


def test_the_predictions_are_drawn_into_a_viewer_scene():
    import mujoco

    from sim.scenario import get_scenario, with_duration

    session = tp.TeleopSession(with_duration(get_scenario("curved_road"), 5.0))
    while not session.done:
        session.step()
    assert session.predictions  # the player is predicted at the last frame
    scn = mujoco.MjvScene(session.episode.world.model, maxgeom=500)
    n = tp.draw_predictions(scn, session)
    assert n == scn.ngeom and n >= 30
    assert scn.geoms[0].type == mujoco.mjtGeom.mjGEOM_CAPSULE and abs(scn.geoms[0].pos[2] - tp.PATH_Z) < 1e-6
    assert tp.draw_predictions(scn, session, max_geoms=7) == 7
    labels, values = tp.hud_lines(session)
    assert labels.splitlines()[:5] == ["time", "speed", "steer", "pedal", "ours"] and values.startswith("5.0 s")


def test_without_a_display_teleop_is_a_one_line_error(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["teleop", "curved_road", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "display" in err and not (tmp_path / "o").exists()


@pytest.mark.skipif(shutil.which("xvfb-run") is None, reason="xvfb-run not installed")
def test_the_viewer_runs_under_xvfb_with_synthetic_keys(tmp_path):
    # real X key events (xdotool) into the viewer's window where xdotool exists, else the key callback directly
    code = textwrap.dedent(f"""
        import shutil, subprocess, threading, time
        from experiments import teleop as tp
        from sim.scenario import get_scenario, with_duration
        s = tp.TeleopSession(with_duration(get_scenario("curved_road"), 8.0))
        def press():
            if shutil.which("xdotool") is None:
                for k in [tp.KEY_UP] * 3 + [tp.KEY_LEFT] * 2:
                    s.key_callback(k)
                return
            time.sleep(1.0)
            win = subprocess.run(["xdotool", "search", "--sync", "--name", "MuJoCo"], capture_output=True,
                                 text=True, timeout=30).stdout.split()[0]
            subprocess.run(["xdotool", "windowfocus", "--sync", win], timeout=30)
            subprocess.run(["xdotool", "key", "--delay", "50", "Up", "Up", "Up", "Left", "Left"], timeout=30)
        threading.Thread(target=press, daemon=True).start()
        files = tp.run_viewer(s, {str(tmp_path / "x")!r}, realtime=2.0)
        print(len(s.steer), max(s.steer), max(s.pedal))
    """)
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    proc = subprocess.Popen(["xvfb-run", "-a", "-s", "-screen 0 1024x768x24", sys.executable, "-c", code], cwd=ROOT,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=240)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)  # xvfb-run, its X server and the viewer
        proc.communicate()
        raise
    assert proc.returncode == 0, err[-2000:]
    frames, steer, pedal = out.split()[-3:]
    assert int(frames) == 80 and float(steer) == pytest.approx(2 * tp.STEER_STEP, abs=1e-6)
    assert float(pedal) == pytest.approx(3 * tp.THROTTLE_STEP)
    assert (tmp_path / "x" / "recording.toml").exists()
