"""The multibody car: parameters, its own MjSpec (attached to a world with a prefix), bound ids, Ackermann, pedals."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import cv2
import mujoco
import numpy as np

# Collision bits. Wheels touch the ground and obstacles; a chassis touches other chassis and obstacles, never
# wheels (so a car does not collide with its own wheels) and not the ground (a car on its roof is a Divergence
# anyway; skipping those pairs saves a tenth of the collision time).
BIT_GROUND = 1
BIT_CHASSIS = 2
BIT_WHEEL = 4
BIT_OBSTACLE = 8
WHEELS = ("fl", "fr", "rl", "rr")
_ROOT = "body"  # root body of a car spec, renamed car{agent_id} when attached
# Tyre-road contact. MuJoCo's soft contacts turn a large friction demand (a sliding tyre) into extra normal force;
# with the default stiff contact a tyre sliding sideways launched the wheel and the car rolled over. A contact
# that stiffens with penetration (impedance 0.01 at touch -> 0.95 at 3 cm, solimp) with an overdamped 40 ms
# time constant (solref) keeps that lift self-limiting: saturated cornering slides or spins at about mu*g and
# the car stays upright (sim.bench.cornering: 15-40 m/s, steer 0.1-0.6 rad, roll < 1.1 deg).
TYRE_SOLREF = (0.04, 3.0)  # [s] time constant, damping ratio
TYRE_SOLIMP = (0.01, 0.95, 0.03, 0.5, 1.0)  # impedance at 0 and at `width` [m] penetration, width, midpoint, power


@dataclass(frozen=True)
class CarParams:
    """Geometry, mass and actuator limits of one car. The body frame origin is the rear-axle centre."""

    length: float = 4.5  # [m]
    width: float = 1.8  # [m]
    height: float = 1.45  # [m]
    wheelbase: float = 2.7  # [m]
    track: float = 1.56  # [m] distance between left and right wheel centres
    mass: float = 1500.0  # [kg] total, wheels included
    wheel_radius: float = 0.33  # [m]
    wheel_width: float = 0.22  # [m]
    wheel_mass: float = 20.0  # [kg] each
    max_steer: float = 0.6  # [rad] bicycle-model front wheel angle
    max_drive_torque: float = 800.0  # [N m] per driven (rear) wheel at pedal +1
    max_brake_torque: float = 1500.0  # [N m] mean per wheel at pedal -1 (4x this in all, split by brake_front_share)
    brake_front_share: float = 0.75  # [-] share of the brake torque on the front axle. Braking shifts load to the
    #   front (m a h / L); with an even split the unloaded rear wheels locked first at about 7 m/s^2 and the car spun
    #   (30 m/s: 105 deg of yaw). Measured straight-line braking with a small steer (tests/sim/test_car.py): 0.65 still
    #   spins at 8.5 m/s^2 from 35 m/s, 0.75 stays within a few degrees up to the tyre limit, as a passenger car's
    #   front-biased split (with ABS) does; at full pedal the front locks first and the car goes straight.
    rolling_damping: float = 0.5  # [N m s/rad] per wheel (rolling resistance)
    friction: float = 1.0  # tyre-road sliding friction coefficient
    cg_height: float = 0.55  # [m] centre of mass of the sprung mass above the ground (a sedan: 0.5-0.6)
    steer_kp: float = 1e5  # [N m/rad] steering position servo
    steer_kv: float = 2e3  # [N m s/rad]

    def __post_init__(self) -> None:
        for name in (
            "length",
            "width",
            "height",
            "wheelbase",
            "track",
            "mass",
            "wheel_radius",
            "wheel_width",
            "wheel_mass",
            "max_steer",
            "max_drive_torque",
            "max_brake_torque",
            "friction",
            "cg_height",
            "steer_kp",
            "steer_kv",
        ):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"CarParams.{name} = {v!r}; expected a finite number > 0")
        if not (isinstance(self.brake_front_share, (int, float)) and 0 < self.brake_front_share < 1):
            raise ValueError(f"CarParams.brake_front_share = {self.brake_front_share!r}; expected a share in (0, 1)")
        if not (self.rolling_damping >= 0):
            raise ValueError(f"CarParams.rolling_damping = {self.rolling_damping!r}; expected >= 0 [N m s/rad]")
        if self.wheelbase >= self.length:
            raise ValueError(f"CarParams.wheelbase = {self.wheelbase!r}; expected < length {self.length} [m]")
        if self.track >= self.width:
            raise ValueError(f"CarParams.track = {self.track!r}; expected < width {self.width} [m]")
        if self.max_steer >= 1.2:
            raise ValueError(f"CarParams.max_steer = {self.max_steer!r}; expected < 1.2 [rad]")
        if not self.wheel_radius < self.cg_height < self.height:
            raise ValueError(f"CarParams.cg_height = {self.cg_height!r}; expected between wheel_radius "
                             f"{self.wheel_radius} and height {self.height} [m]")
        if 4 * self.wheel_mass >= self.mass:
            raise ValueError(f"CarParams.wheel_mass = {self.wheel_mass!r}; expected 4 wheels lighter than mass")

    @property
    def rear_overhang(self) -> float:
        """Distance from the rear bumper to the rear axle [m]."""
        return (self.length - self.wheelbase) / 2


def ackermann(steer: float, params: CarParams) -> tuple[float, float]:
    """Left and right front wheel angles [rad] of a bicycle-model angle `steer` [rad] (clipped to max_steer)."""
    t = math.tan(min(max(steer, -params.max_steer), params.max_steer))
    wb, half = params.wheelbase, params.track / 2
    return math.atan(wb * t / (wb - half * t)), math.atan(wb * t / (wb + half * t))


def speed_pedal(v: float, v_target: float, params: CarParams = CarParams(), gain: float = 0.6) -> float:
    """Pedal in [-1, 1] that tracks `v_target` [m/s] from speed `v` [m/s]: P term plus rolling-loss feed-forward."""
    r = params.wheel_radius
    ff = 4 * params.rolling_damping * max(v_target, 0.0) / r / (2 * params.max_drive_torque)
    u = ff + gain * (v_target - v)
    if v_target <= 0.05 and v < 0.5:
        u = -1.0  # hold still
    return float(min(max(u, -1.0), 1.0))


def id_texture(agent_id: int, size: int = 64) -> np.ndarray:
    """A (size, 2*size, 3) uint8 plate with the agent id in black on white (cv2.putText)."""
    img = np.full((size, 2 * size, 3), 255, np.uint8)
    text = str(agent_id)
    scale = size / 30.0
    (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 3)
    cv2.putText(
        img, text, ((2 * size - tw) // 2, (size + th) // 2), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 3, cv2.LINE_AA
    )
    cv2.rectangle(img, (1, 1), (2 * size - 2, size - 2), (0, 0, 0), 2)
    return img


def yaw_quat(yaw: float) -> list[float]:
    """Quaternion (w, x, y, z) of a rotation by `yaw` [rad] about +z."""
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def _plate_mesh(spec: mujoco.MjSpec, name: str, half_w: float, half_h: float, vertical: bool) -> None:
    """A textured quad for the id plate, text `2*half_w` wide and `2*half_h` high [m].

    Horizontal (roof): in the body x-y plane facing +z, text reads along +x. Vertical (rear): in the y-z plane
    facing -x, text reads left to right for a viewer behind the car.
    """
    mesh = spec.add_mesh(name=name)
    if vertical:
        corners = [(0, half_w, -half_h), (0, -half_w, -half_h), (0, -half_w, half_h), (0, half_w, half_h)]
    else:
        corners = [(-half_w, -half_h, 0), (half_w, -half_h, 0), (half_w, half_h, 0), (-half_w, half_h, 0)]
    mesh.uservert = [c for corner in corners for c in corner]
    mesh.usertexcoord = [0, 1, 1, 1, 1, 0, 0, 0]  # bottom-left, bottom-right, top-right, top-left
    mesh.userface = [0, 1, 2, 0, 2, 3]
    mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL


@dataclass(frozen=True, eq=False)
class CarElements:
    """MjSpec handles of one car attached to a world spec (valid until that spec is compiled and bound).

    Kinematic cars have no joints or actuators: `free` is None and the tuples are empty.
    """

    agent_id: int
    kinematic: bool
    body: mujoco.MjsBody
    free: mujoco.MjsJoint | None
    steer_joints: tuple[mujoco.MjsJoint, ...]  # front left, front right
    steer_actuators: tuple[mujoco.MjsActuator, ...]  # front left, front right
    drive_actuators: tuple[mujoco.MjsActuator, ...]  # rear left, rear right
    spin_joints: tuple[mujoco.MjsJoint, ...]  # in WHEELS order


@dataclass(frozen=True)
class CarIds:
    """The MuJoCo ids of one car in a compiled model, resolved once from its `CarElements` (-1: none)."""

    agent_id: int
    body: int  # body id of the chassis (the car's root body)
    mocap: int  # mocap id (kinematic cars), else -1
    qvel_adr: int  # first dof of the free joint, else -1
    steer_act: tuple[int, int]  # actuator ids, front left / right
    steer_qpos: tuple[int, int]  # qpos addresses of the steering hinges
    drive_act: tuple[int, int]  # actuator ids, rear left / right
    spin_dof: tuple[int, int, int, int]  # dof addresses of the wheel spin hinges, WHEELS order


def bind_car(model: mujoco.MjModel, car: CarElements) -> CarIds:
    """Resolve a car's spec handles to ids in the model compiled from its spec."""
    body = model.bind(car.body).id
    if car.kinematic:
        return CarIds(car.agent_id, body, int(model.body_mocapid[body]), -1, (-1, -1), (-1, -1), (-1, -1), (-1,) * 4)
    jid = [model.bind(j).id for j in car.spin_joints]
    steer = [model.bind(j).id for j in car.steer_joints]
    return CarIds(
        agent_id=car.agent_id,
        body=body,
        mocap=-1,
        qvel_adr=int(model.jnt_dofadr[model.bind(car.free).id]),
        steer_act=tuple(model.bind(a).id for a in car.steer_actuators),
        steer_qpos=tuple(int(model.jnt_qposadr[j]) for j in steer),
        drive_act=tuple(model.bind(a).id for a in car.drive_actuators),
        spin_dof=tuple(int(model.jnt_dofadr[j]) for j in jid),
    )


