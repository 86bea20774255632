"""Policy interpreter: pruning, the most likely feasible reference, the speed profile; small map builders."""

import numpy as np
import pytest

from predictor.interpreter import BRAKE_FLOOR_S, Scene, interpret, velocity_trend, yield_spot
from predictor.longitudinal import DriverModel
from predictor.ours import OursPredictor
from sim.lanemap import Lane, LaneMap, StopLine, TrafficLight
from sim.types import BoundaryType, LightPhase, Policy
from tests.factories import four_way

W = 3.5  # [m] lane width
LIMIT = Scene(model=DriverModel(limit_weight=1.0))  # the desired speed is the speed limit alone


def _line(x0, y0, x1, y1, n=41):
    return np.stack([np.linspace(x0, x1, n), np.linspace(y0, y1, n)], axis=1)


def _offset(poly, d):
    """Polyline offset by d to the left (positive) of its direction."""
    t = np.gradient(poly, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    return poly + d * np.stack([-t[:, 1], t[:, 0]], axis=1)


def _lane(lid, centre, left_type=BoundaryType.SOLID, right_type=BoundaryType.SOLID, **kw):
    return Lane(lid, centre, _offset(centre, W / 2), _offset(centre, -W / 2), left_type, right_type, **kw)


def straight_road(two_way: bool = False, red_at: float | None = None) -> LaneMap:
    """A 300 m eastbound road along y: lane 0 (right, centre y=-1.75) and lane 1 (left, y=+1.75), broken between.

    two_way: lane 1 runs westbound instead, separated by a solid centre line.
    red_at: a stop line across lane 0 at this x [m], controlled by light 0.
    """
    if two_way:
        l0 = _lane(0, _line(0, -W / 2, 300, -W / 2))
        l1 = _lane(1, _line(300, W / 2, 0, W / 2))
    else:
        l0 = _lane(0, _line(0, -W / 2, 300, -W / 2), left_type=BoundaryType.BROKEN, left_neighbor=1)
        l1 = _lane(1, _line(0, W / 2, 300, W / 2), right_type=BoundaryType.BROKEN, right_neighbor=0)
    stops, lights = (), ()
    if red_at is not None:
        stops = (StopLine(0, 0, float(red_at), (red_at, -W), (red_at, 0.0), light_id=0),)
        lights = (TrafficLight(0, (red_at, -W - 1.0)),)
    return LaneMap([l0, l1], stop_lines=stops, lights=lights, name="straight")


def _arc(centre, radius, a0, a1, n=30):
    a = np.linspace(a0, a1, n)
    return np.stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a)], axis=1)


def intersection() -> LaneMap:
    """A single-lane eastbound approach (lane 0, x in [-100, -10], y=-1.75) into a 20 m box with a light.

    Connectors from it: 10 straight, 11 left (north exit lane 21 at x=+1.75), 12 right (south exit lane 22
    at x=-1.75); lane 20 is the east exit. Stop line at the box edge, light 0.
    """
    a = _lane(0, _line(-100, -W / 2, -10, -W / 2), successors=(10, 11, 12),
              successor_policies=(Policy.FORWARD, Policy.TURN_LEFT, Policy.TURN_RIGHT))
    none = {"left_type": BoundaryType.NONE, "right_type": BoundaryType.NONE, "intersection_id": 0}
    straight = _lane(10, _line(-10, -W / 2, 10, -W / 2), successors=(20,), successor_policies=(Policy.FORWARD,), **none)
    left = _lane(11, _arc((-10, 10), 10 + W / 2, -np.pi / 2, 0.0), successors=(21,),
                 successor_policies=(Policy.FORWARD,), **none)
    right = _lane(12, _arc((-10, -10), 10 - W / 2, np.pi / 2, 0.0), successors=(22,),
                  successor_policies=(Policy.FORWARD,), **none)
    east = _lane(20, _line(10, -W / 2, 100, -W / 2))
    north = _lane(21, _line(W / 2, 10, W / 2, 100))
    south = _lane(22, _line(-W / 2, -10, -W / 2, -100))
    box = np.array([[-10, -10], [10, -10], [10, 10], [-10, 10]], dtype=float)
    return LaneMap([a, straight, left, right, east, north, south],
                   stop_lines=[StopLine(0, 0, 90.0, (-10, -W), (-10, 0), light_id=0)],
                   lights=[TrafficLight(0, (-11, -W - 1))], junctions=[box], name="crossing")


