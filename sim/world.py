"""The MuJoCo world: built from specs (scenery, then one car spec attached per car), bound once, stepped, snapshotted.

`build_world` builds one MjSpec, compiles it and resolves the handles of what it created to ids once
(`WorldLayout`, immutable); `World` holds the model, the data and the few mutable per-frame values.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property

import mujoco
import numpy as np

from sim.car import CarElements, CarIds, add_car, bind_car, yaw_quat
from sim.geometry import wrap_angle
from sim.lanemap import LaneMap
from sim.scenery import LAMP_TABLE, add_cameras, add_environment, add_obstacles, add_pedestrian
from sim.types import AgentKind, AgentState, Command, LightPhase, Snapshot
from sim.world_spec import (
    OBSTACLE_SIZE,
    PEDESTRIAN_SIZE,
    CarSpec,
    ObstacleSpec,
    PedestrianSpec,
    WorldSpec,
    car_colour,
)

__all__ = [
    "OBSTACLE_SIZE",
    "PEDESTRIAN_SIZE",
    "CarSpec",
    "Divergence",
    "ObstacleSpec",
    "PedestrianSpec",
    "World",
    "WorldLayout",
    "WorldSpec",
    "build_world",
    "car_colour",
    "snapshot",
    "step",
]

_LANE_OFFSET_MAX = 4.0  # [m] a car farther than this from every lane centre has lane_id -1
_FLIP_UP_Z = 0.2  # a chassis whose up axis has a world-z component below this has flipped
OBSERVER_GROUP = 2  # geom group of the observer car's own body, hidden from its camera


class Divergence(RuntimeError):
    """The physics diverged (NaN state, a flipped car); `reason` says what happened."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def _frozen(a, dtype=int, shape=None) -> np.ndarray:
    arr = np.array(a, dtype=dtype)
    if shape is not None:
        arr = arr.reshape(shape)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class WorldLayout:
    """What `build_world` created, as MuJoCo ids resolved once after compiling (immutable, arrays read-only).

    Per-car arrays follow the spec's car order (C cars, D of them dynamic); -1 marks what a car lacks.
    """

    cars: tuple[CarIds, ...]  # per car, in spec order
    body: np.ndarray  # (C,) body id
    dynamic: np.ndarray  # (C,) bool, False for kinematic (replayed) cars
    dyn_index: np.ndarray  # (D,) indices of the dynamic cars
    qvel_adr: np.ndarray  # (C,) free-joint dof address or -1
    steer_act: np.ndarray  # (C, 2) steering actuators, left, right
    steer_qpos: np.ndarray  # (C, 2) steering hinge qpos addresses
    drive_act: np.ndarray  # (C, 2) rear motors, left, right
    spin_dof: np.ndarray  # (C, 4) wheel spin dofs, WHEELS order
    mocap: np.ndarray  # (C,) mocap id or -1
    car_consts: np.ndarray  # (D, 4) wheelbase [m], track/2 [m], max_steer [rad], max brake torque per wheel [N m]
    brake_split: np.ndarray  # (D, 4) each wheel's factor on the mean brake torque, WHEELS order (sums to 4)
    ped_mocap: np.ndarray  # (P,) pedestrian mocap ids
    lamp_geoms: np.ndarray  # (L, 3) geom ids of each light's green, amber, red lamp
    geom_agent: np.ndarray  # (ngeom,) agent id owning each geom, or -1
    observer_cameras: tuple[int, ...]  # camera ids on the OBSERVER cars, in car order
    chase_cameras: tuple[int, ...]  # camera ids behind the PLAYER cars (or the first car), in car order

    @cached_property
    def car_ids(self) -> tuple[int, ...]:
        """Agent ids of the cars, in spec order."""
        return tuple(c.agent_id for c in self.cars)