def add_car(
    spec: mujoco.MjSpec,
    agent_id: int,
    x: float,
    y: float,
    yaw: float,
    rgba: tuple[float, float, float, float],
    params: CarParams,
    kinematic: bool = False,
    group: int = 0,
) -> CarElements:
    """Attach one car (`car_spec`) to `spec` with the prefix ``car{agent_id}_``, its body named ``car{agent_id}``.

    The car stands with its rear-axle centre at (x, y) [m] and heading `yaw` [rad], wheels on the ground.
    """
    child, car = car_spec(agent_id, rgba, params, kinematic, group)
    n = f"car{agent_id}"
    body = spec.worldbody.add_frame().attach_body(car.body, f"{n}_", "")  # the child's handles now live in `spec`
    body.name = n
    body.pos = [x, y, params.wheel_radius]
    body.quat = yaw_quat(yaw)
    return dataclasses.replace(car, body=body)


def car_spec(
    agent_id: int,
    rgba: tuple[float, float, float, float],
    params: CarParams,
    kinematic: bool = False,
    group: int = 0,
) -> tuple[mujoco.MjSpec, CarElements]:
    """A standalone MjSpec of one car and its element handles: root body ``body`` at the origin (rear-axle
    centre), unprefixed names.

    A dynamic car has a free joint, steering hinges on the front knuckles (position servos, Ackermann targets
    set by the caller), wheel spin hinges, motors on the rear wheels; brakes are the spin joints' friction loss,
    set per frame. A kinematic car is a mocap body with the same geoms and no joints (replayed tracks).
    Visible geoms go in geom `group` (the observer car's own body is hidden from its camera that way); the
    roof and rear plates show `agent_id`.
    """
    spec = mujoco.MjSpec()
    spec.compiler.degree = False
    p = params
    r = p.wheel_radius
    plate = "plate"
    spec.add_texture(
        name=f"{plate}_tex",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        width=128,
        height=64,
        nchannel=3,
        data=id_texture(agent_id).ravel().tolist(),
    )
    mat = spec.add_material(name=f"{plate}_mat")
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = f"{plate}_tex"
    _plate_mesh(spec, f"{plate}_roof_mesh", 1.1, 0.55, vertical=False)
    _plate_mesh(spec, f"{plate}_rear_mesh", 0.3, 0.15, vertical=True)

    body = spec.worldbody.add_body(name=_ROOT, mocap=kinematic)
    free = None
    if not kinematic:
        free = body.add_freejoint(name="free")
    steer_joints, steer_acts, drive_acts, spin_joints = [], [], [], []
    chassis_bits = dict(contype=BIT_CHASSIS, conaffinity=BIT_CHASSIS | BIT_OBSTACLE, group=group)
    no_bits = dict(contype=0, conaffinity=0, group=group)
    cx = p.wheelbase / 2
    body_mass = p.mass - 4 * p.wheel_mass - (0 if kinematic else 2 * 5.0)
    lower_h = 0.5 * p.height
    if not kinematic:  # the sprung mass: a box's inertia (the lower body's size), its centre at cg_height
        body.explicitinertial = True
        body.mass = body_mass
        body.ipos = [cx, 0, p.cg_height - r]
        body.inertia = [body_mass / 12 * (a * a + b * b)
                        for a, b in ((p.width, lower_h), (p.length, lower_h), (p.length, p.width))]
    body.add_geom(
        name="chassis",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[p.length / 2, p.width / 2, lower_h / 2],
        pos=[cx, 0, 0.2 - r + lower_h / 2],
        rgba=list(rgba),
        mass=0.0,
        **chassis_bits,
    )
    cab_h = p.height - 0.2 - lower_h
    cab_top = p.height - r
    body.add_geom(
        name="cabin",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.3 * p.length, 0.45 * p.width, cab_h / 2],
        pos=[cx - 0.1 * p.length, 0, cab_top - cab_h / 2],
        rgba=[0.15, 0.18, 0.22, 1.0],
        mass=0.0,
        **no_bits,
    )  # visual: the chassis box takes the car-to-car contacts
    body.add_geom(
        name="plate_roof",
        type=mujoco.mjtGeom.mjGEOM_MESH,
        meshname=f"{plate}_roof_mesh",
        material=f"{plate}_mat",
        pos=[cx - 0.1 * p.length, 0, cab_top + 0.005],
        mass=0.0,
        **no_bits,
    )
    body.add_geom(
        name="plate_rear",
        type=mujoco.mjtGeom.mjGEOM_MESH,
        meshname=f"{plate}_rear_mesh",
        material=f"{plate}_mat",
        pos=[-p.rear_overhang - 0.005, 0, 0.2 - r + lower_h / 2],
        mass=0.0,
        **no_bits,
    )
    wheel_bits = dict(contype=BIT_WHEEL, conaffinity=BIT_GROUND | BIT_OBSTACLE)
    wheel_quat = [math.sqrt(0.5), math.sqrt(0.5), 0, 0]  # cylinder axis (local z) -> body y
    for w in WHEELS:
        wx = p.wheelbase if w[0] == "f" else 0.0
        wy = p.track / 2 if w[1] == "l" else -p.track / 2
        parent = body
        if w[0] == "f" and not kinematic:
            parent = body.add_body(
                name=f"knuckle_{w}", pos=[wx, wy, 0], mass=5.0, inertia=[0.1, 0.1, 0.1], explicitinertial=True
            )
            steer_joints.append(parent.add_joint(
                name=f"steer_{w}",
                type=mujoco.mjtJoint.mjJNT_HINGE,
                axis=[0, 0, 1],
                range=[-1.3 * p.max_steer, 1.3 * p.max_steer],
            ))
            act = spec.add_actuator(name=f"steer_{w}", target=f"steer_{w}", trntype=mujoco.mjtTrn.mjTRN_JOINT)
            steer_acts.append(act)
            act.set_to_position(kp=p.steer_kp, kv=p.steer_kv)
            act.ctrlrange = [-1.3 * p.max_steer, 1.3 * p.max_steer]
            wx, wy = 0.0, 0.0
        wb = parent.add_body(name=f"wheel_{w}", pos=[wx, wy, 0])
        if not kinematic:
            spin_joints.append(wb.add_joint(
                name=f"spin_{w}", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 1, 0], damping=p.rolling_damping
            ))
        wb.add_geom(
            name=f"tyre_{w}",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[r, p.wheel_width / 2, 0],
            quat=wheel_quat,
            rgba=[0.08, 0.08, 0.08, 1.0],
            mass=p.wheel_mass,
            **no_bits,
        )
        if not kinematic:  # a sphere contacts the ground at one point (a cylinder gives two): half the contacts
            wb.add_geom(
                name=f"contact_{w}",
                type=mujoco.mjtGeom.mjGEOM_SPHERE,
                size=[r, 0, 0],
                mass=0.0,
                friction=[p.friction, 0.005, 1e-4],
                solref=list(TYRE_SOLREF),
                solimp=list(TYRE_SOLIMP),
                priority=1,  # its own friction and softness, not a mix with the ground's
                group=3,
                rgba=[0, 0, 0, 0],
                **wheel_bits,
            )
        wb.add_geom(
            name=f"hub_{w}",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[0.55 * r, p.wheel_width / 2 + 0.005, 0],
            quat=wheel_quat,
            rgba=[0.7, 0.7, 0.72, 1.0],
            mass=0.0,
            **no_bits,
        )
        if w[0] == "r" and not kinematic:
            act = spec.add_actuator(name=f"drive_{w}", target=f"spin_{w}", trntype=mujoco.mjtTrn.mjTRN_JOINT)
            drive_acts.append(act)
            act.set_to_motor()
            act.gear = [p.max_drive_torque, 0, 0, 0, 0, 0]
            act.ctrlrange = [0.0, 1.0]
    if kinematic:
        return spec, CarElements(agent_id, True, body, None, (), (), (), ())
    return spec, CarElements(agent_id, False, body, free, tuple(steer_joints), tuple(steer_acts), tuple(drive_acts),
                             tuple(spin_joints))
