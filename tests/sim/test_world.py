"""World builder, step and snapshot: scenery, names, lights, obstacles, pedestrians, replay, determinism, divergence."""

import math

import mujoco
import numpy as np
import pytest

from sim.lanemap import Crosswalk, Lane, LaneMap, StopLine, TrafficLight
from sim.types import AgentKind, BoundaryType, Command, LightPhase
from sim.world import (
    CarSpec,
    Divergence,
    ObstacleSpec,
    PedestrianSpec,
    WorldSpec,
    build_world,
    snapshot,
    step,
)

W = 3.5  # [m] lane width


def two_lane_map() -> LaneMap:
    """Two same-direction lanes along +x (0 right, 1 left), a light with its stop line, a crosswalk, a junction box."""
    x = np.linspace(0.0, 200.0, 41)
    c0 = np.stack([x, np.zeros_like(x)], 1)
    c1 = c0 + [0, W]
    lanes = [
        Lane(0, c0, c0 + [0, W / 2], c0 - [0, W / 2], left_type=BoundaryType.BROKEN, left_neighbor=1),
        Lane(1, c1, c1 + [0, W / 2], c1 - [0, W / 2], right_type=BoundaryType.BROKEN, right_neighbor=0),
    ]
    lights = [TrafficLight(0, (150.0, -3.0), green_s=2.0, amber_s=1.0, red_s=2.0)]
    stops = [StopLine(0, 0, 148.0, (148.0, -W / 2), (148.0, W / 2), light_id=0)]
    cross = [Crosswalk(0, (153.0, -W / 2), (153.0, 1.5 * W), width=3.0)]
    junction = [np.array([[200.0, -W / 2], [215.0, -W / 2], [215.0, 1.5 * W], [200.0, 1.5 * W]])]
    return LaneMap(lanes, stop_lines=stops, lights=lights, crosswalks=cross, junctions=junction, name="two_lane")


def rich_spec(**kw) -> WorldSpec:
    cars = (
        CarSpec(0, AgentKind.PLAYER, 10.0, 0.0, 0.0, speed=8.0),
        CarSpec(1, AgentKind.OBSERVER, 0.0, W, 0.0, speed=8.0),
        CarSpec(2, AgentKind.AGENT, 30.0, 0.0, 0.0, speed=5.0, kinematic=True),
    )
    obstacles = (ObstacleSpec("cone", 80.0, 0.0), ObstacleSpec("barrier", 120.0, W, yaw=0.3))
    peds = (PedestrianSpec(100, ((153.0, -4.0), (153.0, 9.0)), speed=1.3, start_time_s=0.5),)
    return WorldSpec(cars=cars, obstacles=obstacles, pedestrians=peds, **kw)


def test_every_body_geom_joint_actuator_named_and_road_is_visual_only():
    world = build_world(two_lane_map(), rich_spec())
    m = world.model
    for kind, count, first in (
        (mujoco.mjtObj.mjOBJ_BODY, m.nbody, 1),
        (mujoco.mjtObj.mjOBJ_GEOM, m.ngeom, 0),
        (mujoco.mjtObj.mjOBJ_JOINT, m.njnt, 0),
        (mujoco.mjtObj.mjOBJ_ACTUATOR, m.nu, 0),
    ):
        names = [mujoco.mj_id2name(m, kind, i) for i in range(first, count)]
        assert all(names), f"unnamed {kind.name}"
    for name in ("road", "markings", "light0_lamp_red", "light0_pole"):
        g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)
        assert g >= 0 and m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0, name
    ground = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "ground")
    assert m.geom_type[ground] == mujoco.mjtGeom.mjGEOM_PLANE and m.geom_contype[ground] != 0
    assert m.opt.timestep == WorldSpec.physics_dt
    # Road strips cover the lanes; markings have solid edges plus dashes, a stop line and crosswalk stripes.
    road = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_MESH, "road_mesh")
    assert m.mesh_facenum[road] >= 2 * 2 * 40