def history(x0, y0, v, yaw=0.0, t_obs=40, accel=0.0):
    """A straight (T_obs, 4) history ending at (x0, y0) with speed v [m/s] now and constant accel."""
    t = np.arange(-t_obs + 1, 1) * 0.1
    s = v * t + 0.5 * accel * t**2
    speed = v + accel * t
    return np.stack([x0 + s * np.cos(yaw), y0 + s * np.sin(yaw), np.full(t_obs, yaw), speed], axis=1)


def probs(**kw):
    p = np.full(6, 0.01)
    for k, v in kw.items():
        p[Policy[k.upper()]] = v
    return p / p.sum()


def test_left_turn_reference_when_turn_left_is_most_likely():
    m = intersection()
    it = interpret(m, history(-20, -W / 2, 8.0), probs(turn_left=0.8, forward=0.15))
    assert it.policy == Policy.TURN_LEFT
    assert 11 in it.reference.lane_ids and 10 not in it.reference.lane_ids
    end = it.guess[-1]
    assert end[1] > 0.0 and abs(end[0] - W / 2) < 1.0  # turned north onto the exit lane


def test_forward_reference_when_forward_is_most_likely():
    it = interpret(intersection(), history(-40, -W / 2, 8.0), probs(forward=0.7, turn_left=0.2))
    assert it.policy == Policy.FORWARD and 10 in it.reference.lane_ids
    assert np.allclose(it.guess[:, 1], -W / 2, atol=1e-6)


def test_lane_change_pruned_where_no_adjacent_lane():
    it = interpret(intersection(), history(-60, -W / 2, 8.0), probs(lane_change_left=0.7, turn_right=0.2))
    names = [c.policy for c in it.candidates]
    assert Policy.LANE_CHANGE_LEFT not in names and Policy.LANE_CHANGE_RIGHT not in names
    assert it.policy == Policy.TURN_RIGHT  # the most likely feasible one
    assert sum(c.probability for c in it.candidates) == pytest.approx(1.0)
    assert it.candidates[0].policy == Policy.TURN_RIGHT


def test_lane_change_left_feasible_on_two_lane_road():
    it = interpret(straight_road(), history(50, -W / 2, 10.0), probs(lane_change_left=0.9))
    assert it.policy == Policy.LANE_CHANGE_LEFT
    assert it.guess[-1, 1] == pytest.approx(W / 2, abs=0.3)
    assert it.guess[0, 1] == pytest.approx(-W / 2, abs=0.1)


def test_guess_accelerates_towards_the_speed_limit_and_is_anchored():
    h = history(50, -W / 2, 10.0, accel=1.0)
    it = interpret(straight_road(), h, None, scene=LIMIT)
    assert it.policy == Policy.FORWARD
    assert np.all(np.diff(it.speeds) >= 0) and 10.5 < it.speeds[-1] <= 13.9 + 1e-9
    assert it.speeds[0] == pytest.approx(10.1, abs=0.02)  # the measured acceleration carries over at first
    assert it.guess[0, 0] - 50 == pytest.approx(1.0, abs=0.05)  # first point one step from the pose
    assert np.allclose(np.linalg.norm(it.v_des, axis=1), it.speeds, atol=0.06)
    fast = interpret(straight_road(), history(50, -W / 2, 13.5, accel=1.0), None, scene=LIMIT)
    assert fast.speeds.max() <= 13.9 + 1e-6  # never above the desired speed (the limit)
    free = interpret(straight_road(), history(50, -W / 2, 13.5, accel=1.0), None, speed_limit=False)
    assert free.speeds.max() > 13.9  # without the limit the current speed is the desired one


def test_braking_speeder_slows_to_the_limit_gradually_a_steady_one_keeps_its_speed():
    it = interpret(straight_road(), history(50, -W / 2, 18.0, accel=-3.0), None, scene=LIMIT)
    assert it.speeds[-1] == pytest.approx(13.9, abs=1.0) and it.speeds.min() > 12.5  # the carried braking fades
    assert np.all(np.diff(np.concatenate([[18.0], it.speeds])) >= -0.41)  # at most FREE_DECEL (4 m/s^2)
    steady = interpret(straight_road(), history(50, -W / 2, 18.0), None, scene=LIMIT)
    assert np.allclose(steady.speeds, 18.0, atol=0.05)  # drivers exceed limits; the limit alone does not slow it
    # Gentle braking (-1 m/s^2, often the tracker's noise at speed) lowers the floor by (1 - 0.5) x BRAKE_FLOOR_S only.
    gentle = interpret(straight_road(), history(50, -W / 2, 18.0, accel=-1.0), None, scene=LIMIT)
    floor = 18.0 - 0.5 * BRAKE_FLOOR_S
    assert gentle.speeds[-1] == pytest.approx(floor, abs=0.5) and gentle.speeds.max() <= 18.0
    assert gentle.speeds[-1] > it.speeds[-1] + 1.0


