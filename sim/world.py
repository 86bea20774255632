"""The MuJoCo world: specs, one MjSpec builder (road, markings, lights, obstacles, pedestrians, cars), step, snapshot."""

from __future__ import annotations

import colorsys
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import mujoco
import numpy as np

from sim.car import BIT_GROUND, BIT_OBSTACLE, WHEELS, CarParams, add_car, yaw_quat
from sim.geometry import arc_length, box_corners, resample_count, segment_of, wrap_angle
from sim.lanemap import LaneMap
from sim.types import FRAME_DT, AgentKind, AgentState, BoundaryType, Command, LightPhase, Snapshot

_LANE_OFFSET_MAX = 4.0  # [m] a car farther than this from every lane centre has lane_id -1
_FLIP_UP_Z = 0.2  # a chassis whose up axis has a world-z component below this has flipped
PEDESTRIAN_SIZE = 0.5  # [m] footprint length and width reported for pedestrians
OBSERVER_GROUP = 2  # geom group of the observer car's own body, hidden from its camera


def _finite(name: str, v: float) -> None:
    if not (isinstance(v, (int, float)) and math.isfinite(v)):
        raise ValueError(f"{name} = {v!r}; expected a finite number")


@dataclass(frozen=True)
class CarSpec:
    """One car at its initial pose (rear-axle centre, world frame)."""

    agent_id: int
    kind: AgentKind
    x: float  # [m]
    y: float  # [m]
    yaw: float  # [rad]
    speed: float = 0.0  # [m/s] initial
    rgba: tuple[float, float, float, float] | None = None  # None: a distinct colour from the id
    params: CarParams = field(default_factory=CarParams)
    kinematic: bool = False  # replayed (mocap) car, e.g. CommonRoad tracks

    def __post_init__(self) -> None:
        if not isinstance(self.agent_id, int) or self.agent_id < 0:
            raise ValueError(f"CarSpec.agent_id = {self.agent_id!r}; expected an int >= 0")
        if not isinstance(self.kind, AgentKind) or self.kind == AgentKind.PEDESTRIAN:
            raise ValueError(f"CarSpec.kind = {self.kind!r}; expected AgentKind PLAYER, OBSERVER or AGENT")
        for name in ("x", "y", "yaw", "speed"):
            _finite(f"CarSpec.{name}", getattr(self, name))
        if not 0 <= self.speed <= 100 or max(abs(self.x), abs(self.y)) > 1e6:
            raise ValueError(f"CarSpec (x, y, speed) = ({self.x!r}, {self.y!r}, {self.speed!r}); "
                             "expected |x|, |y| <= 1e6 [m] and a speed in [0, 100] [m/s]")
        if self.rgba is not None and (len(self.rgba) != 4 or not all(0 <= c <= 1 for c in self.rgba)):
            raise ValueError(f"CarSpec.rgba = {self.rgba!r}; expected 4 numbers in [0, 1]")


@dataclass(frozen=True)
class ObstacleSpec:
    """A static construction-site obstacle that cars collide with."""

    kind: str  # "cone" | "barrier"
    x: float  # [m]
    y: float  # [m]
    yaw: float = 0.0  # [rad]

    def __post_init__(self) -> None:
        if self.kind not in OBSTACLE_SIZE:
            raise ValueError(f"ObstacleSpec.kind = {self.kind!r}; expected one of {sorted(OBSTACLE_SIZE)}")
        for name in ("x", "y", "yaw"):
            _finite(f"ObstacleSpec.{name}", getattr(self, name))

    def footprint(self) -> np.ndarray:
        """(4, 2) [m] corners of the footprint, counter-clockwise, world frame."""
        hx, hy, _ = OBSTACLE_SIZE[self.kind]
        return box_corners(self.x, self.y, self.yaw, hx, hy)