def _bind(
    model: mujoco.MjModel,
    spec: WorldSpec,
    cars: list[CarElements],
    peds: list[mujoco.MjsBody],
    lamps: list[tuple[mujoco.MjsGeom, ...]],
    cameras: tuple[list[mujoco.MjsCamera], list[mujoco.MjsCamera]],
) -> WorldLayout:
    """Resolve the builder's spec handles to ids in the compiled model, once."""
    ids = [bind_car(model, c) for c in cars]
    dyn = np.array([not c.kinematic for c in spec.cars], bool)
    ped_bodies = [model.bind(b).id for b in peds]
    geom_agent = np.full(model.ngeom, -1, int)
    geom_root = model.body_rootid[model.geom_bodyid]
    for aid, root in [(c.agent_id, c.body) for c in ids] + [(p.agent_id, b) for p, b in zip(spec.pedestrians, ped_bodies)]:
        geom_agent[geom_root == root] = aid
    consts = [[c.params.wheelbase, c.params.track / 2, c.params.max_steer, c.params.max_brake_torque]
              for c in spec.cars if not c.kinematic]
    return WorldLayout(
        cars=tuple(ids),
        body=_frozen([c.body for c in ids]),
        dynamic=_frozen(dyn, bool),
        dyn_index=_frozen(np.flatnonzero(dyn)),
        qvel_adr=_frozen([c.qvel_adr for c in ids]),
        steer_act=_frozen([c.steer_act for c in ids], int, (-1, 2)),
        steer_qpos=_frozen([c.steer_qpos for c in ids], int, (-1, 2)),
        drive_act=_frozen([c.drive_act for c in ids], int, (-1, 2)),
        spin_dof=_frozen([c.spin_dof for c in ids], int, (-1, 4)),
        mocap=_frozen([c.mocap for c in ids]),
        car_consts=_frozen(consts, float, (-1, 4)),
        brake_split=_frozen([[2 * c.params.brake_front_share] * 2 + [2 * (1 - c.params.brake_front_share)] * 2
                             for c in spec.cars if not c.kinematic], float, (-1, 4)),
        ped_mocap=_frozen([model.body_mocapid[b] for b in ped_bodies]),
        lamp_geoms=_frozen([[model.bind(g).id for g in lamp] for lamp in lamps], int, (-1, 3)),
        geom_agent=_frozen(geom_agent),
        observer_cameras=tuple(model.bind(c).id for c in cameras[0]),
        chase_cameras=tuple(model.bind(c).id for c in cameras[1]),
    )


@dataclass(eq=False)
class World:
    """A compiled world: the model and data, what was built (`layout`), and the mutable per-frame values."""

    model: mujoco.MjModel
    data: mujoco.MjData
    lanemap: LaneMap
    spec: WorldSpec
    layout: WorldLayout
    frame: int = 0
    kin_speed: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (C,) [m/s] last replayed speed
    prev_speed: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (C,) [m/s] at the previous frame
    prev_yaw: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (C,) [rad] at the previous frame
    bad_warnings: int = 0
    lamp_phase: dict[int, LightPhase] = field(default_factory=dict)  # phase shown by each light's lamps
    phases: tuple[int, tuple[LightPhase, ...]] = (-1, ())  # (frame, light phases) of the last scenery update
    last_motion: tuple[int, np.ndarray, np.ndarray] = (-1, np.zeros(0), np.zeros(0))  # (frame, yaw, speed) snapshotted
    ped_poses: tuple[int, tuple] = (-1, ())  # (frame, pedestrian (x, y, yaw, speed)) of the last scenery update

    @property
    def car_ids(self) -> tuple[int, ...]:
        """Agent ids of the cars, in spec order."""
        return self.layout.car_ids

    @property
    def geom_agent(self) -> np.ndarray:
        """(ngeom,) agent id owning each geom, or -1 (read-only)."""
        return self.layout.geom_agent

    def car_index(self, agent_id: int) -> int:
        """Index of a car in the layout's per-car arrays; KeyError names the id."""
        try:
            return self.car_ids.index(agent_id)
        except ValueError:
            raise KeyError(f"agent_id {agent_id} is not a car (cars: {list(self.car_ids)})") from None