def test_yield_stops_at_the_stop_line():
    m = intersection()
    it = interpret(m, history(-25, -W / 2, 8.0), np.eye(6)[Policy.YIELD])
    assert it.policy == Policy.YIELD
    assert it.speeds[-1] < 0.5 and np.all(np.diff(it.speeds) <= 1e-9)
    assert -17.0 < it.guess[-1, 0] < -13.0  # front bumper (3.5 m ahead of the rear axle) before the line at x = -10


def test_no_map_goes_straight_and_bad_probs_are_rejected():
    it = interpret(None, history(0, 0, 5.0, yaw=np.pi / 2), None)
    assert np.allclose(it.guess[:, 0], 0.0, atol=1e-9) and it.guess[-1, 1] == pytest.approx(20.0, abs=0.1)
    with pytest.raises(ValueError, match="probs"):
        interpret(None, history(0, 0, 5.0), np.full(6, np.nan))
    with pytest.raises(ValueError, match="history"):
        interpret(None, np.zeros((5, 3)), None)


def test_velocity_trend_of_a_braking_history():
    v = velocity_trend(history(0, 0, 10.0, accel=-2.0), 40)
    assert v[0] == pytest.approx(9.8, abs=0.05) and v[-1] == pytest.approx(10.0 - 4.0 * (1 - np.exp(-2.0)), abs=0.1)
    slow = velocity_trend(history(0, 0, 3.0, accel=-2.0), 40)
    assert slow[-1] == 0.0 and np.all(np.diff(slow) <= 0)  # a slow, braking vehicle is expected to stop


def test_interpretation_is_deterministic():
    m = intersection()
    a = interpret(m, history(-40, -W / 2, 8.0), probs(turn_left=0.5, forward=0.4))
    b = interpret(m, history(-40, -W / 2, 8.0), probs(turn_left=0.5, forward=0.4))
    assert np.array_equal(a.guess, b.guess) and a.policy == b.policy


def test_all_references_for_multimodal_output():
    it = interpret(intersection(), history(-30, -W / 2, 8.0), probs(forward=0.5, turn_left=0.3, turn_right=0.1),
                   all_references=True)
    pols = [c.policy for c in it.candidates]
    assert pols[:3] == [Policy.FORWARD, Policy.TURN_LEFT, Policy.TURN_RIGHT] and Policy.YIELD in pols
    assert all(c.reference is not None and c.reference.policy == c.policy for c in it.candidates)
    assert sum(c.probability for c in it.candidates) == pytest.approx(1.0)
    assert it.candidates[0].probability > it.candidates[1].probability > it.candidates[2].probability


def test_turn_is_taken_at_a_comfortable_curve_speed():
    from predictor.interpreter import A_LAT

    it = interpret(intersection(), history(-30, -W / 2, 12.0), probs(turn_left=0.9))
    radius = 10 + W / 2
    assert 0.7 * np.sqrt(A_LAT * radius) < it.speeds.min() < 1.2 * np.sqrt(A_LAT * radius)  # ~5.9 m/s in the turn
    p = np.concatenate([[[-30, -W / 2]], it.guess])
    acc = np.diff(p, 2, axis=0) / 0.01
    assert np.linalg.norm(acc, axis=1).max() < 8.0  # braking plus turning: below the tyre limit (~9.8 m/s^2)
    straight = interpret(intersection(), history(-30, -W / 2, 12.0), probs(forward=0.9))
    assert np.all((straight.speeds >= 12.0) & (straight.speeds <= 13.9))


def test_a_weakly_anticipated_maneuver_keeps_the_lane():
    m = intersection()
    hist = history(-20, -W / 2, 8.0)
    weak = interpret(m, hist, probs(turn_left=0.5, forward=0.45))  # most likely, but below MIN_POLICY_PROB
    assert weak.policy == Policy.FORWARD and 10 in weak.reference.lane_ids
    assert interpret(m, hist, probs(turn_left=0.9, forward=0.1)).policy == Policy.TURN_LEFT
    assert interpret(m, hist, probs(**{"yield": 0.9, "forward": 0.1})).policy == Policy.FORWARD  # a stop needs >= 0.95


