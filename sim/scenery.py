"""The static scenery of a world's MjSpec: ground, road surface and markings, light poles, obstacles, pedestrians, cameras.

Each builder adds its elements to the spec and returns the handles the world binds after compiling.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from sim.car import BIT_GROUND, BIT_OBSTACLE, CarElements, yaw_quat
from sim.geometry import arc_length, resample_count
from sim.lanemap import LaneMap
from sim.types import AgentKind, BoundaryType, LightPhase
from sim.world_spec import OBSTACLE_SIZE, CarSpec, ObstacleSpec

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


def add_environment(ms: mujoco.MjSpec, lm: LaneMap) -> list[tuple[mujoco.MjsGeom, ...]]:
    """Ground plane, sky, lights, road surface, markings, stop lines, crosswalks and traffic-light poles.

    Returns:
        Per traffic light (map order), its green, amber and red lamp geoms.
    """
    ms.visual.global_.offwidth, ms.visual.global_.offheight = 1280, 960
    ms.visual.headlight.ambient = [0.45, 0.45, 0.45]
    ms.visual.headlight.diffuse = [0.35, 0.35, 0.35]
    for name, kind, builtin, rgb1, rgb2 in (
        ("sky", mujoco.mjtTexture.mjTEXTURE_SKYBOX, mujoco.mjtBuiltin.mjBUILTIN_GRADIENT, [0.55, 0.7, 0.9], [0.9, 0.93, 0.97]),
        ("grass", mujoco.mjtTexture.mjTEXTURE_2D, mujoco.mjtBuiltin.mjBUILTIN_CHECKER, [0.36, 0.5, 0.3], [0.33, 0.47, 0.28]),
    ):
        ms.add_texture(name=name, type=kind, builtin=builtin, rgb1=rgb1, rgb2=rgb2, width=64, height=64)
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
    lamps = []
    for lt in lm.lights:
        x, y = lt.position
        n = f"light{lt.light_id}"
        for part, kind, size, z, rgba in (
            ("pole", mujoco.mjtGeom.mjGEOM_CYLINDER, [0.08, 2.0, 0], 2.0, [0.3, 0.3, 0.32, 1]),
            ("head", mujoco.mjtGeom.mjGEOM_BOX, [0.1, 0.1, 0.5], 4.3, [0.1, 0.1, 0.1, 1]),
        ):
            ms.worldbody.add_geom(name=f"{n}_{part}", type=kind, size=size, pos=[x, y, z], rgba=rgba, **_VISUAL)
        lamps.append(tuple(
            ms.worldbody.add_geom(
                name=f"{n}_lamp_{ph.name.lower()}",
                type=mujoco.mjtGeom.mjGEOM_SPHERE,
                size=[0.16, 0, 0],
                pos=[x, y, 3.98 + 0.32 * k],
                **_VISUAL,
            )
            for k, ph in enumerate((LightPhase.GREEN, LightPhase.AMBER, LightPhase.RED))
        ))
    return lamps


def _lamp_rgba(phase: LightPhase) -> np.ndarray:
    """(3, 4) rgba of the green, amber and red lamps: the active one lit, the others dim."""
    return np.array([[*(c if ph == phase else tuple(0.22 * v for v in c)), 1.0] for ph, c in _LAMP_RGB.items()])


LAMP_TABLE = {ph: _lamp_rgba(ph) for ph in LightPhase}  # light phase -> (3, 4) lamp rgba


def add_obstacles(ms: mujoco.MjSpec, obstacles: list[ObstacleSpec]) -> None:
    """Static obstacles (cones, barriers) as world bodies that cars collide with."""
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


def add_pedestrian(ms: mujoco.MjSpec, agent_id: int, x: float, y: float, yaw: float) -> mujoco.MjsBody:
    """A kinematic (mocap) pedestrian at (x, y) [m] facing `yaw` [rad]; returns its body."""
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
    return body


def _camera_quat(pitch: float) -> list[float]:
    """Quaternion of a camera looking along body +x, pitched down by `pitch` [rad], image up ~ +z."""
    c, s = math.cos(pitch), math.sin(pitch)
    mat = np.array([[0.0, s, -c], [-1.0, 0.0, 0.0], [0.0, c, s]])  # columns: camera x, y, z in the body frame
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, mat.ravel())
    return q.tolist()


def add_cameras(cars: list[tuple[CarSpec, CarElements]]) -> tuple[list[mujoco.MjsCamera], list[mujoco.MjsCamera]]:
    """An observer camera on every OBSERVER car, a chase camera behind every PLAYER (or the first car).

    Returns:
        (observer cameras, chase cameras), each in car order.
    """
    chase = [c for c, _ in cars if c.kind == AgentKind.PLAYER] or [c for c, _ in cars[:1]]
    mounted, behind = [], []
    for c, elements in cars:
        body = elements.body
        r = c.params.wheel_radius
        if c.kind == AgentKind.OBSERVER:
            mounted.append(body.add_camera(
                name=f"car{c.agent_id}_cam",
                pos=[1.6, 0.0, c.params.height - r + 0.1],
                quat=_camera_quat(0.08),
                fovy=60.0,
            ))
        if c in chase:
            behind.append(body.add_camera(
                name=f"car{c.agent_id}_chase", pos=[-7.0, 0.0, 2.6], quat=_camera_quat(0.2), fovy=60.0
            ))
    return mounted, behind
