"""Bad input through the real entry points: one line naming the flag or file and the value, never a traceback."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from experiments.cli import main
from experiments.episodes import read_episode_file
from tests.experiments.malformed_cases import CASES, TEST_DATA, run_case

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("case", CASES, ids=[f"{i:02d}-{c.kind}-{c.what}" for i, c in enumerate(CASES, 1)])
def test_malformed_input_gets_one_line_naming_it(case, tmp_path):
    out = run_case(case, tmp_path)
    assert not out.traceback, out.message
    assert out.code == case.code, out
    lines = out.message.splitlines()
    assert len(lines) == 1 and "Traceback" not in out.message, out.message
    for part in case.expect:
        assert part in out.message, (part, out.message)


def test_there_are_at_least_40_cases_over_every_class():
    assert len(CASES) >= 40
    assert {c.kind for c in CASES} == {"flag", "path", "data file", "scenario file", "drive script"}


@pytest.mark.parametrize("argv", [
    ["collect", "--seed", "-1", "--out", "new/sub"],  # refused before any work
    ["drive", "--commonroad", str(TEST_DATA / "truncated.xml"), "--out", "new/sub"],  # refused after drive made it
])
def test_an_early_error_leaves_no_empty_out_folder(argv, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    assert not (tmp_path / "new").exists()
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_an_error_keeps_an_out_folder_that_existed(tmp_path, capsys):
    (tmp_path / "keep").mkdir()
    assert main(["drive", "--commonroad", str(TEST_DATA / "truncated.xml"), "--out", str(tmp_path / "keep")]) == 2
    assert (tmp_path / "keep").is_dir()


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_out_folder_is_refused_before_work(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        assert main(["collect", "--episodes", "1", "--out", str(ro / "x")]) == 2
    finally:
        ro.chmod(0o755)
    err = capsys.readouterr().err
    assert "--out" in err and "cannot write" in err and not (ro / "x").exists()


def test_a_real_bug_keeps_its_traceback(monkeypatch):
    """Only user-input error classes become one line; a TypeError inside a command still raises."""
    import experiments.bench as bench

    def broken(target):
        raise TypeError("a bug")

    monkeypatch.setattr(bench, "run_bench", broken)
    with pytest.raises(TypeError, match="a bug"):
        main(["bench", "sim"])


def test_a_bug_leaves_no_empty_out_folder(tmp_path, monkeypatch):
    import experiments.collect as collect_mod

    def broken(*args, **kwargs):
        Path(kwargs.get("out_dir", args[2])).mkdir(parents=True)
        raise TypeError("a bug")

    monkeypatch.setattr(collect_mod, "collect", broken)
    with pytest.raises(TypeError):
        main(["collect", "--out", str(tmp_path / "new" / "sub")])
    assert not (tmp_path / "new").exists()


def test_ctrl_c_during_collect_is_one_line_and_keeps_finished_episodes(tmp_path):
    out = tmp_path / "c"
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "osmesa")}
    cmd = [sys.executable, "-m", "experiments.cli", "collect", "--episodes", "6", "--seconds", "300", "--workers", "2",
           "--out", str(out)]
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while not (out / "collect.json").exists() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        time.sleep(1.0)  # inside the episodes' work (300 s episodes take far longer than this)
        os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole process group
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert err.strip().splitlines() == [f"trajpred collect: interrupted; kept what finished in {out}"], err
    for p in out.iterdir():  # nothing half-written: only complete files under their final names
        assert not p.name.startswith("."), p
        if p.suffix == ".npz":
            read_episode_file(p)
    assert json.loads((out / "collect.json").read_text())["seconds"] == 300.0


def test_soak_smoke_prints_memory_json(capsys):
    assert main(["bench", "soak", "--minutes", "0.05", "--cars", "6"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["frames"] == 30 and r["sim_s"] == 3.0 and r["reason"] == "duration"
    assert r["rss_mb"]["end"] > 0 and np.isfinite(r["growth_pct"]) and len(r["samples"]) >= 2


@pytest.mark.parametrize("gl, expect", [
    ("nonsense", "trajpred: error: MUJOCO_GL='nonsense' is not a GL backend; expected one of egl, osmesa, glfw"),
    ("glfw", "trajpred drive: error: cannot open an offscreen GL context with MUJOCO_GL=glfw (from MUJOCO_GL): "),
])
def test_an_environment_without_gl_is_one_line_naming_mujoco_gl(gl, expect, tmp_path):
    # glfw without a display (DISPLAY and WAYLAND_DISPLAY unset) cannot open a context: GLFW's warnings and mujoco's
    # FatalError become one line that names the backend and what to install; a bad MUJOCO_GL fails before mujoco loads
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "PYOPENGL_PLATFORM")}
    env["MUJOCO_GL"] = gl
    out = tmp_path / "d"
    cmd = [sys.executable, "-m", "experiments.cli", "drive", "curved_road", "--seconds", "0.3", "--video", "--out", str(out)]
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr[-2000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(expect), proc.stderr[-2000:]
    assert "libosmesa6" in lines[0] or "unset" in lines[0]
    assert not out.exists()  # the empty --out this run created is gone
