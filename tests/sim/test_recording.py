"""Episode arrays (schema version 1) and tracks.csv text from synthetic snapshots."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sim.recording import (
    ARRAY_FIELDS,
    KIND_CODES,
    TRACKS_HEADER,
    EpisodeMeta,
    episode_arrays,
    player_frame_count,
    tracks_csv,
    validate_episode,
)
from sim.types import AgentKind, AgentState, LightPhase, Snapshot


def _snapshots(n: int = 60) -> list[Snapshot]:
    out = []
    for f in range(n):
        t = f * 0.1
        agents = (
            AgentState(0, AgentKind.PLAYER, 10.0 * t, 0.0, 0.0, 10.0, 0.0, 0.0, 0.01, 3),
            AgentState(1, AgentKind.OBSERVER, 10.0 * t - 15.0, 0.0, 0.0, 10.0, 0.0, 0.0, 0.0, 3),
            AgentState(100, AgentKind.PEDESTRIAN, 5.0, 1.2 * t, 1.57, 1.2, 0.0, 0.0, 0.0, -1, 0.5, 0.5),
        )
        if f >= 10:  # a traffic car that appears later
            agents = agents[:2] + (AgentState(2, AgentKind.AGENT, 50.0, 3.5, 3.14, 0.0, 0.0, 0.0, 0.0, 4),) + agents[2:]
        out.append(Snapshot(f, round(t, 10), agents, (LightPhase.GREEN if f < 30 else LightPhase.RED,)))
    return out


META = EpisodeMeta(scenario="unit", seed=7, town_seed=None, map="none")


def test_episode_arrays_follow_the_schema():
    snaps = _snapshots()
    arr = episode_arrays(snaps, META, lanemap=None)
    assert validate_episode(arr) == META
    n_rows = sum(len(s.agents) for s in snaps)
    for k in ARRAY_FIELDS:
        assert arr[k].shape == (n_rows,), k
    # Sorted by agent, then frame.
    keys = list(zip(arr["agent_id"].tolist(), arr["frame"].tolist()))
    assert keys == sorted(keys)
    assert arr["light_phases"].shape == (60, 1)
    assert arr["light_phases"][29, 0] == int(LightPhase.GREEN) and arr["light_phases"][30, 0] == int(LightPhase.RED)
    ped = arr["kind"] == KIND_CODES[AgentKind.PEDESTRIAN]
    assert np.all(arr["label"][ped] == -1)
    player = arr["agent_id"] == 0
    assert player_frame_count(arr) == 60
    assert np.all(arr["label"][player][:20] == 0)  # constant speed straight: forward
    assert np.all(arr["label"][player][20:] == -1)  # the last 40 frames have no complete window
    standing = arr["agent_id"] == 2
    assert np.all(arr["label"][standing][: 50 - 40] == 1)  # a standing car is yielding
    meta = json.loads(str(arr["meta"]))
    assert meta == {
        "schema_version": 1,
        "scenario": "unit",
        "seed": 7,
        "town_seed": None,
        "map": "none",
        "frame_dt": 0.1,
    }


def test_tracks_csv_rows_and_determinism():
    text = tracks_csv(_snapshots())
    lines = text.splitlines()
    assert lines[0] == TRACKS_HEADER
    assert len(lines) == 1 + sum(len(s.agents) for s in _snapshots())
    assert lines[1].split(",")[:4] == ["0", "0.000", "0", "player"]
    assert any(",pedestrian," in ln for ln in lines)
    assert tracks_csv(_snapshots()).encode() == text.encode()


def test_bad_meta_and_missing_arrays_raise():
    with pytest.raises(ValueError, match="seed"):
        EpisodeMeta(scenario="x", seed="1", town_seed=None, map="m")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="missing key 'map'"):
        EpisodeMeta.from_json('{"schema_version": 1, "scenario": "x", "seed": 1, "town_seed": null, "frame_dt": 0.1}')
    arr = episode_arrays(_snapshots(), META, lanemap=None)
    del arr["label"]
    with pytest.raises(ValueError, match="missing array 'label'"):
        validate_episode(arr)
    with pytest.raises(ValueError, match="empty"):
        episode_arrays([], META, lanemap=None)