def test_snapshot_contents():
    world = build_world(two_lane_map(), rich_spec())
    snap = snapshot(world)
    assert snap.frame == 0 and snap.time_s == 0.0
    assert [a.agent_id for a in snap.agents] == [0, 1, 2, 100]
    assert snap.agent(0).x == pytest.approx(10.0, abs=1e-6) and snap.agent(0).speed == pytest.approx(8.0, abs=1e-3)
    for _ in range(10):
        snap = step(world, {0: Command(0.0, 0.3)}, {2: (30.0 + 0.5 * snap.frame, 0.0, 0.0, 5.0)})
    assert snap.frame == 10 and snap.time_s == pytest.approx(1.0)
    p, o, k, ped = (snap.agent(i) for i in (0, 1, 2, 100))
    assert p.lane_id == 0 and o.lane_id == 1 and p.kind == AgentKind.PLAYER and o.kind == AgentKind.OBSERVER
    assert p.x > 10.0 + 8.0 * 0.9 and p.accel > 0.0  # throttle: it sped up
    assert o.speed < 8.0  # no command -> Command(0, 0): it coasts
    assert k.x == pytest.approx(34.5) and k.speed == 5.0 and k.accel == 0.0
    assert ped.kind == AgentKind.PEDESTRIAN and ped.y == pytest.approx(-4.0 + 1.3 * 0.5) and ped.speed == 1.3
    assert snap.light_phases == (LightPhase.GREEN,)
    body = mujoco.mj_name2id(world.model, mujoco.mjtObj.mjOBJ_BODY, "car2")
    assert world.data.xpos[body][0] == pytest.approx(34.5)


def test_lamp_colours_follow_the_phase():
    lm = two_lane_map()
    world = build_world(lm, rich_spec())
    g = {c: mujoco.mj_name2id(world.model, mujoco.mjtObj.mjOBJ_GEOM, f"light0_lamp_{c}") for c in ("green", "red")}
    seen = set()
    for _ in range(50):
        snap = step(world, {})
        phase = snap.light_phases[0]
        assert phase == lm.lights[0].phase(snap.frame)
        lit = {c: world.model.geom_rgba[g[c]][:3].max() > 0.5 for c in g}
        assert lit["green"] == (phase == LightPhase.GREEN) and lit["red"] == (phase == LightPhase.RED)
        seen.add(phase)
    assert seen == {LightPhase.GREEN, LightPhase.AMBER, LightPhase.RED}


def test_a_car_collides_with_a_barrier():
    lm = two_lane_map()
    spec = WorldSpec(
        cars=(CarSpec(0, AgentKind.PLAYER, 0.0, 0.0, 0.0, speed=6.0),),
        obstacles=(ObstacleSpec("barrier", 30.0, 0.0, yaw=math.pi / 2),),
    )
    world = build_world(lm, spec)
    for _ in range(80):
        snap = step(world, {0: Command(0.0, 0.2)})
    front = snap.agent(0).x + 4.5 - 0.9
    assert front < 30.0 and snap.agent(0).speed < 1.0, f"front bumper at {front:.2f} m"


def test_pedestrian_position_is_a_pure_function_of_the_frame():
    p = PedestrianSpec(100, ((0.0, 0.0), (10.0, 0.0), (10.0, 5.0)), speed=1.0, start_time_s=2.0)
    assert p.position_at(0) == (0.0, 0.0, 0.0, 0.0)
    assert p.position_at(70) == pytest.approx((5.0, 0.0, 0.0, 1.0))
    assert p.position_at(140) == pytest.approx((10.0, 2.0, math.pi / 2, 1.0))
    assert p.position_at(1000) == pytest.approx((10.0, 5.0, math.pi / 2, 0.0))
    assert p.position_at(70) == p.position_at(70)


def test_same_inputs_give_bit_identical_trajectories():
    def run():
        world = build_world(two_lane_map(), rich_spec())
        rows = []
        for k in range(60):
            cmd = {0: Command(0.05 * math.sin(0.1 * k), 0.5), 1: Command(-0.02, -0.2 if k > 30 else 0.4)}
            snap = step(world, cmd, {2: (30.0 + 0.5 * k, 0.0, 0.0, 5.0)})
            rows.append([(a.x, a.y, a.yaw, a.speed, a.yaw_rate, a.accel, a.steer, a.lane_id) for a in snap.agents])
        return np.array(rows), world.data.qpos.copy()

    (a, qa), (b, qb) = run(), run()
    assert a.tobytes() == b.tobytes() and qa.tobytes() == qb.tobytes()


def test_nan_state_raises_divergence_with_a_reason():
    world = build_world(two_lane_map(), rich_spec())
    step(world, {})
    world.data.qvel[world.layout.qvel_adr[0]] = float("nan")
    with pytest.raises(Divergence) as err:
        step(world, {})
    assert "NaN" in err.value.reason


def test_flipped_car_raises_divergence():
    world = build_world(two_lane_map(), rich_spec())
    a = world.model.jnt_qposadr[mujoco.mj_name2id(world.model, mujoco.mjtObj.mjOBJ_JOINT, "car0_free")]
    world.data.qpos[a + 2] = 1.5
    world.data.qpos[a + 3 : a + 7] = [0.0, 1.0, 0.0, 0.0]  # upside down
    with pytest.raises(Divergence, match="car 0 flipped"):
        step(world, {})