def build_world(lanemap: LaneMap, spec: WorldSpec) -> World:
    """Build one MjSpec from the map and the world spec, compile it, bind its handles; the world at frame 0."""
    ms = mujoco.MjSpec()
    ms.compiler.degree = False
    ms.modelname = lanemap.name or "trajpred"
    ms.option.timestep = spec.physics_dt
    ms.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    lamps = add_environment(ms, lanemap)
    add_obstacles(ms, list(spec.obstacles))
    peds = []
    for p in spec.pedestrians:
        x, y, yaw, _ = p.position_at(0, spec.frame_dt)
        peds.append(add_pedestrian(ms, p.agent_id, x, y, yaw))
    cars = []
    for c in spec.cars:
        group = OBSERVER_GROUP if c.kind == AgentKind.OBSERVER else 0
        cars.append(add_car(ms, c.agent_id, c.x, c.y, c.yaw, c.rgba or car_colour(c.agent_id), c.params, c.kinematic, group))
    cameras = add_cameras(list(zip(spec.cars, cars)))
    model = ms.compile()
    model.vis.map.znear = 0.05 / model.stat.extent  # near plane 5 cm: the markings do not z-fight at range
    model.vis.map.zfar = 3000.0 / model.stat.extent
    data = mujoco.MjData(model)
    layout = _bind(model, spec, cars, peds, lamps, cameras)
    world = World(model=model, data=data, lanemap=lanemap, spec=spec, layout=layout,
                  kin_speed=np.array([c.speed for c in spec.cars], float))
    # Initial speeds: chassis velocity along the heading, wheels rolling.
    for c, ids in zip(spec.cars, layout.cars):
        if c.kinematic:
            continue
        a = ids.qvel_adr
        data.qvel[a : a + 3] = [c.speed * math.cos(c.yaw), c.speed * math.sin(c.yaw), 0.0]
        data.qvel[list(ids.spin_dof)] = c.speed / c.params.wheel_radius
    mujoco.mj_forward(model, data)
    _update_scenery(world)
    x, y, yaw, speed, _, _ = _car_arrays(world)
    world.prev_speed, world.prev_yaw = speed, yaw
    return world


def _update_scenery(world: World) -> None:
    """Lamp colours and pedestrian poses for the current frame (pure functions of the frame)."""
    m, d = world.model, world.data
    world.phases = (world.frame, tuple(lt.phase(world.frame, world.spec.frame_dt) for lt in world.lanemap.lights))
    for k, (phase, geoms) in enumerate(zip(world.phases[1], world.layout.lamp_geoms)):
        if world.lamp_phase.get(k) != phase:
            m.geom_rgba[geoms] = LAMP_TABLE[phase]
            world.lamp_phase[k] = phase
    world.ped_poses = (world.frame, tuple(p.position_at(world.frame, world.spec.frame_dt) for p in world.spec.pedestrians))
    for (x, y, yaw, _), mid in zip(world.ped_poses[1], world.layout.ped_mocap):
        d.mocap_pos[mid] = [x, y, 0.0]
        d.mocap_quat[mid] = yaw_quat(yaw)


def _car_arrays(world: World):
    """(x, y, yaw, speed, yaw_rate, steer) arrays (C,) of all cars from the current MjData."""
    d = world.data
    pos = d.xpos[world.layout.body]
    rot = d.xmat[world.layout.body].reshape(-1, 3, 3)
    yaw = np.arctan2(rot[:, 1, 0], rot[:, 0, 0])
    speed = world.kin_speed.copy()
    yaw_rate = np.zeros(len(world.layout.body))
    steer = np.zeros(len(world.layout.body))
    dyn = world.layout.dynamic
    if dyn.any():
        a = world.layout.qvel_adr[dyn]
        v = d.qvel[a[:, None] + np.arange(3)]  # world-frame linear velocity of the rear-axle origin
        w = d.qvel[a[:, None] + np.arange(3, 6)]  # body-frame angular velocity
        speed[dyn] = np.einsum("ci,ci->c", rot[dyn][:, :, 0], v)
        yaw_rate[dyn] = np.einsum("cj,cj->c", rot[dyn][:, 2, :], w)
        steer[dyn] = d.qpos[world.layout.steer_qpos[dyn]].mean(axis=1)
    return pos[:, 0], pos[:, 1], yaw, speed, yaw_rate, steer


def _apply(world: World, commands: Mapping[int, Command]) -> None:
    """Ackermann steering targets, drive torque and brake friction of every dynamic car (vectorised)."""
    m, d = world.model, world.data
    dyn = world.layout.dyn_index
    if not len(dyn):
        return
    steer = np.zeros(len(dyn))
    pedal = np.zeros(len(dyn))
    for k, i in enumerate(dyn):
        cmd = commands.get(world.car_ids[i])
        if cmd is not None:
            steer[k], pedal[k] = cmd.steer, cmd.pedal
    wb, half, lim, brake = world.layout.car_consts.T
    t = np.tan(np.clip(steer, -lim, lim))
    d.ctrl[world.layout.steer_act[dyn, 0]] = np.arctan(wb * t / (wb - half * t))
    d.ctrl[world.layout.steer_act[dyn, 1]] = np.arctan(wb * t / (wb + half * t))
    d.ctrl[world.layout.drive_act[dyn].ravel()] = np.repeat(np.maximum(pedal, 0.0), 2)
    m.dof_frictionloss[world.layout.spin_dof[dyn].ravel()] = ((np.maximum(-pedal, 0.0) * brake)[:, None]
                                                              * world.layout.brake_split).ravel()


