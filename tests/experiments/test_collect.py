"""`trajpred collect`: label coverage of a small collection, resumption without duplicates, a killed run."""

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
from experiments.collect import collect, episode_path, episode_scenario
from sim.recording import validate_episode
from sim.scenario import get_scenario, scenario_map
from sim.types import Policy

REPO = Path(__file__).resolve().parents[2]


def test_a_small_collection_holds_every_label(tmp_path):
    s = collect(4, 2, tmp_path, seconds=30, progress=False)
    counts = s["labels"]["all_cars"]
    assert set(counts) == {p.name for p in Policy}
    assert all(counts[p.name] > 0 for p in Policy), counts
    assert s["labels"]["player"]["LANE_CHANGE_LEFT"] > 0 and s["labels"]["player"]["LANE_CHANGE_RIGHT"] > 0
    assert json.loads((tmp_path / "summary.json").read_text())["labels"] == s["labels"]
    assert s["frames_per_s_per_core"] > 0 and s["diverged"] == []
    for i in range(4):
        with np.load(episode_path(tmp_path, i)) as d:
            meta = validate_episode(d)
            # The meta rebuilds the very map the lane ids refer to.
            lm = scenario_map(json.loads(str(d["meta"])))
            ids = np.unique(d["lane_id"][d["lane_id"] >= 0])
            assert all(lm.lane(int(k)) is not None for k in ids), meta


def test_episode_plan_is_a_pure_function_of_seed_and_index():
    assert episode_scenario(5, seed=1) == episode_scenario(5, seed=1)
    assert episode_scenario(5, seed=1) != episode_scenario(5, seed=2)
    assert episode_scenario(0).name == "collect_town" and episode_scenario(1).name == "collect_town"
    assert get_scenario("random_town", seed=3).town_seed == 3


def test_training_data_and_evaluation_scenes_are_disjoint():
    """No collected episode is an evaluation scene: the paper cases and lane_change run on their own maps,
    the held-out towns on seeds from EVAL_SEED0; a collection only ever draws training towns."""
    from experiments.reproduce import EVAL_SEED0, EXTRA_CASES, PAPER_CASES

    eval_maps = {get_scenario(c).map for c in PAPER_CASES + EXTRA_CASES}
    for seed in (0, 1, 7):
        for i in range(200):
            sc = episode_scenario(i, seed=seed)
            assert sc.name not in PAPER_CASES + EXTRA_CASES and sc.map in ("town", "highway") and sc.map not in eval_maps
            assert 0 <= sc.town_seed < EVAL_SEED0
            assert sc.map == "town"
            hw = episode_scenario(i, seed=seed, highways=True)
            assert hw.map == ("highway" if i % 4 == 3 else "town") and 0 <= hw.town_seed < EVAL_SEED0
            assert hw.name not in PAPER_CASES + EXTRA_CASES
            mix = episode_scenario(i, seed=seed, highways=True, jams=True)
            want = {3: "collect_highway", 1: "collect_jam"}.get(i % 4, "collect_town")
            assert mix.name == want and mix.map == ("town" if want == "collect_town" else "highway")
            assert 0 <= mix.town_seed < EVAL_SEED0


def test_rerun_completes_without_duplicates_and_skips_finished_episodes(tmp_path):
    collect(3, 1, tmp_path, seconds=2, progress=False)
    first = {i: episode_path(tmp_path, i).read_bytes() for i in range(3)}
    mtimes = {i: episode_path(tmp_path, i).stat().st_mtime_ns for i in (0, 2)}
    episode_path(tmp_path, 1).unlink()  # as if the run had stopped before episode 1 finished
    s = collect(3, 1, tmp_path, seconds=2, progress=False)
    assert s["ran_now"] == 1 and s["skipped_existing"] == 2
    assert sorted(p.name for p in tmp_path.glob("episode_*.npz")) == [f"episode_{i:05d}.npz" for i in range(3)]
    assert {i: episode_path(tmp_path, i).stat().st_mtime_ns for i in (0, 2)} == mtimes
    assert episode_path(tmp_path, 1).read_bytes() == first[1]  # re-collected bit-identically


