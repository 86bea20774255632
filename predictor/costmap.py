"""The paper's four-layer cost map (static, moving obstacle, context, nonholonomic) on a local grid (Sec. V-A/B).

Each cost term is a named function of a residual: every term has the form f = alpha * r^2 with a
residual r that is written once here and evaluated both on numpy arrays (the rasters, the tests)
and on casadi expressions (the optimizer), so the map and the optimization cannot drift apart.

Distances follow the paper's bi-directional signed distance fields: positive inside the vehicle's
travelable lanes / outside obstacles, extended negative beyond a boundary or inside an obstacle so
that a point over the line is pushed back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import casadi as ca
import cv2
import numpy as np
from scipy.spatial.distance import cdist

from predictor.base import Tracks, stack_tracks
from sim.geometry import convex_polygon_sdf
from sim.lanemap import LaneMap, Reference
from sim.types import LightPhase

LAYERS = ("static", "moving", "context", "nonholonomic")
FIELDS = ("d_solid", "d_broken", "d_static")
_FAR = 100.0  # [m] distance stored where no hazard is within the window


# ----------------------------------------------------------------------------- parameters
@dataclass(frozen=True)
class CostParams:
    """Magnitudes (alpha) and thresholds (tau) of the cost terms; shared by the cost map and the optimizer."""

    alpha_solid: float = 20.0  # [1/m^2] lane geometry, solid boundaries (f_g)
    alpha_broken: float = 0.5  # [1/m^2] lane geometry, broken boundaries (f_g)
    alpha_static: float = 20.0  # [1/m^2] static obstacles (f_s)
    alpha_moving: float = 20.0  # [1/m^2] moving obstacles (f_d)
    alpha_red: float = 0.3  # [s^2/m^4] red light (f_r)
    alpha_kappa: float = 200.0  # [m^2] curvature above kappa_max (f_k)
    alpha_accel: float = 2.0  # [s^4/m^2] acceleration above a_max (f_a)
    tau_b: float = 1.2  # [m] boundary distance threshold
    tau_s: float = 1.6  # [m] static obstacle distance threshold
    tau_o: float = 10.0  # [m] moving obstacle threshold, along the other's heading
    moving_aspect: float = 3.5  # [-] longitudinal / lateral extent of the moving-obstacle ellipse
    follow_half_width: float = 1.8  # [m] lateral band in which a vehicle ahead is followed, not passed
    follow_gap: float = 1.0  # [m] least bumper gap kept behind a followed vehicle (beyond the headway)
    follow_headway_s: float = 0.5  # [s] least time headway kept behind a followed vehicle
    car_length: float = 4.5  # [m] rear axle to rear axle of two cars bumper to bumper (rear overhang + front)
    tau_r: float = 6.0  # [m] red-light threshold before the stop line
    tau_pass: float = 2.0  # [m] the red-light force decays to 0 this far past the line (continuity)
    stop_half_width: float = 2.5  # [m] lateral reach of a stop line's force around the lane centre
    kappa_max: float = 0.2  # [1/m] curvature limit
    a_max: float = 5.0  # [m/s^2] acceleration limit (norm)
    amber_is_red: bool = True  # AMBER stop lines repel too (a driver far from the line stops on amber)

    def __post_init__(self) -> None:
        for name in (
            "alpha_solid", "alpha_broken", "alpha_static", "alpha_moving", "alpha_red", "alpha_kappa",
            "alpha_accel",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"CostParams.{name} = {v!r}; expected a finite magnitude >= 0")
        for name in (
            "tau_b", "tau_s", "tau_o", "moving_aspect", "follow_half_width", "follow_gap", "follow_headway_s",
            "car_length", "tau_r", "tau_pass", "stop_half_width", "kappa_max", "a_max",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"CostParams.{name} = {v!r}; expected a finite value > 0")

    def repelling(self, phase: LightPhase) -> bool:
        """Whether a stop line whose light shows `phase` exerts the red-light force."""
        return phase == LightPhase.RED or (self.amber_is_red and phase == LightPhase.AMBER)


# ----------------------------------------------------------------------------- cost terms
def _relu(x):
    return ca.fmax(x, 0.0) if isinstance(x, (ca.MX, ca.SX)) else np.maximum(x, 0.0)


def _where(c, a, b):
    return ca.if_else(c, a, b) if isinstance(c, (ca.MX, ca.SX)) else np.where(c, a, b)


def r_barrier(d, tau: float):
    """Residual of the bi-SDF barrier: tau - d where d <= tau (both branches of the paper's f_g), else 0."""
    return _relu(tau - d)


def r_red(d_r, v_along, tau_r: float, tau_pass: float):
    """Residual of the red-light term: (tau_r - d_r) * (xdot . r_hat) for 0 < d_r <= tau_r.

    Extension: past the line (d_r <= 0) the magnitude decays linearly from tau_r to 0 over tau_pass,
    so the cost is continuous and the optimization can move a point back over the line.
    """
    mag = _where(d_r > 0, _relu(tau_r - d_r), tau_r * _relu(1.0 + d_r / tau_pass))
    return mag * v_along


def f_g(d_solid, d_broken, p: CostParams):
    """Lane geometry cost: alpha_g (tau_b - d_b)^2 below tau_b, large alpha for solid, small for broken."""
    return p.alpha_solid * r_barrier(d_solid, p.tau_b) ** 2 + p.alpha_broken * r_barrier(d_broken, p.tau_b) ** 2


def f_s(d_static, p: CostParams):
    """Static obstacle / construction cost, same extended form with d_s < 0 inside an obstacle."""
    return p.alpha_static * r_barrier(d_static, p.tau_s) ** 2


def f_d(d_o, p: CostParams):
    """Moving obstacle cost alpha_d (d_o - tau_o)^2 1[d_o < tau_o] of one other agent at one time step."""
    return p.alpha_moving * r_barrier(d_o, p.tau_o) ** 2


def f_r(d_r, v_along, p: CostParams):
    """Red light cost alpha_r (d_r - tau_r)^2 ||xdot . r_hat||^2 (velocity dependent)."""
    return p.alpha_red * r_red(d_r, v_along, p.tau_r, p.tau_pass) ** 2


def f_v(vel, v_des):
    """Speed-limit cost ||xdot - v_des||^2, v_des of magnitude min(v_max, v_trend) along the lane."""
    return np.sum((np.asarray(vel) - np.asarray(v_des)) ** 2, axis=-1)


def f_k(kappa, p: CostParams):
    """Curvature feasibility cost alpha_k (|kappa| - kappa_max)^2 above the limit."""
    return p.alpha_kappa * _relu(abs(kappa) - p.kappa_max) ** 2


def f_a(acc_norm, p: CostParams):
    """Acceleration feasibility cost alpha_a (||xddot|| - a_max)^2 above the limit."""
    return p.alpha_accel * _relu(acc_norm - p.a_max) ** 2


# ----------------------------------------------------------------------------- the record
@dataclass(frozen=True)
class Grid:
    """A local raster frame: cell (r, c) centre = origin + c * resolution * e_x + r * resolution_y * e_y.

    e_x points along `yaw` (the vehicle's heading), e_y to its left. Cells may be finer across the
    heading than along it (`resolution_y`), so the distance ridge along a lane centre stays sharp.
    """

    origin: tuple[float, float]  # [m] world position of the centre of cell (0, 0)
    yaw: float  # [rad] direction of the column axis
    resolution: float  # [m] cell size along e_x (columns)
    shape: tuple[int, int]  # (rows, cols)
    resolution_y: float | None = None  # [m] cell size along e_y (rows); None: square cells

    def __post_init__(self) -> None:
        for name in ("resolution", "resolution_y"):
            v = getattr(self, name)
            if v is not None and not (v > 0 and math.isfinite(v)):
                raise ValueError(f"Grid.{name} = {v!r}; expected a finite size > 0 [m]")
        if self.resolution_y is None:
            object.__setattr__(self, "resolution_y", float(self.resolution))
        if len(self.shape) != 2 or min(self.shape) < 2:
            raise ValueError(f"Grid.shape = {self.shape!r}; expected (rows, cols) both >= 2")

    @cached_property
    def _centres(self) -> np.ndarray:
        rows, cols = self.shape
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        cc, rr = np.meshgrid(np.arange(cols) * self.resolution, np.arange(rows) * self.resolution_y)
        out = np.stack([self.origin[0] + c * cc - s * rr, self.origin[1] + s * cc + c * rr], axis=-1)
        out.flags.writeable = False
        return out

    def cell_centers(self) -> np.ndarray:
        """(rows, cols, 2) [m] world positions of the cell centres (read-only, computed once)."""
        return self._centres

    def to_cells(self, points: np.ndarray) -> np.ndarray:
        """World points (..., 2) [m] to fractional (col, row) cell coordinates (..., 2)."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        d = np.asarray(points, dtype=float) - np.asarray(self.origin)
        return np.stack([(c * d[..., 0] + s * d[..., 1]) / self.resolution,
                         (-s * d[..., 0] + c * d[..., 1]) / self.resolution_y], axis=-1)


@dataclass(frozen=True)
class CostMap:
    """The four-layer cost map of one vehicle at one frame.

    What the optimizer reads is stored: the static layer's signed distance fields, the moving-obstacle
    points per step, the context layer's stop lines and desired velocities; the four display rasters
    (`layers`) are computed from them on first access, so a prediction that is not drawn skips them.

    Attributes:
        grid: the local raster frame (`frame` names it).
        fields: {"d_solid", "d_broken", "d_static"} -> (rows, cols) float32 signed distances [m] that the
            optimizer interpolates.
        obstacles: (M, N, 2) [m] other agents' predicted positions per time step (moving-obstacle term).
        obstacle_dirs: (M, N, 2) unit headings of those agents per step.
        obstacle_follow: (M,) 1.0 where the agent is ahead in the ego's lane (kept behind, not passed).
        stop_points: (S, 2) [m] centre of each repelling stop line on the reference lanes.
        stop_dirs: (S, 2) unit lane direction at the line (the force r_hat points against it).
        stop_ids: stop_id of each row of stop_points.
        v_des: (N, 2) [m/s] desired velocity per time step.
        pose: (3,) the vehicle's (x [m], y [m], yaw [rad]).
        params: the cost parameters the map was built with.
        frame: "local" (heading-aligned grid, world coordinates for every point parameter).
        stop_until: [s] per row of stop_points, the time from now after which that line no longer repels (its
            light turns GREEN, `Interpretation.stop_release`); () or inf: over the whole horizon.
    """

    grid: Grid
    fields: dict[str, np.ndarray]
    obstacles: np.ndarray
    obstacle_dirs: np.ndarray
    obstacle_follow: np.ndarray
    stop_points: np.ndarray
    stop_dirs: np.ndarray
    stop_ids: tuple[int, ...]
    v_des: np.ndarray
    pose: np.ndarray
    params: CostParams = field(default_factory=CostParams)
    frame: str = "local"
    stop_until: tuple[float, ...] = ()

    @property
    def origin(self) -> tuple[float, float]:
        """World position [m] of the centre of cell (0, 0)."""
        return self.grid.origin

    @property
    def resolution(self) -> float:
        """Cell size [m] along the heading (see `grid.resolution_y` across it)."""
        return self.grid.resolution

    @cached_property
    def layers(self) -> dict[str, np.ndarray]:
        """{"static", "moving", "context", "nonholonomic"} -> (rows, cols) float32 cost rasters (display).

        static: f_g + f_s; moving: f_d of the nearest predicted point of any agent at any step;
        context: f_r of a vehicle moving along the lane at the current desired speed; nonholonomic: f_k
        of the arc from the pose to each cell.
        """
        p = self.params
        speed = float(np.linalg.norm(self.v_des[0])) if len(self.v_des) else 0.0
        return {
            "static": static_cost_layer(self.fields, p),
            "moving": moving_cost_layer(self.grid, self.obstacles, p),
            "context": context_layer(self.grid, self.stop_points, self.stop_dirs, speed, p),
            "nonholonomic": nonholonomic_layer(self.grid, self.pose, p),
        }


# ----------------------------------------------------------------------------- static layer
@dataclass(frozen=True)
class StaticRaster:
    """Unsigned distances [m] to SOLID and BROKEN boundaries of a whole map, built once per map."""

    origin: tuple[float, float]  # [m] world centre of pixel (0, 0), x to the right, y with the row
    resolution: float  # [m]
    dist_solid: np.ndarray  # (H, W) float32 [m]
    dist_broken: np.ndarray  # (H, W) float32 [m]


_SHIFT = 4  # fractional bits of cv2 polygon coordinates


def build_static_raster(lanemap: LaneMap, resolution: float | None = None, margin: float = 30.0) -> StaticRaster:
    """Unsigned boundary distances of the whole map, from `LaneMap.static_sdf_raster` (pure; see `static_raster`).

    Args:
        lanemap: the road map.
        resolution: pixel size [m]; default 0.25 m, coarser for maps wider than 1 km.
        margin: [m] border around the map.
    """
    if resolution is None:
        extent = float(np.max(np.asarray(lanemap.bounds_max, float) - lanemap.bounds_min)) + 2 * margin
        resolution = max(0.25, extent / 4000.0)
    origin, res, d_solid, d_broken = lanemap.static_sdf_raster(resolution, margin)
    unsigned = [np.minimum(np.abs(d), _FAR).astype(np.float32) for d in (d_solid, d_broken)]
    return StaticRaster(origin=(float(origin[0]), float(origin[1])), resolution=float(res),
                        dist_solid=unsigned[0], dist_broken=unsigned[1])


def _per_map(lanemap: LaneMap, what: str, build):
    """`build(lanemap)`, computed once per map object and kept by the map (`LaneMap.derived`)."""
    return lanemap.derived(("costmap", what), build)


def static_raster(lanemap: LaneMap) -> StaticRaster:
    """The map's static raster, built on first use and cached for the lifetime of the map object."""
    return _per_map(lanemap, "raster", build_static_raster)


def _crop(src: np.ndarray, raster: StaticRaster, grid: Grid) -> np.ndarray:
    c, s = math.cos(grid.yaw), math.sin(grid.yaw)
    kx, ky = grid.resolution / raster.resolution, grid.resolution_y / raster.resolution
    m = np.array([
        [kx * c, -ky * s, (grid.origin[0] - raster.origin[0]) / raster.resolution],
        [kx * s, ky * c, (grid.origin[1] - raster.origin[1]) / raster.resolution],
    ])
    rows, cols = grid.shape
    return cv2.warpAffine(src, m, (cols, rows), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=_FAR)


def travel_lanes(lanemap: LaneMap, lane_ids: tuple[int, ...]) -> list[int]:
    """The lanes a vehicle on `lane_ids` may use: those lanes and their same-direction neighbours."""
    out, todo = [], list(lane_ids)
    while todo:
        lid = todo.pop()
        if lid in out:
            continue
        out.append(lid)
        ln = lanemap.lane(lid)
        todo += [n for n in (ln.left_neighbor, ln.right_neighbor) if n is not None]
    return out


def _polygon_index(lanemap: LaneMap) -> tuple[dict[int, np.ndarray], list[np.ndarray], np.ndarray]:
    """Lane id -> its polygon, the junction polygons, and their bounding boxes (J, 2, 2)."""
    polys = lanemap.lane_polygons
    junctions = polys[len(lanemap.lanes):]
    boxes = np.array([[j.min(axis=0), j.max(axis=0)] for j in junctions]).reshape(-1, 2, 2)
    return {ln.lane_id: polys[k] for k, ln in enumerate(lanemap.lanes)}, junctions, boxes


def travelable_mask(lanemap: LaneMap, grid: Grid, lane_ids: list[int]) -> np.ndarray:
    """(rows, cols) bool: cell centres inside the given lanes' polygons or a junction polygon."""
    mask = np.zeros(grid.shape, np.uint8)
    by_lane, junctions, boxes = _per_map(lanemap, "polygons", _polygon_index)
    corners = grid.cell_centers()[[0, 0, -1, -1], [0, -1, 0, -1]]
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    near = np.nonzero(np.all(boxes[:, 0] <= hi, axis=1) & np.all(boxes[:, 1] >= lo, axis=1))[0]
    polys = [by_lane[i] for i in lane_ids] + [junctions[k] for k in near]
    for poly in polys:  # one call each: cv2 fills the overlap of polygons given together even-odd
        cv2.fillPoly(mask, [np.round(grid.to_cells(poly) * (1 << _SHIFT)).astype(np.int32)], 1, cv2.LINE_8, _SHIFT)
    return mask.astype(bool)


def obstacle_sdf(points: np.ndarray, polygons: list[np.ndarray]) -> np.ndarray:
    """Signed distance [m] of points (..., 2) to convex polygons: > 0 outside, < 0 inside (extended); _FAR with none."""
    return convex_polygon_sdf(points, polygons, far=_FAR)


def static_layer(
    lanemap: LaneMap, grid: Grid, lane_ids: list[int], obstacles: list[np.ndarray], p: CostParams
) -> dict[str, np.ndarray]:
    """The static layer's signed distance fields of a window.

    The unsigned boundary distances are cropped from the per-map raster; the sign comes from the
    vehicle's travelable lanes, so crossing a solid line into the oncoming lane also counts as out.

    Returns:
        {"d_solid", "d_broken", "d_static"} -> (rows, cols) float32 [m].
    """
    raster = static_raster(lanemap)
    sign = np.where(travelable_mask(lanemap, grid, lane_ids), 1.0, -1.0).astype(np.float32)
    d_solid = sign * _crop(raster.dist_solid, raster, grid)
    d_broken = sign * _crop(raster.dist_broken, raster, grid)
    centres = grid.cell_centers()
    half = 0.5 * math.hypot(grid.resolution * grid.shape[1], grid.resolution_y * grid.shape[0])
    mid = centres[grid.shape[0] // 2, grid.shape[1] // 2]
    near = [o for o in obstacles if np.min(np.linalg.norm(np.asarray(o) - mid, axis=1)) < half + 2 * p.tau_s]
    d_static = (obstacle_sdf(centres, near) if near else np.full(grid.shape, _FAR)).astype(np.float32)
    return {"d_solid": d_solid, "d_broken": d_broken, "d_static": d_static}


def static_cost_layer(fields: dict[str, np.ndarray], p: CostParams) -> np.ndarray:
    """The static layer's cost raster f_g + f_s (rows, cols) float32 from its distance fields."""
    return (f_g(fields["d_solid"], fields["d_broken"], p) + f_s(fields["d_static"], p)).astype(np.float32)


# ----------------------------------------------------------------------------- moving layer
def moving_layer(
    pose: np.ndarray, guess: np.ndarray, others: dict[int, np.ndarray] | Tracks, max_agents: int, p: CostParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The moving-obstacle layer: the other agents' predicted positions per step, the nearest `max_agents` that matter.

    An agent matters when at some step it comes within tau_o + 5 m of the guess at that step (the
    term compares same-time positions, so farther agents cannot contribute), unless it follows the ego
    in its lane: a driver does not speed up or brake for the car behind (and the observer, our own
    car, would otherwise push the car it follows).

    Args:
        pose: (3,) ego (x [m], y [m], yaw [rad]).
        guess: (N, 2) [m] the ego's initial trajectory.
        others: {agent_id: (H, 2) [m]} predictions whose row k is at t + (k + 1) dt (aligned to ours), or their
            `stack_tracks(others, N, min_rows=1)` (one stack for all of a vehicle's modes).
        max_agents: padded count M.
        p: cost parameters.

    Returns:
        obstacles (K, N, 2), dirs (K, N, 2), follow (K,) with K <= M.
    """
    ego = np.asarray(pose[:2], dtype=float)
    n = len(guess)
    ehat = np.array([math.cos(pose[2]), math.sin(pose[2])])
    allt = (others if isinstance(others, Tracks) else stack_tracks(others, n, min_rows=1)).points
    if allt.shape[1] != n:
        raise ValueError(f"moving_layer: the stacked tracks have {allt.shape[1]} rows; expected {n} like the guess")
    obs = np.zeros((0, n, 2))
    if len(allt):
        closest = np.sqrt(np.min(np.sum((allt - guess) ** 2, axis=2), axis=1))
        rel0 = allt[:, 0] - ego
        lon0, lat0 = rel0 @ ehat, ehat[0] * rel0[:, 1] - ehat[1] * rel0[:, 0]
        moved = allt[:, -1] - allt[:, 0]
        behind = (lon0 < 0) & (np.abs(lat0) < p.follow_half_width) & (moved @ ehat >= 0)  # a follower: no cue
        keep = np.nonzero((closest < p.tau_o + 5.0) & ~behind)[0]
        obs = allt[keep[np.argsort(closest[keep], kind="stable")][:max_agents]]
    step = np.diff(np.concatenate([obs[:, :1] - (obs[:, -1:] - obs[:, :1]) / max(n - 1, 1), obs], axis=1), axis=1)
    nrm = np.linalg.norm(step, axis=2, keepdims=True)
    dirs = np.where(nrm > 1e-3, step / np.maximum(nrm, 1e-9), ehat)
    rel = obs[:, 0] - ego
    lon, lat = rel @ ehat, ehat[0] * rel[:, 1] - ehat[1] * rel[:, 0]
    follow = ((lon > 0) & (np.abs(lat) < p.follow_half_width) & (dirs[:, 0] @ ehat > 0.7)).astype(float)
    return obs, dirs, follow


def moving_cost_layer(grid: Grid, obstacles: np.ndarray, p: CostParams) -> np.ndarray:
    """Display raster of the moving layer: f_d of the (isotropic) distance to any agent's point at any step."""
    if len(obstacles) == 0:
        return np.zeros(grid.shape, np.float32)
    d2 = cdist(grid.cell_centers().reshape(-1, 2), obstacles.reshape(-1, 2), "sqeuclidean").min(axis=1)
    return f_d(np.sqrt(d2), p).reshape(grid.shape).astype(np.float32)


# ----------------------------------------------------------------------------- context layer
def red_stop_lines(
    lanemap: LaneMap, reference: Reference, light_phases, p: CostParams, position: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
    """Stop lines on the reference's lanes whose light repels (RED, and AMBER if `p.amber_is_red`).

    Lines already behind `position` (when given) are left out: the vehicle has crossed them.

    Returns:
        points (S, 2) [m] lane-centre point of each line, dirs (S, 2) unit lane direction there, stop ids.
    """
    pts, dirs, ids = [], [], []
    for lid in reference.lane_ids:
        for sl in lanemap.stop_lines_on(lid):
            if sl.light_id < 0 or sl.light_id >= len(light_phases):
                continue
            if not p.repelling(LightPhase(int(light_phases[sl.light_id]))):
                continue
            pts.append(lanemap.frenet_to_xy(lid, np.array([sl.s]), np.array([0.0]))[0])
            yaw = float(lanemap.lane_heading(lid, np.array([sl.s]))[0])
            u = np.array([math.cos(yaw), math.sin(yaw)])
            if position is not None and stop_line_distance(position, pts[-1], u, np.inf)[0] <= 0:
                pts.pop()
                continue
            dirs.append(u)
            ids.append(sl.stop_id)
    return np.array(pts).reshape(-1, 2), np.array(dirs).reshape(-1, 2), tuple(ids)


def stop_line_distance(points: np.ndarray, stop_point: np.ndarray, stop_dir: np.ndarray, half_width: float):
    """Signed distance d_r [m] of points (..., 2) before a stop line (> 0 before, < 0 past) and a lateral gate."""
    rel = np.asarray(points, dtype=float) - stop_point
    d = -(rel @ stop_dir)
    lat = stop_dir[0] * rel[..., 1] - stop_dir[1] * rel[..., 0]
    return d, np.abs(lat) < half_width


def context_layer(
    grid: Grid, stop_points: np.ndarray, stop_dirs: np.ndarray, speed: float, p: CostParams
) -> np.ndarray:
    """Red-light cost raster at a vehicle moving along the lane at `speed` [m/s] (max over lines)."""
    centres = grid.cell_centers()
    out = np.zeros(grid.shape)
    for sp, sd in zip(stop_points, stop_dirs):
        d, gate = stop_line_distance(centres, sp, sd, p.stop_half_width)
        out = np.maximum(out, np.where(gate, f_r(d, speed, p), 0.0))
    return out.astype(np.float32)


# ----------------------------------------------------------------------------- nonholonomic layer
def nonholonomic_layer(grid: Grid, pose: np.ndarray, p: CostParams) -> np.ndarray:
    """Curvature cost f_k of the circular arc from the current pose (tangent to its heading) to each cell."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    rel = grid.cell_centers() - np.asarray(pose[:2])
    x, y = c * rel[..., 0] + s * rel[..., 1], -s * rel[..., 0] + c * rel[..., 1]
    kappa = 2.0 * y / np.maximum(x * x + y * y, 1e-6)
    return f_k(kappa, p).astype(np.float32)


# ----------------------------------------------------------------------------- assembly
def window_for(pose: np.ndarray, guess: np.ndarray, shape: tuple[int, int], resolution: float | None,
               margin: float = 6.0, min_resolution: float = 0.25) -> Grid:
    """A heading-aligned grid covering the pose and the guess with `margin` [m].

    With `resolution` None each axis gets the finest cells that cover the guess (at least
    `min_resolution`); otherwise square cells of that size.
    """
    yaw = float(pose[2])
    c, s = math.cos(yaw), math.sin(yaw)
    pts = np.concatenate([np.asarray(pose[None, :2], dtype=float), guess])
    rel = pts - pose[:2]
    loc = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]], axis=1)
    lo, hi = loc.min(axis=0) - margin, loc.max(axis=0) + margin
    rows, cols = shape
    if resolution is None:
        res = np.maximum(min_resolution, (hi - lo) / (np.array([cols, rows]) - 1))
    else:
        res = np.array([resolution, resolution], dtype=float)
    mid = 0.5 * (lo + hi)
    o_loc = mid - 0.5 * res * (np.array([cols, rows]) - 1)
    origin = (float(pose[0] + c * o_loc[0] - s * o_loc[1]), float(pose[1] + s * o_loc[0] + c * o_loc[1]))
    return Grid(origin=origin, yaw=yaw, resolution=float(res[0]), shape=(int(rows), int(cols)),
                resolution_y=float(res[1]))


def build_costmap(
    lanemap: LaneMap,
    pose: np.ndarray,
    guess: np.ndarray,
    reference: Reference,
    v_des: np.ndarray,
    light_phases=(),
    obstacles=(),
    others: dict[int, np.ndarray] | Tracks | None = None,
    params: CostParams | None = None,
    shape: tuple[int, int] = (40, 40),
    resolution: float | None = None,
    max_agents: int = 6,
    stop_ids: tuple[int, ...] | None = None,
    stop_release: dict[int, float] | None = None,
) -> CostMap:
    """Build the four layers for one vehicle.

    Args:
        lanemap: the road map.
        pose: (3,) current (x [m], y [m], yaw [rad]).
        guess: (N, 2) [m] the interpreter's initial trajectory (sets the window).
        reference: the chosen policy's reference line (travelable lanes, stop lines).
        v_des: (N, 2) [m/s] desired velocities.
        light_phases: LightPhase per light id.
        obstacles: static obstacle polygons, each (K, 2) [m] world, convex.
        others: {agent_id: (H, 2)} other agents' previous-round predictions aligned to t + (k+1) dt (or their
            `stack_tracks`, see `moving_layer`).
        params: cost parameters.
        shape: (rows, cols) of the window.
        resolution: cell size [m], or None to cover the guess.
        max_agents: the most other agents kept (the nearest).
        stop_ids: only these repelling stop lines enter the context layer (the ones the interpreter predicts
            a stop at; a car predicted to go through is not pushed back), or None for all of them.
        stop_release: {stop_id: [s]} when a line stops repelling (its light turns GREEN); missing: never.
    """
    p = params or CostParams()
    pose = np.asarray(pose, dtype=float)
    guess = np.asarray(guess, dtype=float)
    grid = window_for(pose, guess, shape, resolution)
    lanes = travel_lanes(lanemap, reference.lane_ids)
    fields = static_layer(lanemap, grid, lanes, [np.asarray(o) for o in obstacles], p)
    obs, dirs, follow = moving_layer(pose, guess, others or {}, max_agents, p)
    sp, sd, ids = red_stop_lines(lanemap, reference, light_phases, p, pose[:2])
    if stop_ids is not None:
        keep = [k for k, i in enumerate(ids) if i in stop_ids]
        sp, sd, ids = sp[keep].reshape(-1, 2), sd[keep].reshape(-1, 2), tuple(ids[k] for k in keep)
    return CostMap(grid=grid, fields=fields, obstacles=obs, obstacle_dirs=dirs, obstacle_follow=follow,
                   stop_points=sp, stop_dirs=sd, stop_ids=ids, v_des=np.asarray(v_des, dtype=float),
                   pose=pose[:3].copy(), params=p,
                   stop_until=tuple(float((stop_release or {}).get(i, math.inf)) for i in ids))


def render_layers(costmap: CostMap) -> dict[str, np.ndarray]:
    """Every layer as a (rows, cols, 3) uint8 colour image, north of the grid (its +y) up, each scaled to its max."""
    out = {}
    for name, layer in {**costmap.layers, **costmap.fields}.items():
        a = np.asarray(layer, dtype=float)
        if name.startswith("d_"):
            a = np.clip(a, -5.0, 5.0) + 5.0
        top = float(a.max())
        img = np.zeros(a.shape, np.uint8) if top <= 0 else np.round(255.0 * np.sqrt(a / top)).astype(np.uint8)
        out[name] = cv2.applyColorMap(np.ascontiguousarray(img[::-1]), cv2.COLORMAP_INFERNO)[..., ::-1].copy()
    return out
