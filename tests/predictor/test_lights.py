"""The light check: late RED crossings drop a light's phases (one red runner does not), agreeing crossings
weigh against it, a right turn on RED is not scored, a noisy car at the line counts once, and evaluate-real's
front end hands ours the checked phases."""

from __future__ import annotations

import numpy as np

from experiments.commonroad_files import write_commonroad
from predictor.base import Prediction
from predictor.evaluation import run_windows
from predictor.lights import THRESHOLD, LightCheck
from sim.commonroad import Track, load_commonroad
from sim.lanemap import Lane, LaneMap, StopLine, TrafficLight
from sim.types import FRAME_DT, LightPhase
from tests.predictor.test_interpreter import intersection, straight_road

RED = 150  # frames 150-299 of the default cycle (12 s green, 3 s amber, 15 s red) are RED


def _drive(check: LightCheck, aid: int, xy: np.ndarray, frame0: int, lanemap) -> tuple:
    """Feed one vehicle's positions, one per frame from `frame0`; return the phases handed on at the last one."""
    out = ()
    for k, p in enumerate(xy):
        f = frame0 + k
        out = check.update(f, FRAME_DT, {aid: p}, tuple(lt.phase(f, FRAME_DT) for lt in lanemap.lights))
    return out


def _through(x0: float = 120.0, x1: float = 180.0, v: float = 10.0) -> np.ndarray:
    """Positions along lane 0 of `straight_road` (y = -1.75) at v [m/s], one per 0.1 s frame."""
    x = np.arange(x0, x1, v * FRAME_DT)
    return np.stack([x, np.full_like(x, -1.75)], axis=1)


def test_two_late_red_crossings_drop_the_light_and_one_red_runner_does_not():
    lm = straight_road(red_at=150.0)  # light 0 at x = 150
    check = LightCheck(lm)
    phases = _drive(check, 1, _through(), RED + 30, lm)  # crosses at about frame 210: 6 s into RED
    assert check.crossings == {0: [0, 1]} and check.dropped == {} and phases[0] == LightPhase.RED
    phases = _drive(check, 2, _through(), RED + 60, lm)
    assert check.crossings == {0: [0, 2]} and 0 in check.dropped and check.score[0] >= THRESHOLD
    assert phases[0] == LightPhase.GREEN  # the cycle says RED; the traffic said otherwise
    later = check.update(RED + 200, FRAME_DT, {}, (LightPhase.RED,))
    assert later == (LightPhase.GREEN,)  # sticky
    assert check.report()["dropped"] == {0: check.dropped[0]} and check.report()["checked_lights"] == 1


def test_agreeing_crossings_weigh_against_late_ones():
    lm = straight_road(red_at=150.0)
    check = LightCheck(lm)
    for aid in range(3):  # three cars through at GREEN (frames 0-119)
        _drive(check, aid, _through(), 10 * aid, lm)
    for aid in (10, 11):  # then two late in RED
        phases = _drive(check, aid, _through(), RED + 30 * (aid - 9), lm)
    assert check.crossings == {0: [3, 2]} and check.dropped == {} and phases[0] == LightPhase.RED


def test_a_crossing_early_in_red_or_at_amber_agrees():
    lm = straight_road(red_at=150.0)
    check = LightCheck(lm)
    _drive(check, 1, _through(), RED - 20, lm)  # reaches the line in the last second of AMBER / first of RED
    _drive(check, 2, _through(), RED - 35, lm)
    assert check.crossings == {0: [2, 0]} and check.score[0] < 0


def test_a_right_turn_on_red_is_not_scored_but_going_straight_is():
    lm = intersection()  # lane 0 ends at the stop line (light 0); 10 straight, 12 right
    def path(conn: int) -> np.ndarray:
        pts = np.concatenate([lm.lane(0).centerline[-12:], lm.lane(conn).centerline, lm.lane(22 if conn == 12 else 20).centerline])
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        keep = np.concatenate([[True], np.diff(s) > 1e-9])
        s, pts = s[keep], pts[keep]
        q = np.arange(0.0, s[-1], 0.8)  # 8 m/s
        return np.stack([np.interp(q, s, pts[:, 0]), np.interp(q, s, pts[:, 1])], axis=1)

    check = LightCheck(lm)
    for aid in (1, 2):
        _drive(check, aid, path(12), RED + 30 * aid, lm)
    assert check.crossings == {} and check.dropped == {}
    for aid in (3, 4):
        _drive(check, aid, path(10), RED + 10 * aid, lm)
    assert check.crossings == {0: [0, 2]} and 0 in check.dropped