def _check(world: World) -> None:
    """Raise Divergence on a bad state (MuJoCo warns and resets on NaN/Inf or huge accelerations) or a flipped car."""
    d = world.data
    bad = sum(
        int(d.warning[w].number)
        for w in (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADQACC)
    )
    if bad > world.bad_warnings or not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))):
        world.bad_warnings = bad
        raise Divergence(
            f"NaN/Inf or unstable physics state at frame {world.frame} (t = {d.time:.3f} s); MuJoCo reset the state"
        )
    up_z = d.xmat[world.layout.body][:, 8]
    flipped = np.flatnonzero(world.layout.dynamic & (up_z < _FLIP_UP_Z))
    if len(flipped):
        i = flipped[0]
        raise Divergence(f"car {world.car_ids[i]} flipped at frame {world.frame} (up axis z = {up_z[i]:.2f})")


def step(
    world: World,
    commands: Mapping[int, Command],
    kinematic_poses: Mapping[int, tuple[float, float, float, float]] | None = None,
) -> Snapshot:
    """Advance one frame (`spec.substeps` physics steps) and return the snapshot after it.

    Args:
        world: the world; its `frame` grows by one.
        commands: agent id -> Command for dynamic cars; a missing car gets Command(0, 0).
        kinematic_poses: agent id -> (x [m], y [m], yaw [rad], speed [m/s]) of replayed cars at the new
            frame; a replayed car without one keeps its pose.

    Raises:
        Divergence: NaN state or a flipped car, with the reason.
    """
    m, d = world.model, world.data
    if world.last_motion[0] == world.frame:  # the snapshot of this frame already read them
        _, world.prev_yaw, world.prev_speed = world.last_motion
    else:
        _, _, world.prev_yaw, world.prev_speed, _, _ = _car_arrays(world)
    _apply(world, commands)
    for aid, (x, y, yaw, v) in (kinematic_poses or {}).items():
        i = world.car_index(aid)
        if world.layout.dynamic[i]:
            raise ValueError(f"kinematic_poses: agent {aid} is a dynamic car; expected a kinematic one")
        d.mocap_pos[world.layout.mocap[i]] = [x, y, world.spec.cars[i].params.wheel_radius]
        d.mocap_quat[world.layout.mocap[i]] = yaw_quat(yaw)
        world.kin_speed[i] = v
    mujoco.mj_step(m, d, nstep=world.spec.substeps)
    world.frame += 1
    _update_scenery(world)
    mujoco.mj_kinematics(m, d)  # refresh mocap poses moved after the step
    _check(world)
    return snapshot(world)


def snapshot(world: World) -> Snapshot:
    """Frozen view of all agents and light phases at the current frame."""
    lm, fdt = world.lanemap, world.spec.frame_dt
    x, y, yaw, speed, yaw_rate, steer = _car_arrays(world)
    if world.frame > 0:
        accel = (speed - world.prev_speed) / fdt
        kin = ~world.layout.dynamic
        yaw_rate[kin] = wrap_angle(yaw[kin] - world.prev_yaw[kin]) / fdt
    else:
        accel = np.zeros_like(speed)
    world.last_motion = (world.frame, yaw.copy(), speed.copy())
    agents: list[AgentState] = []
    if len(x):
        lid = lm.locate_many(x, y, yaw, _LANE_OFFSET_MAX)
        cols = zip(
            x.tolist(), y.tolist(), yaw.tolist(), speed.tolist(), yaw_rate.tolist(), accel.tolist(), steer.tolist(), lid
        )
        for c, row in zip(world.spec.cars, cols):
            agents.append(AgentState(c.agent_id, c.kind, *row, c.params.length, c.params.width))
    if world.ped_poses[0] == world.frame:
        poses = world.ped_poses[1]
    else:
        poses = tuple(p.position_at(world.frame, fdt) for p in world.spec.pedestrians)
    for p, (px, py, pyaw, pv) in zip(world.spec.pedestrians, poses):
        agents.append(
            AgentState(
                p.agent_id, AgentKind.PEDESTRIAN, px, py, pyaw, pv, 0.0, 0.0, 0.0, -1, PEDESTRIAN_SIZE, PEDESTRIAN_SIZE
            )
        )
    if world.phases[0] == world.frame:
        phases = world.phases[1]
    else:
        phases = tuple(lt.phase(world.frame, fdt) for lt in lm.lights)
    return Snapshot(frame=world.frame, time_s=round(world.frame * fdt, 9), agents=tuple(agents), light_phases=phases)
