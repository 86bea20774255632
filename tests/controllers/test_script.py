"""Drive scripts: parsing as data, clear errors, timeline commands in the closed loop, exact replays."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from controllers.build import run_episode
from sim.scenario import Placement, PlayerSpec, get_scenario, load_scenario, scenario_town
from sim.script_spec import Recording, ScriptEvent, parse_drive_script, recording_toml

ROOT = Path(__file__).resolve().parents[2]
DRIVES = sorted((ROOT / "assets" / "drives").glob("*.toml"))


def test_example_scripts_parse():
    assert len(DRIVES) >= 4
    kinds = set()
    for path in DRIVES:
        script = parse_drive_script(path.read_text(), str(path))
        kinds.add("recording" if script.recording is not None else "timeline")
        if script.recording is None:
            assert script.events and all(e.t >= 0 for e in script.events)
    assert kinds == {"recording", "timeline"}


def test_timeline_is_sorted_and_typed():
    s = parse_drive_script('[[events]]\nt = 5\ndo = "brake_hard"\n[[events]]\nt = 1.5\ndo = "set_speed"\nvalue = 7\n')
    assert s.events == (ScriptEvent(1.5, "set_speed", 7.0), ScriptEvent(5.0, "brake_hard"))
    assert isinstance(s.events[1].t, float)


@pytest.mark.parametrize(
    "text, field, value",
    [
        ('[[events]]\nt = 2.0\ndo = "fly"\n', "events[0].do", "'fly'"),  # unknown command
        ('[[events]]\nt = -1.0\ndo = "brake_hard"\n', "events[0].t", "-1.0"),  # negative time
        ('[[events]]\ndo = "brake_hard"\n', "events[0].t", "missing"),  # missing field
        ('[[events]]\nt = "soon"\ndo = "brake_hard"\n', "events[0].t", "'soon'"),  # wrong type
        ('[[events]]\nt = 1.0\ndo = "set_speed"\n', "events[0].value", "missing"),  # set_speed needs a value
        ('[[events]]\nt = 1.0\ndo = "set_speed"\nvalue = "fast"\n', "events[0].value", "'fast'"),
        ('[[events]]\nt = 1.0\ndo = "brake_hard"\nwhen = 3\n', "events[0]", "when"),  # unknown key
        ('route = ["left", "up"]\n[[events]]\nt = 1.0\ndo = "brake_hard"\n', "route[1]", "'up'"),
        ('personality = "angry"\n[[events]]\nt = 1.0\ndo = "brake_hard"\n', "personality", "'angry'"),
        ("[recording]\nsteer = [0.0, 0.1]\npedal = [0.5]\n", "Recording", "2"),  # lengths differ
        ("[recording]\nsteer = [0.0]\npedal = [1.5]\n", "pedal[0]", "1.5"),  # out of range
        ("[recording]\nsteer = [0.0, true]\npedal = [0.1, 0.1]\n", "recording.steer[1]", "True"),
        ("[recording]\npedal = [0.1]\n", "recording.steer", "missing"),
        ("speed = 3\n", "speed", "unknown"),
        ('[[events]]\nt = 1.0\ndo = "set_speed"\nvalue = 1e308\n', "events[0].value", "1e+308"),  # not a road speed
        ('[[events]]\nt = 1.0\ndo = "brake_hard"\nvalue = 1e308\n', "events[0].value", "1e+308"),  # hold time
        ('[[events]]\nt = 1e9\ndo = "brake_hard"\n', "events[0].t", "1000000000.0"),  # past any episode
        ("[recording]\nsteer = [0.0, 1e308]\npedal = [0.1, 0.1]\n", "steer[1]", "1e+308"),  # beyond the wheel lock
        ("[recording]\nsteer = [50.0]\npedal = [0.1]\n", "steer[0]", "50.0"),
        ("[recording]\nsteer = [-50.0]\npedal = [0.1]\n", "steer[0]", "-50.0"),
        ("[recording]\nrate_hz = 1e308\nsteer = [0.0]\npedal = [0.1]\n", "rate_hz", "1e+308"),
        ("[[events]\n", "not valid TOML", ""),
    ],
)
def test_malformed_script_error_names_file_field_and_value(text, field, value):
    with pytest.raises(ValueError) as err:
        parse_drive_script(text, "bad_drive.toml")
    msg = str(err.value)
    assert "bad_drive.toml" in msg and field in msg and value in msg, msg


def test_events_and_recording_are_exclusive():
    with pytest.raises(ValueError, match="exactly one"):
        parse_drive_script('[recording]\nsteer = [0.0]\npedal = [0.0]\n[[events]]\nt = 1\ndo = "brake_hard"\n', "x")
    with pytest.raises(ValueError, match="exactly one"):
        parse_drive_script('personality = "calm"\n', "x")


def test_recording_toml_round_trips_exactly():
    steer, pedal = [0.1, -0.0123456789012345, 0.0], [0.3, -1.0, 1.0]
    s = parse_drive_script(recording_toml(steer, pedal), "rec")
    assert s.recording == Recording(tuple(steer), tuple(pedal), 10.0)


def _player_run(player: PlayerSpec, seconds: float, base: str = "intersection_construction"):
    sc = get_scenario(base)
    sc = replace(sc, player=player, cars=(), obstacles=(), pedestrians=())
    return run_episode(sc, seconds=seconds)


def test_turn_right_at_next_overrides_the_route():
    town = scenario_town("intersection")
    app = town.approach(0, "W")[0]
    start = Placement(app, 80.0, 10.0)
    res = _player_run(PlayerSpec(start, route=("left",), events=(ScriptEvent(0.5, "turn_right_at_next"),)), 14.0)
    lanes = {s.agent(0).lane_id for s in res.snapshots}
    assert town.connectors(0, "W", "S")[0] in lanes
    assert town.exit(0, "S")[0] in lanes and town.exit(0, "N")[0] not in lanes


def test_set_speed_and_brake_hard():
    town = scenario_town("crossing")
    start = Placement(town.road_lanes(0, 1)[0], 20.0, 10.0)
    events = (ScriptEvent(0.0, "set_speed", 6.0), ScriptEvent(8.0, "set_speed", 9.0), ScriptEvent(16.0, "brake_hard", 3.0))
    res = _player_run(PlayerSpec(start, events=events), 19.0, base="pedestrian_crossing")
    v = [s.agent(0).speed for s in res.snapshots]
    assert abs(v[75] - 6.0) < 0.3  # settled at the first set speed
    assert abs(v[158] - 9.0) < 0.3  # then at the second
    assert v[175] < 0.5 and v[158] > 8.5  # full brake from 9 m/s: stopped within 1.7 s
    assert all(c.pedal == -1.0 for c in res.player_commands[160:190])


def test_recording_replays_the_recorded_drive_exactly():
    sc = get_scenario("intersection_construction")
    first = run_episode(sc, seconds=8.0)
    rec = Recording(tuple(c.steer for c in first.player_commands), tuple(c.pedal for c in first.player_commands))
    again = run_episode(replace(sc, player=replace(sc.player, recording=rec)), seconds=8.0)
    assert [s.agent(0) for s in again.snapshots] == [s.agent(0) for s in first.snapshots]


def test_shipped_replay_scenario_matches_its_scripted_original():
    scripted = load_scenario(ROOT / "sim" / "scenarios" / "scripted_left_turn.toml")
    replayed = load_scenario(ROOT / "sim" / "scenarios" / "replayed_left_turn.toml")
    assert replayed.player.recording is not None and scripted.player.events
    a = run_episode(scripted, seconds=6.0)
    b = run_episode(replayed, seconds=6.0)
    assert [s.agent(0) for s in a.snapshots] == [s.agent(0) for s in b.snapshots]


def test_replay_brakes_after_the_recording_ends():
    sc = get_scenario("curved_road")
    rec = Recording((0.0,) * 10, (0.5,) * 10)
    res = run_episode(replace(sc, player=replace(sc.player, recording=rec)), seconds=4.0)
    assert all(c.pedal == 0.5 for c in res.player_commands[:10])
    assert all(c.pedal == -1.0 for c in res.player_commands[10:])


def test_script_ranges_are_physical():
    from sim.car import CarParams
    from sim.script_spec import MAX_STEER

    assert MAX_STEER == CarParams().max_steer
    assert Recording((MAX_STEER, -MAX_STEER), (0.0, 0.0)).steer == (MAX_STEER, -MAX_STEER)  # the lock itself is fine
    with pytest.raises(ValueError, match="wheel lock"):
        Recording((MAX_STEER + 1e-3,), (0.0,))
    assert ScriptEvent(3600.0, "set_speed", 50.0).value == 50.0
    with pytest.raises(ValueError, match="set_speed"):
        ScriptEvent(1.0, "set_speed", 50.5)
    with pytest.raises(ValueError, match="brake_hard"):
        ScriptEvent(1.0, "brake_hard", 61.0)