def test_a_yield_needs_a_reason_in_the_context():
    from predictor.interpreter import interpret_modes
    free = straight_road()
    p = probs(**{"yield": 0.97, "forward": 0.03})
    cruising = history(50, -W / 2, 12.0)
    it = interpret(free, cruising, p)  # nothing ahead to stop for: the stop is vetoed, FORWARD keeps the pace
    assert it.policy == Policy.FORWARD and it.speeds[-1] > 11.0
    modes = interpret_modes(free, cruising, p, gate=False, max_modes=3)
    assert Policy.YIELD not in {m.policy for m in modes}
    assert modes[0].weight > 0.95  # YIELD's probability went to FORWARD
    lined = straight_road(red_at=90.0)  # a stop line 40 m ahead (within twice the stopping reach)
    assert interpret(lined, cruising, p, scene=Scene(light_phases=(0,))).policy == Policy.YIELD
    braking = history(50, -W / 2, 12.0, accel=-2.0)  # braking on the free road is a reason too
    assert interpret(free, braking, p).policy == Policy.YIELD
    ahead = {7: np.stack([np.linspace(70.0, 75.0, 40), np.full(40, -W / 2)], axis=1)}  # a slow car 20 m ahead
    assert interpret(free, cruising, p, scene=Scene(vehicles=ahead)).policy == Policy.YIELD


def test_on_overlapping_connectors_the_policy_picks_the_connector():
    m = intersection()
    x, y = -9.0, -W / 2  # 1 m into the junction, heading east: the three connectors still overlap
    ends = {}
    for q in (Policy.FORWARD, Policy.TURN_LEFT, Policy.TURN_RIGHT):
        ref = m.reference_line(x, y, 0.0, q, 40.0, siblings=True)
        assert ref is not None, q
        ends[q] = ref.points[-1]
    assert ends[Policy.TURN_LEFT][1] > 5.0 and ends[Policy.TURN_RIGHT][1] < -5.0 and abs(ends[Policy.FORWARD][1] + W / 2) < 0.5
    assert {Policy.TURN_LEFT, Policy.TURN_RIGHT} <= set(m.feasible_policies(x, y, 0.0, siblings=True))
    it = interpret(m, history(x, y, 6.0), probs(turn_left=0.9, forward=0.05))  # the network's turn is followed
    assert it.policy == Policy.TURN_LEFT and it.guess[-1, 1] > 5.0
    # well into the right turn (on connector 12, heading south-east) the left connector is no longer under the car
    p = m.lane(12).centerline[len(m.lane(12).centerline) // 2]
    assert m.sibling_connector(12, float(p[0]), float(p[1]), -np.pi / 4, Policy.TURN_LEFT) is None


def test_yield_spot_tells_a_give_way_from_a_red_line_stop():
    lm = four_way().lanemap
    line = next(sl for sl in lm.stop_lines if sl.light_id >= 0)

    def pose(lane_id, s):
        xy = lm.frenet_to_xy(lane_id, np.array([s]), np.zeros(1))[0]
        return np.array([xy[0], xy[1], float(lm.lane_heading(lane_id, np.array([s]))[0])])

    phases = [LightPhase.GREEN] * len(lm.lights)
    near, far = pose(line.lane_id, line.s - 30.0), pose(line.lane_id, line.s - 80.0)
    assert yield_spot(lm, near, phases) == "give_way"  # a green line ahead: others may have right of way
    assert yield_spot(lm, far, phases) == ""  # beyond the reach
    assert yield_spot(lm, near, ()) == "give_way"  # no phase known: as unsignalised
    for phase in (LightPhase.RED, LightPhase.AMBER):
        phases[line.light_id] = phase
        assert yield_spot(lm, near, phases) == "red"
    box = next(ln for ln in lm.lanes if ln.intersection_id >= 0)
    assert yield_spot(lm, pose(box.lane_id, 0.5 * box.length), phases) == "give_way"
    assert yield_spot(lm, np.array([500.0, 500.0, 0.0]), phases) == ""  # off the map
    probs = np.array([0.4, 0.2, 0.1, 0.1, 0.1, 0.1])  # FORWARD, YIELD, the turns, the lane changes
    ours = OursPredictor(yield_scale=0.5, give_way_yield_scale=1.0, red_yield_scale=0.0)
    assert ours._tempered(probs, "give_way")[1] / ours._tempered(probs, "give_way")[0] == pytest.approx(0.5)
    assert ours._tempered(probs, "red")[1] == 0.0
    assert ours._tempered(probs, "")[1] / ours._tempered(probs, "")[0] == pytest.approx(0.25)
    assert np.array_equal(OursPredictor(yield_scale=0.5)._tempered(probs, "red"), OursPredictor(yield_scale=0.5)._tempered(probs))
    with pytest.raises(ValueError, match="red_yield_scale"):
        OursPredictor(red_yield_scale=-1.0)
