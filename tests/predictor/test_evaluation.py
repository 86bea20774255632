"""predictor.evaluation on constructed episode logs: pairing, CSV rows, summaries, events, red lights."""

import numpy as np
import pytest

from predictor import evaluation as ev
from sim.types import LightPhase


def _straight_log(n_frames: int = 80, v: float = 10.0) -> ev.EpisodeLog:
    """Player driving straight along +x at v; cv predicts exactly, 'ours' 1 m off, 'poly' 2 m off."""
    log = ev.EpisodeLog(case="toy")
    for f in range(n_frames):
        log.tracks.setdefault(0, {})[f] = (v * f * 0.1, 0.0, 0.0, v, 0.0, 0.0)
        log.lights[f] = (LightPhase.GREEN,)
    for f in range(n_frames):
        t = 0.1 * np.arange(1, 41)
        exact = np.stack([v * (f * 0.1 + t), np.zeros(40)], axis=1)
        log.preds.append(("cv", f, 0, exact))
        log.preds.append(("ours", f, 0, exact + [0.0, 1.0]))
        log.preds.append(("poly", f, 0, exact + [0.0, 2.0]))
    return log


def test_pair_predictions_keeps_only_complete_futures():
    log = _straight_log(80)
    frames, ids, p, t = ev.pair_predictions(log, "ours")
    assert list(frames) == list(range(0, 40))  # frame 39 needs 40..79; frame 40 would need 80
    assert p.shape == t.shape == (40, 40, 2)
    assert set(ids) == {0}
    np.testing.assert_allclose(np.linalg.norm(p - t, axis=2), 1.0)


def test_csv_rows_header_fields_and_steps():
    log = _straight_log(45)
    text = ev.csv_rows(log, ("cv", "ours"))
    rows = [r.split(",") for r in text.strip().splitlines()]
    assert len(rows) == 2 * 5 * 40  # 5 complete predictions per method, 40 steps
    assert len(rows[0]) == len(ev.CSV_HEADER)
    steps = sorted({int(r[4]) for r in rows})
    assert steps == list(range(1, 41))
    assert {r[1] for r in rows} == {"cv", "ours"}
    last = [r for r in rows if r[4] == "40"][0]
    assert float(last[5]) == pytest.approx(4.0)


def test_summarize_improvement_and_curves():
    s = ev.summarize([_straight_log()], ("ours", "poly"), event=40)
    assert s["methods"]["ours"]["rmse_4s"] == pytest.approx(1.0)
    assert s["methods"]["poly"]["rmse_1s"] == pytest.approx(2.0)
    assert s["end_frame_improvement_pct"] == pytest.approx(50.0)
    assert s["best_baseline"] == "poly"
    assert s["max_inst_error_roi"]["ours"] == pytest.approx(1.0)
    assert len(s["curves"]["ours"]["rmse"]) == 40


def test_event_frame_finds_the_turn_and_the_braking():
    tr = {f: (0.0, 0.0, 0.0, 10.0, 0.5 if 50 <= f < 60 else 0.0, -4.0 if 20 <= f < 25 else 0.0) for f in range(100)}
    assert 50 <= ev.event_frame(tr) <= 60
    assert 20 <= ev.event_frame(tr, kind="brake") <= 25
    assert ev.event_frame(tr, frames=np.arange(70, 100)) >= 70
    with pytest.raises(ValueError, match="kind"):
        ev.event_frame(tr, kind="swerve")


class _Map:
    """A one-stop-line map stub for red_light_events: stop line at x = 50 across the +x lane."""

    class _SL:
        stop_id, lane_id, s, p0, p1, light_id = 0, 0, 50.0, (50.0, -2.0), (50.0, 2.0), 0

    stop_lines = (_SL(),)

    def lane_heading(self, lane_id, s):
        return np.zeros(len(s))


def test_red_light_offence_and_normal_stop():
    log = ev.EpisodeLog(case="toy")
    for f in range(100):  # agent 0 runs the red at 10 m/s; agent 2 stops 3 m before the line
        log.tracks.setdefault(0, {})[f] = (f * 1.0, 0.0, 0.0, 10.0, 0.0, 0.0)
        x2 = min(f * 1.0, 47.0)
        log.tracks.setdefault(2, {})[f] = (x2, 1.0, 0.0, 0.0 if x2 >= 47.0 else 10.0, 0.0, 0.0)
        log.lights[f] = (LightPhase.RED,)
    log.warnings = [(30, 0, 20.0), (31, 0, 19.0)]
    log.observed = {0: set(range(100)), 2: set(range(100))}
    res = ev.red_light_events(log, _Map())
    assert [o["agent_id"] for o in res["offences"]] == [0]
    assert res["offences"][0]["frame"] == 50
    assert res["offences"][0]["warning_lead_s"] == pytest.approx(2.0)
    assert res["offences"][0]["warning_distance_m"] == pytest.approx(20.0)
    assert [s["agent_id"] for s in res["stops"]] == [2]
    assert res["stops"][0]["warned"] is False
    log.observed = {0: set(range(100))}  # agent 2 never seen: its stop does not count
    assert ev.red_light_events(log, _Map())["stops"] == []


def test_csv_text_header_and_row_fields():
    text = ev.csv_text([("c", "cv", 3, 7, 1, 0.1, 1.0, 2.0, 1.5, 2.5)], header=True)
    lines = text.splitlines()
    assert lines[0] == ",".join(ev.CSV_HEADER)
    assert lines[1].split(",") == ["c", "cv", "3", "7", "1", "0.1", "1.0", "2.0", "1.5", "2.5"]


def test_red_light_summary_counts_the_player_offence_and_stops():
    log = ev.EpisodeLog(case="red_light_offence")
    log.preds = [("ours", 12, 0, np.zeros((40, 2)))]
    log.warnings = [(20, 0, 15.0)]
    log.media["red_light"] = {"offences": [{"agent_id": 0, "frame": 50, "warning_lead_s": 3.0, "warning_distance_m": 15.0}],
                              "stops": [{"agent_id": 2, "frame": 60, "warned": True}]}
    s = ev.red_light_summary([log])
    assert s["player_offence_detected"] and s["player_crosses_red_stop_line_at_s"] == pytest.approx(5.0)
    assert s["predictions_start_s"] == pytest.approx(1.2) and s["warning_fired"]
    assert (s["normal_red_stops"], s["false_warnings"], s["false_warning_rate"]) == (1, 1, 1.0)
    assert (s["red_offences_all_cases"], s["red_offences_warned"], s["warnings_total"]) == (1, 1, 1)
