"""The multibody car against analytic cases: bicycle-model radius, speed tracking, braking distance."""

import math

import mujoco
import numpy as np
import pytest

from sim.bench import cornering
from sim.car import CarParams, ackermann, id_texture, speed_pedal
from sim.lanemap import Lane, LaneMap
from sim.types import AgentKind, Command
from sim.world import CarSpec, WorldSpec, build_world, snapshot, step


def straight_map(length: float = 400.0) -> LaneMap:
    x = np.linspace(0.0, length, 81)
    c = np.stack([x, np.zeros_like(x)], 1)
    return LaneMap([Lane(0, c, c + [0, 1.75], c - [0, 1.75])], name="straight")


def one_car(speed: float):
    return build_world(straight_map(), WorldSpec(cars=(CarSpec(0, AgentKind.PLAYER, 5.0, 0.0, 0.0, speed=speed),)))


def fit_circle(p: np.ndarray) -> float:
    a = np.c_[2 * p, np.ones(len(p))]
    cx, cy, c = np.linalg.lstsq(a, (p**2).sum(1), rcond=None)[0]
    return math.sqrt(c + cx * cx + cy * cy)


@pytest.mark.parametrize("delta", [0.1, 0.25])
def test_constant_steering_radius_matches_bicycle_model(delta):
    world = one_car(5.0)
    snap = snapshot(world)
    pts = []
    for k in range(260):
        snap = step(world, {0: Command(delta, speed_pedal(snap.agent(0).speed, 5.0))})
        if k >= 60:
            pts.append((snap.agent(0).x, snap.agent(0).y))
    radius = fit_circle(np.array(pts))
    expected = CarParams().wheelbase / math.tan(delta)
    assert abs(radius / expected - 1) < 0.10, f"radius {radius:.2f} m vs bicycle {expected:.2f} m"
    assert snap.agent(0).steer == pytest.approx(delta, rel=0.05)
    assert snap.agent(0).yaw_rate == pytest.approx(5.0 / expected, rel=0.1)


def test_reaches_and_holds_10mps():
    world = one_car(0.0)
    snap = snapshot(world)
    speeds = []
    for _ in range(300):
        snap = step(world, {0: Command(0.0, speed_pedal(snap.agent(0).speed, 10.0))})
        speeds.append(snap.agent(0).speed)
    speeds = np.array(speeds)
    first = int(np.argmax(speeds > 9.5))
    assert speeds[first] > 9.5 and first < 100, "did not reach 10 m/s within 10 s"
    assert np.all(np.abs(speeds[first + 50 :] - 10.0) < 0.3), "did not hold 10 m/s"
    assert abs(snap.agent(0).y) < 0.05 and abs(snap.agent(0).yaw) < 0.01, "drifted while driving straight"


def test_full_brake_from_15mps_stops_within_25m():
    world = one_car(15.0)
    snap = snapshot(world)
    x0 = snap.agent(0).x
    for _ in range(100):
        snap = step(world, {0: Command(0.0, -1.0)})
    me = snap.agent(0)
    assert abs(me.speed) < 0.05, f"still moving at {me.speed:.2f} m/s"
    assert 5.0 < me.x - x0 < 25.0, f"stopping distance {me.x - x0:.2f} m"


@pytest.mark.parametrize("speed, decel", [(30.0, 7.0), (35.0, 8.5), (20.0, 9.0)])
def test_hard_straight_braking_at_speed_keeps_the_heading(speed, decel):
    # load moves to the front under braking; with an even brake split the rear wheels locked first and a car
    # braking at 7 m/s^2 from 30 m/s spun round (105 deg of yaw): the front-biased split keeps it straight
    from controllers.base import accel_pedal

    world = build_world(straight_map(800.0), WorldSpec(cars=(CarSpec(0, AgentKind.PLAYER, 5.0, 0.0, 0.0, speed=speed),)))
    snap = snapshot(world)
    yaws, speeds = [], []
    for _ in range(round(speed / decel / 0.1) + 10):
        me = snap.agent(0)
        snap = step(world, {0: Command(0.003, accel_pedal(-decel, me.speed))})  # a hand's small steer on the wheel
        yaws.append(snap.agent(0).yaw)
        speeds.append(snap.agent(0).speed)
    assert max(abs(y) for y in yaws) < math.radians(10.0), f"yaw {math.degrees(max(map(abs, yaws))):.1f} deg"
    assert abs(speeds[-1]) < 0.5 and min(speeds) > -0.5  # stopped, never spun to drive backwards