@dataclass(frozen=True)
class PedestrianSpec:
    """A kinematic pedestrian walking a polyline at constant speed from a start time, waiting at both ends."""

    agent_id: int
    path: tuple[tuple[float, float], ...]  # [m] world
    speed: float  # [m/s]
    start_time_s: float  # [s]

    def __post_init__(self) -> None:
        if not isinstance(self.agent_id, int) or self.agent_id < 0:
            raise ValueError(f"PedestrianSpec.agent_id = {self.agent_id!r}; expected an int >= 0")
        pts = tuple((float(p[0]), float(p[1])) for p in self.path)
        if len(pts) < 2 or not np.all(np.isfinite(pts)) or np.max(np.abs(pts)) > 1e6:
            raise ValueError(f"PedestrianSpec.path = {self.path!r}; expected >= 2 finite (x, y) points within +-1e6 [m]")
        if np.sum(np.linalg.norm(np.diff(np.array(pts), axis=0), axis=1)) <= 0:
            raise ValueError(f"PedestrianSpec.path = {self.path!r}; expected a path of positive length")
        object.__setattr__(self, "path", pts)
        if not (self.speed > 0 and math.isfinite(self.speed)):
            raise ValueError(f"PedestrianSpec.speed = {self.speed!r}; expected a finite speed > 0 [m/s]")
        if not (self.start_time_s >= 0 and math.isfinite(self.start_time_s)):
            raise ValueError(f"PedestrianSpec.start_time_s = {self.start_time_s!r}; expected a finite time >= 0 [s]")

    def position_at(self, frame: int, frame_dt: float = FRAME_DT) -> tuple[float, float, float, float]:
        """(x [m], y [m], yaw [rad], speed [m/s]) at integer `frame`; a pure function of the frame."""
        pts = np.array(self.path)
        seg = np.diff(pts, axis=0)
        seg_len = np.linalg.norm(seg, axis=1)
        cum = arc_length(pts)
        t = frame * frame_dt - self.start_time_s
        dist = min(max(t, 0.0) * self.speed, cum[-1])
        moving = 0.0 < t and dist < cum[-1]
        k = int(segment_of(cum, dist))
        while seg_len[k] == 0 and k > 0:
            k -= 1
        u = (dist - cum[k]) / seg_len[k] if seg_len[k] > 0 else 0.0
        x, y = pts[k] + u * seg[k]
        return float(x), float(y), float(math.atan2(seg[k, 1], seg[k, 0])), self.speed if moving else 0.0


@dataclass(frozen=True)
class WorldSpec:
    """Everything placed in one world: cars, obstacles, pedestrians and the two clocks."""

    cars: tuple[CarSpec, ...]
    obstacles: tuple[ObstacleSpec, ...] = ()
    pedestrians: tuple[PedestrianSpec, ...] = ()
    physics_dt: float = 0.01  # [s]
    frame_dt: float = FRAME_DT  # [s]

    def __post_init__(self) -> None:
        object.__setattr__(self, "cars", tuple(self.cars))
        object.__setattr__(self, "obstacles", tuple(self.obstacles))
        object.__setattr__(self, "pedestrians", tuple(self.pedestrians))
        ids = [c.agent_id for c in self.cars] + [p.agent_id for p in self.pedestrians]
        dup = sorted({i for i in ids if ids.count(i) > 1})
        if dup:
            raise ValueError(f"WorldSpec: duplicate agent ids {dup}; expected unique ids over cars and pedestrians")
        if not (1e-4 <= self.physics_dt <= 0.05):
            raise ValueError(f"WorldSpec.physics_dt = {self.physics_dt!r}; expected a stable step in [1e-4, 0.05] [s]")
        if not (self.frame_dt >= self.physics_dt and math.isfinite(self.frame_dt)):
            raise ValueError(f"WorldSpec.frame_dt = {self.frame_dt!r}; expected >= physics_dt {self.physics_dt} [s]")
        ratio = self.frame_dt / self.physics_dt
        if abs(ratio - round(ratio)) > 1e-6:
            raise ValueError(
                f"WorldSpec.frame_dt = {self.frame_dt!r}; expected a multiple of physics_dt {self.physics_dt}"
            )

    @property
    def substeps(self) -> int:
        """Physics steps per frame."""
        return round(self.frame_dt / self.physics_dt)