def test_a_killed_collection_keeps_its_episodes_and_completes_on_rerun(tmp_path):
    code = f"from experiments.collect import collect; collect(3, 1, {str(tmp_path)!r}, seconds=2, progress=False)"
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "osmesa")}
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=REPO, env=env)
    try:
        deadline = time.monotonic() + 120
        while not episode_path(tmp_path, 0).exists() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait()
    kept = sorted(tmp_path.glob("episode_*.npz"))
    assert kept, "no episode finished before the kill"
    for p in kept:  # every visible file is complete
        with np.load(p) as d:
            validate_episode(d)
    s = collect(3, 1, tmp_path, seconds=2, progress=False)
    assert s["skipped_existing"] == len(kept) and s["ran_now"] == 3 - len(kept)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["collect.json"] + [f"episode_{i:05d}.npz" for i in range(3)] + ["summary.json"]


def test_cli_collect_prints_label_counts(tmp_path, capsys):
    assert main(["collect", "--episodes", "1", "--workers", "1", "--seconds", "1", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "player label counts: FORWARD=" in out and "frames/s per core" in out


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="n_episodes"):
        collect(0, 1, "/nonexistent-never-created")
    with pytest.raises(ValueError, match="workers"):
        collect(1, 0, "/nonexistent-never-created")


def test_each_episode_records_its_configuration(tmp_path):
    collect(2, 1, tmp_path, seed=3, seconds=1.5, progress=False)
    assert json.loads((tmp_path / "collect.json").read_text()) == {"seed": 3, "seconds": 1.5}
    for i in range(2):
        with np.load(episode_path(tmp_path, i)) as d:
            rec = json.loads(str(d["meta"]))["collect"]
        assert (rec["index"], rec["seed"], rec["seconds"]) == (i, 3, 1.5)
        sc = episode_scenario(i, 3, 1.5)
        assert rec["scenario"]["name"] == sc.name and rec["scenario"]["seed"] == sc.seed
        assert rec["scenario"]["town_seed"] == sc.town_seed


@pytest.mark.parametrize("change, field", [({"seed": 5}, "--seed"), ({"seconds": 2.0}, "--seconds")])
def test_a_folder_of_another_request_is_refused_and_left_untouched(tmp_path, change, field):
    collect(2, 1, tmp_path, seed=0, seconds=1, progress=False)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    kw = {"seed": 0, "seconds": 1.0, **change}
    with pytest.raises(ValueError) as err:
        collect(3, 1, tmp_path, progress=False, **kw)
    msg = str(err.value)
    assert field in msg and str(tmp_path) in msg and "use a new --out or delete" in msg, msg
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


def test_an_episode_of_another_request_is_refused_even_without_collect_json(tmp_path):
    collect(1, 1, tmp_path / "a", seed=0, seconds=1, progress=False)
    collect(2, 1, tmp_path / "b", seed=4, seconds=1, progress=False)
    (tmp_path / "b" / "collect.json").unlink()
    (tmp_path / "b" / "summary.json").unlink()
    episode_path(tmp_path / "b", 0).write_bytes(episode_path(tmp_path / "a", 0).read_bytes())
    with pytest.raises(ValueError, match=r"episode_00000.npz was collected with --seed = 0, but this run asks for 4"):
        collect(2, 1, tmp_path / "b", seed=4, seconds=1, progress=False)


def test_a_truncated_episode_is_recomputed_bit_identically_with_a_warning(tmp_path, capsys):
    collect(2, 1, tmp_path, seconds=1, progress=False)
    good = episode_path(tmp_path, 1).read_bytes()
    episode_path(tmp_path, 1).write_bytes(good[: len(good) // 2])
    s = collect(2, 1, tmp_path, seconds=1, progress=False)
    assert s["ran_now"] == 1 and s["skipped_existing"] == 1
    assert episode_path(tmp_path, 1).read_bytes() == good
    err = capsys.readouterr().err
    assert "warning" in err and "episode_00001.npz" in err and "recomputing" in err


def test_a_negative_seed_is_refused():
    with pytest.raises(ValueError, match="seed = -1"):
        collect(1, 1, "/nonexistent-never-created", seed=-1)