def test_coasting_loses_little_speed_and_accel_is_reported():
    world = one_car(10.0)
    snap = snapshot(world)
    for _ in range(10):
        snap = step(world, {0: Command(0.0, 0.0)})
    assert 9.3 < snap.agent(0).speed < 10.0
    snap = step(world, {0: Command(0.0, -1.0)})
    assert snap.agent(0).accel < -4.0


@pytest.mark.parametrize("speed,steer", [(25.0, 0.15), (30.0, 0.2), (39.0, 0.25), (20.0, 0.6), (38.0, 0.6), (40.0, 0.6)])
def test_saturated_cornering_slides_and_never_rolls(speed, steer):
    """A sedan (track 1.56 m, CoM 0.53 m) slides or spins long before it rolls: the wheels stay on the ground,
    the body stays level, and the friction limit caps the acceleration near mu*g."""
    r = cornering(speed, min(steer, CarParams().max_steer))
    assert not r["rolled_over"]
    assert r["max_roll_deg"] < 5 and r["max_pitch_deg"] < 5, r
    assert r["max_rise_m"] < 0.1, f"the car jumped: {r}"
    assert 0.6 < r["peak_accel_over_mu_g"] < 1.1, f"acceleration not capped near mu*g: {r}"


def test_ackermann_inner_wheel_turns_more():
    p = CarParams()
    left, right = ackermann(0.3, p)
    assert left > 0.3 > right > 0
    # Both wheel axes meet the rear-axle line at the same turning centre.
    r = p.wheelbase / math.tan(0.3)
    assert p.wheelbase / math.tan(left) + p.track / 2 == pytest.approx(r)
    assert p.wheelbase / math.tan(right) - p.track / 2 == pytest.approx(r)
    assert ackermann(-0.3, p) == pytest.approx((-right, -left))
    assert ackermann(5.0, p) == ackermann(p.max_steer, p)


def test_step_sets_ackermann_targets_and_brakes():
    world = one_car(5.0)
    step(world, {0: Command(0.3, -0.5)})
    assert world.data.ctrl[world.layout.steer_act[0]] == pytest.approx(ackermann(0.3, CarParams()))
    f = CarParams().brake_front_share  # front-biased, the total as with an even split
    assert world.model.dof_frictionloss[world.layout.spin_dof[0]] == pytest.approx(
        [0.5 * CarParams().max_brake_torque * 2 * x for x in (f, f, 1 - f, 1 - f)])
    assert world.model.dof_frictionloss[world.layout.spin_dof[0]].sum() == pytest.approx(2 * CarParams().max_brake_torque)
    step(world, {0: Command(-0.9, 0.7)})
    assert world.data.ctrl[world.layout.steer_act[0]] == pytest.approx(ackermann(-0.9, CarParams()))
    assert world.data.ctrl[world.layout.drive_act[0]] == pytest.approx([0.7, 0.7])
    assert (world.model.dof_frictionloss[world.layout.spin_dof[0]] == 0).all()


def test_car_model_shape_and_names():
    world = one_car(0.0)
    m = world.model
    total = sum(m.body_mass[b] for b in range(m.nbody) if m.body_rootid[b] == world.layout.body[0])
    assert total == pytest.approx(1500.0)
    for kind, count in (
        (mujoco.mjtObj.mjOBJ_BODY, m.nbody),
        (mujoco.mjtObj.mjOBJ_GEOM, m.ngeom),
        (mujoco.mjtObj.mjOBJ_ACTUATOR, m.nu),
        (mujoco.mjtObj.mjOBJ_JOINT, m.njnt),
    ):
        for i in range(1 if kind == mujoco.mjtObj.mjOBJ_BODY else 0, count):
            assert mujoco.mj_id2name(m, kind, i), f"unnamed {kind.name} {i}"
    assert m.nu == 4  # two steering servos, two rear-wheel motors
    chassis = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "car0_chassis")
    contact = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "car0_contact_fl")
    # Separate collision bits: the chassis never collides with its own wheels.
    assert not (m.geom_contype[chassis] & m.geom_conaffinity[contact]) and not (
        m.geom_contype[contact] & m.geom_conaffinity[chassis]
    )


def test_id_texture_shows_the_number():
    a, b = id_texture(3), id_texture(12)
    assert a.shape == (64, 128, 3) and a.dtype == np.uint8
    assert (a < 128).any() and not np.array_equal(a, b)


@pytest.mark.parametrize("field,value", [("mass", -1.0), ("wheelbase", 9.0), ("max_steer", 0.0)])
def test_bad_car_params_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        CarParams(**{field: value})


def test_speed_pedal_range():
    assert speed_pedal(0.0, 30.0) == 1.0
    assert speed_pedal(20.0, 0.0) == -1.0
    assert -1.0 <= speed_pedal(10.0, 10.0) <= 1.0