def test_a_noisy_car_at_the_line_counts_once():
    lm = straight_road(red_at=150.0)
    check = LightCheck(lm)
    rng = np.random.default_rng(0)
    jitter = np.stack([149.9 + rng.normal(0.0, 0.3, 300), np.full(300, -1.75)], axis=1)  # standing on the line
    _drive(check, 1, np.concatenate([_through(130.0, 149.0), jitter, _through(150.5, 175.0)]), RED, lm)
    assert sum(sum(c) for c in check.crossings.values()) <= 1


def test_evaluate_real_front_end_hands_ours_the_checked_phases(tmp_path):
    c = np.array([[0.0, 0.0], [300.0, 0.0]])
    lm = LaneMap([Lane(0, c, c + [0, 1.75], c - [0, 1.75])],
                 stop_lines=[StopLine(0, 0, 100.0, (100.0, 1.75), (100.0, -1.75), light_id=0)],
                 lights=[TrafficLight(0, (100.0, 3.0), green_s=5.0, amber_s=3.0, red_s=40.0)], name="red")
    tracks = []
    for i, start in enumerate((20, 60, 100)):  # three cars from x = 10 at 10 m/s: at the line 9 s on, deep in RED
        steps = np.arange(start, start + 200)
        x = 10.0 + 10.0 * FRAME_DT * (steps - start)
        tracks.append(Track(10 + i, steps, np.stack([x, np.zeros_like(x)], axis=1), np.zeros(len(x)), np.full(len(x), 10.0)))
    path = tmp_path / "ZAM_Red-1_1_T-1.xml"
    write_commonroad(path, lm, tracks, FRAME_DT, "ZAM_Red-1_1_T-1")
    sc = load_commonroad(path)

    class Spy:
        name = "spy"

        def __init__(self):
            self.seen = {}

        def predict(self, history, horizon, ctx):
            self.seen[ctx.frame] = tuple(ctx.light_phases)
            x, y, yaw, v = history[-1]
            t = ctx.dt * np.arange(1, horizon + 1)
            return Prediction(self.name, np.stack([x + v * t * np.cos(yaw), y + v * t * np.sin(yaw)], axis=1))

    on, off = Spy(), Spy()
    res = run_windows(sc, [on], obs_s=2.0, horizon_s=1.0)
    run_windows(sc, [off], obs_s=2.0, horizon_s=1.0, check_lights=False)
    dropped = res["lights"]["dropped"]
    assert list(dropped) == [0] and res["lights"]["crossings"][0][1] >= 2
    for f, phases in off.seen.items():  # unchecked: the file's cycle as it is
        assert phases == (sc.lanemap.lights[0].phase(f, FRAME_DT),)
    assert all(on.seen[f] == off.seen[f] for f in on.seen if f < dropped[0])
    assert all(on.seen[f] == (LightPhase.GREEN,) for f in on.seen if f > dropped[0])
    assert any(off.seen[f] == (LightPhase.RED,) for f in off.seen if f > dropped[0])


def test_shift_light_cycles_moves_every_light_and_keeps_the_rest(tmp_path, capsys):
    from experiments.commonroad_files import main, shift_light_cycles

    c = np.array([[0.0, 0.0], [300.0, 0.0]])
    lm = LaneMap([Lane(0, c, c + [0, 1.75], c - [0, 1.75])],
                 stop_lines=[StopLine(0, 0, 100.0, (100.0, 1.75), (100.0, -1.75), light_id=0)],
                 lights=[TrafficLight(0, (100.0, 3.0), green_s=10.0, amber_s=3.0, red_s=17.0, offset_s=4.0)], name="l")
    steps = np.arange(50)
    walker = Track(7, steps, np.stack([np.full(50, 50.0), -5.0 + 0.1 * steps], axis=1), np.full(50, np.pi / 2),
                   np.full(50, 1.0), 0.5, 0.5, "pedestrian")
    src, dst = tmp_path / "a.xml", tmp_path / "b.xml"
    write_commonroad(src, lm, [walker], FRAME_DT, "ZAM_Lights-1_1_T-1")
    assert shift_light_cycles(src, dst, 0.5) == "ZAM_LightsShifted-1_1_T-1"
    a, b = load_commonroad(src), load_commonroad(dst)
    for f in range(0, 700, 7):  # half a 30 s cycle later
        assert b.lanemap.lights[0].phase(f, FRAME_DT) == a.lanemap.lights[0].phase(f + 150, FRAME_DT)
    assert [(t.obstacle_id, t.kind) for t in b.tracks] == [(7, "pedestrian")]
    np.testing.assert_allclose(b.tracks[0].xy, a.tracks[0].xy)
    assert main(["shift-lights", str(src), str(tmp_path / "c.xml"), "--fraction", "1.5"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--fraction" in err[0] and "1.5" in err[0]