@pytest.mark.parametrize(
    "make,match",
    [
        (lambda: CarSpec(0, AgentKind.PEDESTRIAN, 0, 0, 0), "kind"),
        (lambda: CarSpec(0, AgentKind.AGENT, 0, 0, 0, speed=-1.0), "speed"),
        (lambda: CarSpec(0, AgentKind.AGENT, float("nan"), 0, 0), "CarSpec.x"),
        (lambda: ObstacleSpec("tree", 0, 0), "kind"),
        (lambda: PedestrianSpec(100, ((0, 0),), 1.0, 0.0), "path"),
        (lambda: PedestrianSpec(100, ((0, 0), (1, 0)), 0.0, 0.0), "speed"),
        (
            lambda: WorldSpec(cars=(CarSpec(1, AgentKind.AGENT, 0, 0, 0), CarSpec(1, AgentKind.AGENT, 9, 0, 0))),
            "duplicate",
        ),
        (lambda: WorldSpec(cars=(), physics_dt=0.003), "frame_dt"),
    ],
)
def test_bad_specs_raise_value_errors_naming_the_field(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_obstacle_footprint():
    fp = ObstacleSpec("barrier", 5.0, 1.0, yaw=math.pi / 2).footprint()
    assert fp.shape == (4, 2)
    assert np.ptp(fp[:, 0]) == pytest.approx(0.4) and np.ptp(fp[:, 1]) == pytest.approx(2.0)
    assert fp.mean(axis=0) == pytest.approx([5.0, 1.0])


def test_layout_is_bound_once_and_immutable():
    world = build_world(two_lane_map(), rich_spec())
    lay, m = world.layout, world.model
    assert lay.car_ids == world.car_ids == (0, 1, 2)
    for car in lay.cars:  # the ids the builder's handles resolved to name the expected elements
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, car.body)
        assert name == f"car{car.agent_id}"
    dyn = lay.cars[0]
    assert mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, dyn.steer_act[0]) == "car0_steer_fl"
    assert mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, dyn.drive_act[1]) == "car0_drive_rr"
    assert m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "car0_spin_rl")] == dyn.spin_dof[2]
    kin = lay.cars[2]
    assert kin.mocap >= 0 and kin.qvel_adr == -1 and kin.steer_act == (-1, -1)
    assert lay.dynamic.tolist() == [True, True, False] and lay.dyn_index.tolist() == [0, 1]
    assert mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(lay.lamp_geoms[0, 2])) == "light0_lamp_red"
    assert set(np.unique(lay.geom_agent)) == {-1, 0, 1, 2, 100}
    with pytest.raises(ValueError, match="read-only"):
        lay.body[0] = 0
    with pytest.raises(AttributeError):
        lay.body = lay.body


def test_a_car_spec_compiles_alone():
    from sim.car import CarParams, car_spec

    spec, car = car_spec(7, (1.0, 0.0, 0.0, 1.0), CarParams())
    m = spec.compile()
    assert m.nu == 4 and m.njnt == 7  # free joint, 2 steering hinges, 4 spin hinges
    assert m.body_subtreemass[1] == pytest.approx(CarParams().mass)
    assert [m.bind(j).id for j in car.spin_joints] == [2, 4, 5, 6]  # free, steer_fl, spin_fl, steer_fr, ...
    kin = car_spec(7, (1.0, 0.0, 0.0, 1.0), CarParams(), kinematic=True)[0].compile()
    assert kin.nu == 0 and kin.njnt == 0 and kin.nmocap == 1


def test_model_compiles_and_is_named_for_20_town_seeds():
    from sim.bench import spawn_cars
    from sim.town import generate_town

    for seed in range(20):
        lm = generate_town(seed).lanemap
        world = build_world(lm, WorldSpec(cars=spawn_cars(lm, 3)))
        m = world.model
        for kind, count, first in (
            (mujoco.mjtObj.mjOBJ_BODY, m.nbody, 1),
            (mujoco.mjtObj.mjOBJ_GEOM, m.ngeom, 0),
            (mujoco.mjtObj.mjOBJ_ACTUATOR, m.nu, 0),
        ):
            assert all(mujoco.mj_id2name(m, kind, i) for i in range(first, count)), (seed, kind.name)
        assert len(world.layout.lamp_geoms) == len(lm.lights) and (world.layout.lamp_geoms >= 0).all()
        snap = step(world, {})
        assert all(a.lane_id >= 0 for a in snap.agents), seed


def test_cars_get_distinct_colours():
    from sim.world import car_colour

    cols = np.array([car_colour(i)[:3] for i in range(12)])
    d = np.linalg.norm(cols[:, None] - cols[None], axis=2) + np.eye(12)
    assert d.min() > 0.05