class Divergence(RuntimeError):
    """The physics diverged (NaN state, a flipped car); `reason` says what happened."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def car_colour(agent_id: int) -> tuple[float, float, float, float]:
    """A distinct saturated colour per id (golden-ratio hue spacing)."""
    r, g, b = colorsys.hsv_to_rgb((0.07 + 0.618034 * agent_id) % 1.0, 0.75, 0.9)
    return (r, g, b, 1.0)


@dataclass
class World:
    """A compiled world: the MuJoCo model and data plus handles (ids) of what the builder created."""

    model: mujoco.MjModel
    data: mujoco.MjData
    lanemap: LaneMap
    spec: WorldSpec
    frame: int = 0
    car_ids: tuple[int, ...] = ()  # agent ids of the cars, in spec order
    body: np.ndarray = field(default_factory=lambda: np.zeros(0, int))  # (C,) body id per car
    dynamic: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))  # (C,) False for kinematic cars
    qvel_adr: np.ndarray = field(default_factory=lambda: np.zeros(0, int))  # (C,) free-joint dof address or -1
    steer_act: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), int))  # (C, 2) left, right
    steer_qpos: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), int))  # (C, 2)
    drive_act: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), int))  # (C, 2)
    spin_dof: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), int))  # (C, 4)
    mocap: np.ndarray = field(default_factory=lambda: np.zeros(0, int))  # (C,) mocap id or -1
    ped_mocap: np.ndarray = field(default_factory=lambda: np.zeros(0, int))  # (P,)
    lamp_geoms: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), int))  # (L, 3) green, amber, red
    geom_agent: np.ndarray = field(default_factory=lambda: np.zeros(0, int))  # (ngeom,) agent id or -1
    kin_speed: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (C,) [m/s] last replayed speed
    prev_speed: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (C,) [m/s] at the previous frame
    prev_yaw: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (C,) [rad] at the previous frame
    bad_warnings: int = 0
    dyn_index: np.ndarray = field(default_factory=lambda: np.zeros(0, int))  # indices of the dynamic cars
    car_consts: np.ndarray = field(
        default_factory=lambda: np.zeros((0, 4))
    )  # (D, 4) wheelbase, track/2, max_steer, brake
    lamp_phase: dict[int, LightPhase] = field(default_factory=dict)  # phase shown by each light's lamps
    phases: tuple[int, tuple[LightPhase, ...]] = (-1, ())  # (frame, light phases) of the last scenery update
    last_motion: tuple[int, np.ndarray, np.ndarray] = (-1, np.zeros(0), np.zeros(0))  # (frame, yaw, speed) snapshotted

    def car_index(self, agent_id: int) -> int:
        """Index of a car in the handle arrays; KeyError names the id."""
        try:
            return self.car_ids.index(agent_id)
        except ValueError:
            raise KeyError(f"agent_id {agent_id} is not a car (cars: {list(self.car_ids)})") from None


# ---------------------------------------------------------------- static scenery
OBSTACLE_SIZE = {"cone": (0.2, 0.2, 0.36), "barrier": (1.0, 0.2, 0.5)}  # [m] half extents x, y, z
_ROAD_Z, _MARK_Z = 0.004, 0.008  # [m] visual layers above the contact plane
_MARK_HALF_W = 0.075  # [m] half width of a painted line
_DASH_ON, _DASH_PERIOD = 3.0, 9.0  # [m] broken line: 3 m dash every 9 m
_LAMP_RGB = {LightPhase.GREEN: (0.1, 1.0, 0.25), LightPhase.AMBER: (1.0, 0.7, 0.0), LightPhase.RED: (1.0, 0.08, 0.05)}
_VISUAL = dict(contype=0, conaffinity=0)
_GROUND = dict(contype=BIT_GROUND, conaffinity=0)
_STATIC = dict(contype=BIT_OBSTACLE, conaffinity=0)


class _MeshBuilder:
    """Accumulates flat triangles (z = const) into one visual mesh, all facing up."""

    def __init__(self) -> None:
        self.verts: list[np.ndarray] = []
        self.faces: list[np.ndarray] = []
        self.n = 0

    def add(self, pts: np.ndarray, faces: np.ndarray) -> None:
        a, b, c = pts[faces[:, 0]], pts[faces[:, 1]], pts[faces[:, 2]]
        cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
        faces = np.where((cross < 0)[:, None], faces[:, [0, 2, 1]], faces)[np.abs(cross) > 1e-8]
        self.verts.append(pts)
        self.faces.append(faces + self.n)
        self.n += len(pts)

    def strip(self, left: np.ndarray, right: np.ndarray) -> None:
        k = len(left)
        i = np.arange(k - 1)
        faces = np.concatenate([np.stack([i, k + i, k + i + 1], 1), np.stack([i, k + i + 1, i + 1], 1)])
        self.add(np.concatenate([left, right]), faces)

    def line(self, poly: np.ndarray, half_w: float) -> None:
        d = np.gradient(poly, axis=0)
        nrm = np.stack([-d[:, 1], d[:, 0]], 1) / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
        self.strip(poly + half_w * nrm, poly - half_w * nrm)

    def emit(self, ms: mujoco.MjSpec, name: str, z: float, rgba: tuple[float, ...]) -> None:
        if not self.faces or not sum(len(f) for f in self.faces):
            return
        v = np.concatenate(self.verts)
        mesh = ms.add_mesh(name=f"{name}_mesh")
        mesh.uservert = np.concatenate([v, np.full((len(v), 1), z)], 1).ravel().tolist()
        mesh.userface = np.concatenate(self.faces).ravel().tolist()
        mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
        ms.add_material(name=f"{name}_mat", rgba=list(rgba), specular=0.1, shininess=0.1)
        ms.worldbody.add_geom(
            name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"{name}_mesh", material=f"{name}_mat", **_VISUAL
        )


def _dashes(poly: np.ndarray) -> list[np.ndarray]:
    s = arc_length(poly)
    out = []
    for a in np.arange(0.0, s[-1], _DASH_PERIOD):
        t = np.linspace(a, min(a + _DASH_ON, s[-1]), 4)
        if t[-1] - t[0] > 0.2:
            out.append(np.stack([np.interp(t, s, poly[:, 0]), np.interp(t, s, poly[:, 1])], 1))
    return out


def _unique(polys: list[np.ndarray]) -> list[np.ndarray]:
    """Drop boundaries shared by two lanes (same points, either direction)."""
    seen, out = set(), []
    for p in polys:
        key = frozenset([tuple(np.round(p[0], 1)), tuple(np.round(p[-1], 1)), round(float(arc_length(p)[-1]), 0)])
        if key not in seen:
            seen.add(key)
            out.append(p)
    return out


def _add_environment(ms: mujoco.MjSpec, lm: LaneMap) -> None:
    """Ground plane, sky, lights, road surface, markings, stop lines, crosswalks and traffic-light poles."""
    ms.visual.global_.offwidth, ms.visual.global_.offheight = 1280, 960
    ms.visual.headlight.ambient = [0.45, 0.45, 0.45]
    ms.visual.headlight.diffuse = [0.35, 0.35, 0.35]
    ms.add_texture(
        name="sky",
        type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
        rgb1=[0.55, 0.7, 0.9],
        rgb2=[0.9, 0.93, 0.97],
        width=64,
        height=64,
    )
    ms.add_texture(
        name="grass",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
        rgb1=[0.36, 0.5, 0.3],
        rgb2=[0.33, 0.47, 0.28],
        width=64,
        height=64,
    )
    mat = ms.add_material(name="grass", texrepeat=[1.0, 1.0], texuniform=True)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "grass"
    ms.worldbody.add_light(
        name="sun",
        type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
        dir=[0.3, 0.2, -1.0],
        diffuse=[0.6, 0.6, 0.6],
        castshadow=True,
    )
    lo, hi = lm.bounds_min, lm.bounds_max
    centre, half = (lo + hi) / 2, (hi - lo) / 2 + 150.0
    ms.worldbody.add_geom(
        name="ground",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[half[0], half[1], 1.0],
        pos=[centre[0], centre[1], 0.0],
        material="grass",
        **_GROUND,
    )
    road, marks = _MeshBuilder(), _MeshBuilder()
    for ln in lm.lanes:
        n = max(2, int(math.ceil(max(arc_length(ln.left)[-1], arc_length(ln.right)[-1]) / 1.0)) + 1)
        road.strip(resample_count(ln.left, n), resample_count(ln.right, n))
    for poly in lm.junctions:
        c = poly.mean(axis=0)
        k = len(poly)
        i = np.arange(k)
        road.add(np.concatenate([c[None], poly]), np.stack([np.zeros(k, int), 1 + i, 1 + (i + 1) % k], 1))
    for poly in _unique(lm.boundary_polylines(BoundaryType.SOLID)):
        marks.line(poly, _MARK_HALF_W)
    for poly in _unique(lm.boundary_polylines(BoundaryType.BROKEN)):
        for dash in _dashes(poly):
            marks.line(dash, _MARK_HALF_W)
    for sl in lm.stop_lines:
        marks.line(np.array([sl.p0, sl.p1], float), 0.2)
    for cw in lm.crosswalks:
        p0, p1 = np.array(cw.p0, float), np.array(cw.p1, float)
        u = (p1 - p0) / max(np.linalg.norm(p1 - p0), 1e-9)
        for a in np.arange(0.25, np.linalg.norm(p1 - p0) - 0.25, 1.0):
            marks.line(np.array([p0 + a * u, p0 + (a + 0.5) * u]), cw.width / 2)
    road.emit(ms, "road", _ROAD_Z, (0.22, 0.22, 0.24, 1.0))
    marks.emit(ms, "markings", _MARK_Z, (0.95, 0.95, 0.92, 1.0))
    for lt in lm.lights:
        x, y = lt.position
        n = f"light{lt.light_id}"
        ms.worldbody.add_geom(
            name=f"{n}_pole",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[0.08, 2.0, 0],
            pos=[x, y, 2.0],
            rgba=[0.3, 0.3, 0.32, 1],
            **_VISUAL,
        )
        ms.worldbody.add_geom(
            name=f"{n}_head",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[0.1, 0.1, 0.5],
            pos=[x, y, 4.3],
            rgba=[0.1, 0.1, 0.1, 1],
            **_VISUAL,
        )
        for k, ph in enumerate((LightPhase.GREEN, LightPhase.AMBER, LightPhase.RED)):
            ms.worldbody.add_geom(
                name=f"{n}_lamp_{ph.name.lower()}",
                type=mujoco.mjtGeom.mjGEOM_SPHERE,
                size=[0.16, 0, 0],
                pos=[x, y, 3.98 + 0.32 * k],
                **_VISUAL,
            )


def _lamp_rgba(phase: LightPhase) -> np.ndarray:
    """(3, 4) rgba of the green, amber and red lamps: the active one lit, the others dim."""
    return np.array([[*(c if ph == phase else tuple(0.22 * v for v in c)), 1.0] for ph, c in _LAMP_RGB.items()])


_LAMP_TABLE = {ph: _lamp_rgba(ph) for ph in LightPhase}


def _lamp_geom_ids(model: mujoco.MjModel, lm: LaneMap) -> np.ndarray:
    g = mujoco.mjtObj.mjOBJ_GEOM
    return np.array(
        [
            [
                mujoco.mj_name2id(model, g, f"light{lt.light_id}_lamp_{ph.name.lower()}")
                for ph in (LightPhase.GREEN, LightPhase.AMBER, LightPhase.RED)
            ]
            for lt in lm.lights
        ],
        int,
    ).reshape(-1, 3)


def _add_obstacles(ms: mujoco.MjSpec, obstacles: list[ObstacleSpec]) -> None:
    for i, o in enumerate(obstacles):
        hx, hy, hz = OBSTACLE_SIZE[o.kind]
        quat = yaw_quat(o.yaw)
        body = ms.worldbody.add_body(name=f"{o.kind}{i}", pos=[o.x, o.y, 0.0], quat=quat)
        if o.kind == "cone":
            body.add_geom(
                name=f"{o.kind}{i}_base",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[hx, hy, 0.02],
                pos=[0, 0, 0.02],
                rgba=[0.1, 0.1, 0.1, 1],
                **_STATIC,
            )
            body.add_geom(
                name=f"{o.kind}{i}_body",
                type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                size=[0.13, hz, 0],
                pos=[0, 0, hz],
                rgba=[1.0, 0.45, 0.0, 1],
                **_STATIC,
            )
            body.add_geom(
                name=f"{o.kind}{i}_band",
                type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                size=[0.135, 0.05, 0],
                pos=[0, 0, 1.3 * hz],
                rgba=[1, 1, 1, 1],
                **_VISUAL,
            )
        else:
            body.add_geom(
                name=f"{o.kind}{i}_body",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[hx, hy, hz],
                pos=[0, 0, hz],
                rgba=[0.85, 0.1, 0.1, 1],
                **_STATIC,
            )
            body.add_geom(
                name=f"{o.kind}{i}_stripe",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[hx + 0.005, hy + 0.005, 0.08],
                pos=[0, 0, 1.4 * hz],
                rgba=[1, 1, 1, 1],
                **_VISUAL,
            )


def _add_pedestrian(ms: mujoco.MjSpec, agent_id: int, x: float, y: float, yaw: float) -> None:
    body = ms.worldbody.add_body(name=f"ped{agent_id}", pos=[x, y, 0.0], quat=yaw_quat(yaw), mocap=True)
    body.add_geom(
        name=f"ped{agent_id}_body",
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        size=[0.2, 0.45, 0],
        pos=[0, 0, 0.9],
        rgba=[0.2, 0.3, 0.8, 1],
        **_VISUAL,
    )
    body.add_geom(
        name=f"ped{agent_id}_head",
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        size=[0.12, 0, 0],
        pos=[0, 0, 1.65],
        rgba=[0.9, 0.75, 0.6, 1],
        **_VISUAL,
    )


def _camera_quat(pitch: float) -> list[float]:
    """Quaternion of a camera looking along body +x, pitched down by `pitch` [rad], image up ~ +z."""
    c, s = math.cos(pitch), math.sin(pitch)
    mat = np.array([[0.0, s, -c], [-1.0, 0.0, 0.0], [0.0, c, s]])  # columns: camera x, y, z in the body frame
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, mat.ravel())
    return q.tolist()


def _add_cameras(ms: mujoco.MjSpec, cars: tuple[CarSpec, ...]) -> None:
    """An observer camera on every OBSERVER car, a chase camera behind every PLAYER (or the first car)."""
    chase = [c for c in cars if c.kind == AgentKind.PLAYER] or list(cars[:1])
    for c in cars:
        body = ms.body(f"car{c.agent_id}")
        r = c.params.wheel_radius
        if c.kind == AgentKind.OBSERVER:
            body.add_camera(
                name=f"car{c.agent_id}_cam",
                pos=[1.6, 0.0, c.params.height - r + 0.1],
                quat=_camera_quat(0.08),
                fovy=60.0,
            )
        if c in chase:
            body.add_camera(name=f"car{c.agent_id}_chase", pos=[-7.0, 0.0, 2.6], quat=_camera_quat(0.2), fovy=60.0)


def build_world(lanemap: LaneMap, spec: WorldSpec) -> World:
    """Build and compile one MjSpec from the map and the world spec; returns the world at frame 0."""
    ms = mujoco.MjSpec()
    ms.compiler.degree = False
    ms.modelname = lanemap.name or "trajpred"
    ms.option.timestep = spec.physics_dt
    ms.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    _add_environment(ms, lanemap)
    _add_obstacles(ms, list(spec.obstacles))
    for p in spec.pedestrians:
        x, y, yaw, _ = p.position_at(0, spec.frame_dt)
        _add_pedestrian(ms, p.agent_id, x, y, yaw)
    for c in spec.cars:
        group = OBSERVER_GROUP if c.kind == AgentKind.OBSERVER else 0
        add_car(ms, c.agent_id, c.x, c.y, c.yaw, c.rgba or car_colour(c.agent_id), c.params, c.kinematic, group)
    _add_cameras(ms, spec.cars)
    model = ms.compile()
    model.vis.map.znear = 0.05 / model.stat.extent  # near plane 5 cm: the markings do not z-fight at range
    model.vis.map.zfar = 3000.0 / model.stat.extent
    data = mujoco.MjData(model)

    def oid(kind: mujoco.mjtObj, name: str) -> int:
        return mujoco.mj_name2id(model, kind, name)

    B, J, A = mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_ACTUATOR
    n = [f"car{c.agent_id}" for c in spec.cars]
    dyn = np.array([not c.kinematic for c in spec.cars], bool)
    jnt = lambda name: model.jnt_dofadr[oid(J, name)]  # noqa: E731
    world = World(
        model=model,
        data=data,
        lanemap=lanemap,
        spec=spec,
        car_ids=tuple(c.agent_id for c in spec.cars),
    )
    world.body = np.array([oid(B, s) for s in n], int)
    world.dynamic = dyn
    world.dyn_index = np.flatnonzero(dyn)
    world.car_consts = np.array(
        [
            [c.params.wheelbase, c.params.track / 2, c.params.max_steer, c.params.max_brake_torque]
            for c in spec.cars
            if not c.kinematic
        ]
    ).reshape(-1, 4)
    world.qvel_adr = np.array([jnt(f"{s}_free") if d else -1 for s, d in zip(n, dyn)], int)
    world.steer_act = np.array(
        [[oid(A, f"{s}_steer_{w}") for w in ("fl", "fr")] if d else [-1, -1] for s, d in zip(n, dyn)], int
    ).reshape(-1, 2)
    world.steer_qpos = np.array(
        [
            [model.jnt_qposadr[oid(J, f"{s}_steer_{w}")] for w in ("fl", "fr")] if d else [-1, -1]
            for s, d in zip(n, dyn)
        ],
        int,
    ).reshape(-1, 2)
    world.drive_act = np.array(
        [[oid(A, f"{s}_drive_{w}") for w in ("rl", "rr")] if d else [-1, -1] for s, d in zip(n, dyn)], int
    ).reshape(-1, 2)
    world.spin_dof = np.array(
        [[jnt(f"{s}_spin_{w}") for w in WHEELS] if d else [-1] * 4 for s, d in zip(n, dyn)], int
    ).reshape(-1, 4)
    world.mocap = np.array([model.body_mocapid[b] for b in world.body], int)
    world.ped_mocap = np.array([model.body_mocapid[oid(B, f"ped{p.agent_id}")] for p in spec.pedestrians], int)
    world.lamp_geoms = _lamp_geom_ids(model, lanemap)
    world.geom_agent = np.full(model.ngeom, -1, int)
    for aid, b in [(c.agent_id, f"car{c.agent_id}") for c in spec.cars] + [
        (p.agent_id, f"ped{p.agent_id}") for p in spec.pedestrians
    ]:
        root = oid(B, b)
        world.geom_agent[model.body_rootid[model.geom_bodyid] == root] = aid
    # Initial speeds: chassis velocity along the heading, wheels rolling.
    world.kin_speed = np.array([c.speed for c in spec.cars], float)
    for i, c in enumerate(spec.cars):
        if c.kinematic:
            continue
        a = world.qvel_adr[i]
        data.qvel[a : a + 3] = [c.speed * math.cos(c.yaw), c.speed * math.sin(c.yaw), 0.0]
        data.qvel[world.spin_dof[i]] = c.speed / c.params.wheel_radius
    mujoco.mj_forward(model, data)
    _update_scenery(world)
    x, y, yaw, speed, _, _ = _car_arrays(world)
    world.prev_speed, world.prev_yaw = speed, yaw
    return world


def _update_scenery(world: World) -> None:
    """Lamp colours and pedestrian poses for the current frame (pure functions of the frame)."""
    m, d = world.model, world.data
    world.phases = (world.frame, tuple(lt.phase(world.frame, world.spec.frame_dt) for lt in world.lanemap.lights))
    for k, (phase, geoms) in enumerate(zip(world.phases[1], world.lamp_geoms)):
        if world.lamp_phase.get(k) != phase:
            m.geom_rgba[geoms] = _LAMP_TABLE[phase]
            world.lamp_phase[k] = phase
    for p, mid in zip(world.spec.pedestrians, world.ped_mocap):
        x, y, yaw, _ = p.position_at(world.frame, world.spec.frame_dt)
        d.mocap_pos[mid] = [x, y, 0.0]
        d.mocap_quat[mid] = yaw_quat(yaw)


def _car_arrays(world: World):
    """(x, y, yaw, speed, yaw_rate, steer) arrays (C,) of all cars from the current MjData."""
    d = world.data
    pos = d.xpos[world.body]
    rot = d.xmat[world.body].reshape(-1, 3, 3)
    yaw = np.arctan2(rot[:, 1, 0], rot[:, 0, 0])
    speed = world.kin_speed.copy()
    yaw_rate = np.zeros(len(world.body))
    steer = np.zeros(len(world.body))
    dyn = world.dynamic
    if dyn.any():
        a = world.qvel_adr[dyn]
        v = d.qvel[a[:, None] + np.arange(3)]  # world-frame linear velocity of the rear-axle origin
        w = d.qvel[a[:, None] + np.arange(3, 6)]  # body-frame angular velocity
        speed[dyn] = np.einsum("ci,ci->c", rot[dyn][:, :, 0], v)
        yaw_rate[dyn] = np.einsum("cj,cj->c", rot[dyn][:, 2, :], w)
        steer[dyn] = d.qpos[world.steer_qpos[dyn]].mean(axis=1)
    return pos[:, 0], pos[:, 1], yaw, speed, yaw_rate, steer


def _apply(world: World, commands: Mapping[int, Command]) -> None:
    """Ackermann steering targets, drive torque and brake friction of every dynamic car (vectorised)."""
    m, d = world.model, world.data
    dyn = world.dyn_index
    if not len(dyn):
        return
    steer = np.zeros(len(dyn))
    pedal = np.zeros(len(dyn))
    for k, i in enumerate(dyn):
        cmd = commands.get(world.car_ids[i])
        if cmd is not None:
            steer[k], pedal[k] = cmd.steer, cmd.pedal
    wb, half, lim, brake = world.car_consts.T
    t = np.tan(np.clip(steer, -lim, lim))
    d.ctrl[world.steer_act[dyn, 0]] = np.arctan(wb * t / (wb - half * t))
    d.ctrl[world.steer_act[dyn, 1]] = np.arctan(wb * t / (wb + half * t))
    d.ctrl[world.drive_act[dyn].ravel()] = np.repeat(np.maximum(pedal, 0.0), 2)
    m.dof_frictionloss[world.spin_dof[dyn].ravel()] = np.repeat(np.maximum(-pedal, 0.0) * brake, 4)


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
    up_z = d.xmat[world.body][:, 8]
    flipped = np.flatnonzero(world.dynamic & (up_z < _FLIP_UP_Z))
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
        if world.dynamic[i]:
            raise ValueError(f"kinematic_poses: agent {aid} is a dynamic car; expected a kinematic one")
        d.mocap_pos[world.mocap[i]] = [x, y, world.spec.cars[i].params.wheel_radius]
        d.mocap_quat[world.mocap[i]] = yaw_quat(yaw)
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
        kin = ~world.dynamic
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
    for p in world.spec.pedestrians:
        px, py, pyaw, pv = p.position_at(world.frame, fdt)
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
