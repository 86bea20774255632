"""The lane map: lanes as polylines with typed boundaries, lane graph, stop lines, lights, and vectorised queries.

One abstraction holds both the procedural towns (`sim.town`) and CommonRoad lanelet maps
(`sim.commonroad`): a lane is a centre polyline with a left and a right boundary polyline, each
boundary typed SOLID / BROKEN / NONE, successors that each realise a policy (forward, turn left,
turn right), and same-direction left/right neighbours (lane changes).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass, field
from typing import TypeVar

import numpy as np

from sim.geometry import PolygonSet, SegmentIndex, arc_length, drop_duplicates, resample
from sim.types import BoundaryType, LightPhase, Policy

_LANE_CHANGE_MIN_M = 20.0  # [m] shortest lane-change reference
LANE_CHANGE_S = 3.5  # [s] typical lane-change duration
_TURN_SEARCH_M = 80.0  # [m] how far ahead a turn/lane option is looked for
_LOCATE_CELL_M = 6.0  # [m] grid cell of `locate_many` (>= its max_offset)
_QUERY_BATCH = 256  # points per vectorised nearest-segment query (bounds memory, keeps candidates local)
T = TypeVar("T")


def _as_polyline(name: str, pts: np.ndarray) -> np.ndarray:
    arr = np.asarray(pts, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name}: expected an (K, 2) array of points [m], got shape {arr.shape}")
    if len(arr) < 2:
        raise ValueError(f"{name}: a polyline needs at least 2 points, got {len(arr)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: polyline has non-finite coordinates")
    return arr


@dataclass(frozen=True)
class Lane:
    """One lane (or CommonRoad lanelet).

    Attributes:
        lane_id: unique id.
        centerline: (K, 2) [m] world frame, in the direction of travel.
        left: (K_l, 2) [m] left boundary polyline (same direction).
        right: (K_r, 2) [m] right boundary polyline (same direction).
        left_type, right_type: boundary markings.
        speed_limit: [m/s].
        successors: ids of lanes that continue this one.
        successor_policies: policy each successor realises (FORWARD, TURN_LEFT or TURN_RIGHT).
        left_neighbor, right_neighbor: same-direction adjacent lane ids or None.
        road_id: id of the road (or -1), connectors: the intersection id in `intersection_id`.
        intersection_id: id of the intersection this connector lane crosses, or -1.
    """

    lane_id: int
    centerline: np.ndarray
    left: np.ndarray
    right: np.ndarray
    left_type: BoundaryType = BoundaryType.SOLID
    right_type: BoundaryType = BoundaryType.SOLID
    speed_limit: float = 13.9  # [m/s]
    successors: tuple[int, ...] = ()
    successor_policies: tuple[Policy, ...] = ()
    left_neighbor: int | None = None
    right_neighbor: int | None = None
    road_id: int = -1
    intersection_id: int = -1

    def __post_init__(self) -> None:
        object.__setattr__(self, "centerline", drop_duplicates(_as_polyline(f"lane {self.lane_id} centerline", self.centerline)))
        object.__setattr__(self, "left", _as_polyline(f"lane {self.lane_id} left bound", self.left))
        object.__setattr__(self, "right", _as_polyline(f"lane {self.lane_id} right bound", self.right))
        if len(self.centerline) < 2:
            raise ValueError(f"lane {self.lane_id} centerline: has zero length")
        if not (self.speed_limit > 0):
            raise ValueError(f"lane {self.lane_id} speed_limit = {self.speed_limit!r}; expected > 0 [m/s]")
        if len(self.successors) != len(self.successor_policies):
            raise ValueError(
                f"lane {self.lane_id}: successors {self.successors} and successor_policies "
                f"{self.successor_policies} differ in length"
            )

    @property
    def length(self) -> float:
        """Centre-line length [m]."""
        return float(arc_length(self.centerline)[-1])

    @property
    def width(self) -> float:
        """Mean lane width [m] from the boundaries."""
        a = resample(self.left, max(self.length / 10, 0.5))
        b = resample(self.right, max(self.length / 10, 0.5))
        n = min(len(a), len(b))
        return float(np.mean(np.linalg.norm(a[:n] - b[:n], axis=1)))


@dataclass(frozen=True)
class TrafficLight:
    """A signal head; its phase is a pure function of the step count.

    The cycle is green -> amber -> red, `offset_s` shifts it per approach.
    """

    light_id: int
    position: tuple[float, float]  # [m] world, where the pole stands
    green_s: float = 12.0  # [s]
    amber_s: float = 3.0  # [s]
    red_s: float = 15.0  # [s]
    offset_s: float = 0.0  # [s]

    def __post_init__(self) -> None:
        for name in ("green_s", "amber_s", "red_s"):
            v = getattr(self, name)
            if not (v >= 0) or not math.isfinite(v):
                raise ValueError(f"light {self.light_id} {name} = {v!r}; expected a finite duration >= 0 [s]")
        if self.cycle_s <= 0:
            raise ValueError(f"light {self.light_id}: cycle length is 0; expected green_s + amber_s + red_s > 0")

    @property
    def cycle_s(self) -> float:
        """Cycle length [s]."""
        return self.green_s + self.amber_s + self.red_s

    def phase(self, step: int, dt: float = 0.1) -> LightPhase:
        """Phase at integer frame `step` with frame period `dt` [s]."""
        t = (step * dt + self.offset_s) % self.cycle_s
        t = round(t, 9)
        if t < self.green_s:
            return LightPhase.GREEN
        if t < self.green_s + self.amber_s:
            return LightPhase.AMBER
        return LightPhase.RED


@dataclass(frozen=True)
class StopLine:
    """Stop line across `lane_id` at arc length `s` [m], segment p0-p1, controlled by `light_id` (-1: none)."""

    stop_id: int
    lane_id: int
    s: float  # [m] along the lane
    p0: tuple[float, float]  # [m]
    p1: tuple[float, float]  # [m]
    light_id: int = -1


@dataclass(frozen=True)
class Crosswalk:
    """A pedestrian crossing: a centre segment p0-p1 [m] and a width [m]."""

    crosswalk_id: int
    p0: tuple[float, float]
    p1: tuple[float, float]
    width: float = 3.0  # [m]


@dataclass(frozen=True)
class Reference:
    """A reference line of a policy: (M, 2) polyline [m] starting at the projection of the pose, lanes it follows."""

    policy: Policy
    points: np.ndarray
    lane_ids: tuple[int, ...]
    speed_limit: float  # [m/s] lowest limit along it


@dataclass
class LaneMap:
    """The road network plus vectorised queries. Construct with lanes; geometry indexes are built once.

    Data derived from the map's geometry (rasters, indexes, polygon tables) is owned by the map object:
    `derived(key, build)` computes `build(lanemap)` once per map and key and keeps it as long as the map
    lives (a copy such as `with_lights` starts empty). Modules that derive per-map data use it instead of
    module-level caches keyed by `id()`. Treat the map as immutable after construction.
    """

    lanes: Sequence[Lane]
    stop_lines: Sequence[StopLine] = ()
    lights: Sequence[TrafficLight] = ()
    crosswalks: Sequence[Crosswalk] = ()
    junctions: Sequence[np.ndarray] = ()  # extra drivable polygons (K, 2) [m], e.g. intersection boxes
    name: str = ""
    curbs: Sequence[np.ndarray] = ()  # extra SOLID edges (K, 2) [m] bounding no lane, e.g. intersection corners
    _by_id: dict[int, Lane] = field(init=False, repr=False)
    _derived: dict = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.lanes = tuple(self.lanes)
        self.stop_lines = tuple(self.stop_lines)
        self.lights = tuple(self.lights)
        self.crosswalks = tuple(self.crosswalks)
        self.junctions = tuple(_as_polyline(f"junction {i}", j) for i, j in enumerate(self.junctions))
        self.curbs = tuple(_as_polyline(f"curb {i}", c) for i, c in enumerate(self.curbs))
        if not self.lanes:
            raise ValueError("LaneMap.lanes is empty; expected at least one lane")
        self._by_id = {}
        for ln in self.lanes:
            if ln.lane_id in self._by_id:
                raise ValueError(f"LaneMap: duplicate lane_id {ln.lane_id}")
            self._by_id[ln.lane_id] = ln
        for ln in self.lanes:
            for ref, what in [(s, "successor") for s in ln.successors] + [
                (ln.left_neighbor, "left_neighbor"),
                (ln.right_neighbor, "right_neighbor"),
            ]:
                if ref is not None and ref not in self._by_id:
                    raise ValueError(f"lane {ln.lane_id} {what} = {ref}; no lane has that id")
        light_ids = {lt.light_id for lt in self.lights}
        for sl in self.stop_lines:
            if sl.lane_id not in self._by_id:
                raise ValueError(f"stop line {sl.stop_id} lane_id = {sl.lane_id}; no lane has that id")
            if sl.light_id != -1 and sl.light_id not in light_ids:
                raise ValueError(f"stop line {sl.stop_id} light_id = {sl.light_id}; no light has that id")
        # Centre-line and boundary segments of all lanes, indexed for nearest queries.
        self._centre = SegmentIndex([ln.centerline for ln in self.lanes])
        self._seg_lane = np.concatenate([np.full(len(ln.centerline) - 1, ln.lane_id) for ln in self.lanes])
        self._seg_s0 = np.concatenate([arc_length(ln.centerline)[:-1] for ln in self.lanes])
        self._arc = {ln.lane_id: arc_length(ln.centerline) for ln in self.lanes}
        self._bounds = {bt: SegmentIndex(self.boundary_polylines(bt)) for bt in (BoundaryType.SOLID, BoundaryType.BROKEN)}
        # Policy a lane realises when entered from its predecessor (turn connectors), for turns in progress.
        self._entry_policy: dict[int, Policy] = {}
        for ln in self.lanes:
            for sid, pol in zip(ln.successors, ln.successor_policies):
                if pol in (Policy.TURN_LEFT, Policy.TURN_RIGHT):
                    self._entry_policy[sid] = pol
        self._derived = {}
        self._polygons = [np.concatenate([ln.left, ln.right[::-1]]) for ln in self.lanes] + list(self.junctions)
        self._polygon_set = PolygonSet(self._polygons)
        allpts = np.concatenate([np.concatenate([ln.left, ln.right]) for ln in self.lanes])
        self.bounds_min = allpts.min(axis=0)
        self.bounds_max = allpts.max(axis=0)

    # ------------------------------------------------------------------ lookup
    def lane(self, lane_id: int) -> Lane:
        """Lane by id; KeyError names the id."""
        try:
            return self._by_id[lane_id]
        except KeyError:
            raise KeyError(f"lane_id {lane_id} not in map {self.name!r}") from None

    def light(self, light_id: int) -> TrafficLight:
        """Traffic light by id."""
        for lt in self.lights:
            if lt.light_id == light_id:
                return lt
        raise KeyError(f"light_id {light_id} not in map {self.name!r}")

    def predecessors(self, lane_id: int) -> list[int]:
        """Lanes whose successors include `lane_id`."""
        return [ln.lane_id for ln in self.lanes if lane_id in ln.successors]

    def lane_options(self, lane_id: int) -> list[tuple[int, Policy]]:
        """Lanes reachable from `lane_id` with the policy each realises (successors and lane changes)."""
        ln = self.lane(lane_id)
        out = list(zip(ln.successors, ln.successor_policies))
        if ln.left_neighbor is not None and ln.left_type == BoundaryType.BROKEN:
            out.append((ln.left_neighbor, Policy.LANE_CHANGE_LEFT))
        if ln.right_neighbor is not None and ln.right_type == BoundaryType.BROKEN:
            out.append((ln.right_neighbor, Policy.LANE_CHANGE_RIGHT))
        return out

    def stop_lines_on(self, lane_id: int) -> list[StopLine]:
        """Stop lines across `lane_id`."""
        return [sl for sl in self.stop_lines if sl.lane_id == lane_id]

    # ------------------------------------------------------------- projection
    def project(
        self, points: np.ndarray, headings: np.ndarray | None = None, lane_id: int | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest lane and Frenet coordinates of many points.

        Args:
            points: (N, 2) [m] world frame.
            headings: optional (N,) [rad]; lanes pointing against the heading (> 90 deg) are avoided.
            lane_id: restrict to this lane.

        Returns:
            lane_ids (N,) int, s (N,) [m] arc length along the lane, d (N,) [m] lateral offset, left positive.
        """
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        if pts.shape[-1] != 2 or not np.all(np.isfinite(pts)):
            raise ValueError(f"project: points must be a finite (N, 2) array [m], got shape {pts.shape}")
        hd = None if headings is None else np.broadcast_to(np.asarray(headings, dtype=float), (len(pts),))
        mask = None if lane_id is None else (self._seg_lane == lane_id)
        if mask is not None and not mask.any():
            raise KeyError(f"lane_id {lane_id} not in map {self.name!r}")
        out_l, out_s, out_d = [], [], []
        for i in range(0, len(pts), _QUERY_BATCH):
            j, t, d, _ = self._centre.nearest(pts[i : i + _QUERY_BATCH], None if hd is None else hd[i : i + _QUERY_BATCH], mask)
            out_l.append(self._seg_lane[j])
            out_s.append(self._seg_s0[j] + t)
            out_d.append(d)
        return np.concatenate(out_l), np.concatenate(out_s), np.concatenate(out_d)

    def frenet_to_xy(self, lane_id: int, s: np.ndarray, d: np.ndarray) -> np.ndarray:
        """World points (N, 2) [m] at arc length s and lateral offset d (left positive) on `lane_id`."""
        c = self.lane(lane_id).centerline
        cs = self._arc[lane_id]
        s = np.atleast_1d(np.asarray(s, dtype=float))
        d = np.broadcast_to(np.asarray(d, dtype=float), s.shape)
        k = np.clip(np.searchsorted(cs, s, side="right") - 1, 0, len(c) - 2)
        seg = c[k + 1] - c[k]
        u = seg / np.linalg.norm(seg, axis=1, keepdims=True)
        base = c[k] + (s - cs[k])[:, None] * u
        nrm = np.stack([-u[:, 1], u[:, 0]], axis=1)
        return base + d[:, None] * nrm

    def lane_heading(self, lane_id: int, s: np.ndarray) -> np.ndarray:
        """Lane direction [rad] at arc lengths s (N,)."""
        c = self.lane(lane_id).centerline
        cs = self._arc[lane_id]
        k = np.clip(np.searchsorted(cs, np.atleast_1d(s), side="right") - 1, 0, len(c) - 2)
        seg = c[k + 1] - c[k]
        return np.arctan2(seg[:, 1], seg[:, 0])

    def derived(self, key: Hashable, build: Callable[[LaneMap], T]) -> T:
        """`build(self)`, computed on the first call with `key` and kept for the life of this map object.

        Keys are namespaced by the caller, e.g. ``("costmap.raster", resolution)``.
        """
        try:
            return self._derived[key]
        except KeyError:
            value = self._derived[key] = build(self)
            return value

    def locate(self, x: float, y: float, yaw: float, max_offset: float = 4.0) -> int:
        """Lane id of a vehicle pose, preferring lanes along its heading; -1 when farther than `max_offset` [m]."""
        lid, s, d = self.project(np.array([[x, y]]), np.array([yaw]))
        if abs(d[0]) > max_offset:
            return -1
        return int(lid[0])

    def locate_many(self, x: np.ndarray, y: np.ndarray, yaw: np.ndarray, max_offset: float = 4.0) -> list[int]:
        """`locate` of many poses (N,) at once, with the same answers; fast for poses scattered over the map.

        Each pose is scored against the centre-line segments of its 3 x 3 cells of a 6 m grid; a best score
        within 6 m is the global best, any other pose (or `max_offset` > 6 m) falls back to `locate`.
        """
        x, y, yaw = (np.asarray(v, dtype=float).reshape(-1) for v in (x, y, yaw))
        if max_offset > _LOCATE_CELL_M:
            return [self.locate(float(a), float(b), float(h), max_offset) for a, b, h in zip(x, y, yaw)]
        seg, dist, best, closest = self._centre.local_nearest(x, y, yaw, _LOCATE_CELL_M)
        lane = np.where(dist <= max_offset, self._seg_lane[seg], -1)
        res = np.where(best <= _LOCATE_CELL_M, lane, np.where(closest > max_offset, -1, -2))
        res = np.where(seg < 0, -2, res)  # no candidate at all: ask the full search
        return [
            v if v != -2 else self.locate(float(x[i]), float(y[i]), float(yaw[i]), max_offset)
            for i, v in enumerate(res.tolist())
        ]

    # ------------------------------------------------------------- boundaries
    def inside_drivable(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: the point lies inside (or on the edge of) some lane or junction polygon."""
        return self._polygon_set.contains_any(points)

    def _dist_to(self, pts: np.ndarray, bt: BoundaryType) -> np.ndarray:
        index = self._bounds[bt]
        return np.concatenate(
            [index.min_distance(pts[i : i + _QUERY_BATCH]) for i in range(0, len(pts), _QUERY_BATCH)]
        ) if len(pts) else np.zeros(0)

    def boundary_sdf(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The paper's bi-directional signed distances of many points.

        Returns:
            d_solid (N,) [m]: distance to the nearest SOLID boundary, positive inside the lane area,
            negative outside (extended so a point outside is pushed back in).
            d_broken (N,) [m]: the same for BROKEN boundaries (inf where the map has none).
        """
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        sign = np.where(self.inside_drivable(pts), 1.0, -1.0)
        return sign * self._dist_to(pts, BoundaryType.SOLID), sign * self._dist_to(pts, BoundaryType.BROKEN)

    def boundary_polylines(self, bt: BoundaryType) -> list[np.ndarray]:
        """All boundary polylines of a type (for rasters and drawing); SOLID includes the curbs."""
        out = []
        for ln in self.lanes:
            for poly, t in ((ln.left, ln.left_type), (ln.right, ln.right_type)):
                if t == bt:
                    out.append(poly)
        if bt == BoundaryType.SOLID:
            out += list(self.curbs)
        return out

    def with_lights(self, lights: Sequence[TrafficLight]) -> LaneMap:
        """A copy of this map with other traffic lights (same ids expected), every other field kept."""
        return dataclasses.replace(self, lights=tuple(lights))

    @property
    def lane_polygons(self) -> list[np.ndarray]:
        """Closed polygons (left bound, then right bound reversed) of every lane, then the junction polygons."""
        return list(self._polygons)

    def drivable_raster(self, origin: tuple[float, float], shape: tuple[int, int], resolution: float) -> np.ndarray:
        """Drivable-area mask of a local axis-aligned window.

        Args:
            origin: world (x, y) [m] of the centre of cell (0, 0).
            shape: (rows, cols); row index grows with y, column index with x.
            resolution: cell size [m].

        Returns:
            (rows, cols) bool, filled with cv2 from the lane and junction polygons that reach the window
            (cells whose centre is within about half a cell of a polygon edge may differ from
            `inside_drivable`).
        """
        import cv2

        rows, cols = (int(v) for v in shape)
        if rows <= 0 or cols <= 0 or not resolution > 0:
            raise ValueError(f"drivable_raster: shape = {shape!r}, resolution = {resolution!r}; expected positive values")
        lo = np.asarray(origin, float)
        hi = lo + resolution * np.array([cols - 1, rows - 1])
        img = np.zeros((rows, cols), np.uint8)
        for k in self._polygon_set.overlapping(lo, hi, resolution):  # one call each: cv2 fills overlapping polygons of one call even-odd
            px = np.round((self._polygons[k] - lo) / resolution * 16).astype(np.int32)
            cv2.fillPoly(img, [px], 1, cv2.LINE_8, 4)
        return img.astype(bool)

    def static_sdf_raster(
        self, resolution: float = 0.25, margin: float = 20.0
    ) -> tuple[tuple[float, float], float, np.ndarray, np.ndarray]:
        """The whole map's bi-directional SDF rasters, built once per (resolution, margin) and cached.

        Boundaries are drawn with cv2 (1-pixel polylines), `cv2.distanceTransform` (exact L2) gives the
        unsigned distance, and the sign comes from the filled lane and junction polygons, as in
        `boundary_sdf`. Agrees with `boundary_sdf` at cell centres to within about one cell.

        Grid convention: ``grid[row, col]`` is the cell whose centre is at world
        ``(origin[0] + col * resolution, origin[1] + row * resolution)``: row = y, col = x, and origin is the
        world position [m] of the centre of cell (0, 0). The grid covers the map's bounds plus `margin`.

        Args:
            resolution: cell size [m], > 0.
            margin: [m] border around the map's bounds, >= 0.

        Returns:
            (origin (x, y) [m], resolution [m], d_solid (rows, cols) float32 [m], d_broken (rows, cols) float32
            [m]); d_broken is +-inf where the map has no broken boundary. The arrays are read-only.
        """
        if not (resolution > 0 and math.isfinite(resolution)):
            raise ValueError(f"static_sdf_raster: resolution = {resolution!r}; expected a finite cell size > 0 [m]")
        if not (margin >= 0 and math.isfinite(margin)):
            raise ValueError(f"static_sdf_raster: margin = {margin!r}; expected a finite border >= 0 [m]")
        return self.derived(("lanemap.static_sdf", float(resolution), float(margin)),
                            lambda lm: lm._build_sdf_raster(float(resolution), float(margin)))

    def _build_sdf_raster(self, resolution: float, margin: float) -> tuple:
        import cv2

        lo = np.asarray(self.bounds_min, float) - margin
        cols, rows = (np.ceil((np.asarray(self.bounds_max, float) + margin - lo) / resolution).astype(int) + 1).tolist()
        if rows * cols > 64_000_000:
            raise ValueError(f"static_sdf_raster: resolution = {resolution!r} gives {rows}x{cols} cells; expected a coarser grid")
        shift = 4  # fractional bits of cv2 coordinates

        def px(poly: np.ndarray) -> np.ndarray:
            return np.round((poly - lo) / resolution * (1 << shift)).astype(np.int32)

        inside = np.zeros((rows, cols), np.uint8)
        for poly in self._polygons:  # one call each: cv2 fills overlapping polygons of one call even-odd
            cv2.fillPoly(inside, [px(poly)], 1, cv2.LINE_8, shift)
        sign = np.where(inside > 0, np.float32(1.0), np.float32(-1.0))
        grids = []
        for bt in (BoundaryType.SOLID, BoundaryType.BROKEN):
            polys = [px(p) for p in self.boundary_polylines(bt)]
            if not polys:
                grids.append(sign * np.float32(np.inf))
                continue
            img = np.full((rows, cols), 255, np.uint8)
            cv2.polylines(img, polys, False, 0, 1, cv2.LINE_8, shift)
            dist = cv2.distanceTransform(img, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
            grids.append(sign * dist * np.float32(resolution))
        for g in grids:
            g.setflags(write=False)
        return (float(lo[0]), float(lo[1])), float(resolution), grids[0], grids[1]

    # ------------------------------------------------------------- references
    def _follow(self, lane_id: int, s0: float, length: float, choose) -> tuple[np.ndarray, list[int]]:
        """Walk the lane graph from (lane_id, s0) for `length` m; `choose(lane)` picks the next lane id or None."""
        pts, ids = [], [lane_id]
        ln = self.lane(lane_id)
        c = ln.centerline
        cs = arc_length(c)
        start = self.frenet_to_xy(lane_id, np.array([min(s0, cs[-1])]), np.array([0.0]))[0]
        pts.append(start[None])
        pts.append(c[cs > s0])
        remaining = length - (cs[-1] - s0)
        while remaining > 0:
            nxt = choose(ln)
            if nxt is None:
                break
            ln = self.lane(nxt)
            ids.append(nxt)
            pts.append(ln.centerline[1:])
            remaining -= ln.length
        poly = drop_duplicates(np.concatenate(pts))
        if len(poly) < 2:
            poly = np.stack([start, start + 0.1 * (c[-1] - c[-2]) / np.linalg.norm(c[-1] - c[-2])])
        s = arc_length(poly)
        if s[-1] > length:
            keep = s <= length
            end = np.array([np.interp(length, s, poly[:, 0]), np.interp(length, s, poly[:, 1])])
            poly = np.concatenate([poly[keep], end[None]])
        return drop_duplicates(poly), ids

    def _turn_path(self, lane_id: int, policy: Policy, search_m: float, s0: float = 0.0) -> list[int] | None:
        """Lane ids from `lane_id` to the first successor realising `policy` that starts within `search_m` m of s0.

        A lane entered by that turn (a turn connector in progress) realises it itself: returns [lane_id].
        Turns are searched along FORWARD successors, never past a straight intersection connector.
        """
        if self._entry_policy.get(lane_id) == policy:
            return [lane_id]
        path = [lane_id]
        ln = self.lane(lane_id)
        to_end = ln.length - s0
        while to_end <= search_m:
            for sid, pol in zip(ln.successors, ln.successor_policies):
                if pol == policy:
                    return path + [sid]
            fwd = [sid for sid, pol in zip(ln.successors, ln.successor_policies) if pol == Policy.FORWARD]
            if not fwd:
                return None
            ln = self.lane(fwd[0])
            path.append(ln.lane_id)
            if ln.intersection_id != -1:  # a straight connector: turns are only offered before it
                return None
            to_end += ln.length
        return None

    def reference_line(
        self, x: float, y: float, yaw: float, policy: Policy, length: float, step: float = 0.5,
        speed: float = 0.0,
    ) -> Reference | None:
        """Reference polyline of `policy` from a pose, resampled every `step` m, or None when infeasible.

        FORWARD and YIELD follow the current lane and its straight successors; TURN_LEFT / TURN_RIGHT
        follow the lane to the next successor with that policy whose start lies within 80 m ahead of the
        pose, then its exit lane (a turn connector in progress continues itself); lane changes blend into
        the neighbour lane over max(20 m, length / 3, LANE_CHANGE_S * speed) (`speed` [m/s]: a lane change
        takes about LANE_CHANGE_S seconds, so a fast one is long).
        """
        lid, s, d = self.project(np.array([[x, y]]), np.array([yaw]))
        lane_id, s0 = int(lid[0]), float(s[0])
        ln = self.lane(lane_id)

        def forward(lane: Lane):
            for sid, pol in zip(lane.successors, lane.successor_policies):
                if pol == Policy.FORWARD:
                    return sid
            return lane.successors[0] if lane.successors else None

        if policy in (Policy.FORWARD, Policy.YIELD):
            poly, ids = self._follow(lane_id, s0, length, forward)
        elif policy in (Policy.TURN_LEFT, Policy.TURN_RIGHT):
            path = self._turn_path(lane_id, policy, _TURN_SEARCH_M, s0)
            if path is None:
                return None
            queue = list(path[1:])

            def along(lane: Lane):
                return queue.pop(0) if queue else forward(lane)

            poly, ids = self._follow(lane_id, s0, length, along)
        else:
            nb = ln.left_neighbor if policy == Policy.LANE_CHANGE_LEFT else ln.right_neighbor
            btype = ln.left_type if policy == Policy.LANE_CHANGE_LEFT else ln.right_type
            if nb is None or btype != BoundaryType.BROKEN:
                return None
            own, _ = self._follow(lane_id, s0, length, forward)
            p0 = own[0]
            _, s_nb, _ = self.project(p0[None], lane_id=nb)
            other, ids_nb = self._follow(nb, float(s_nb[0]), length, forward)
            own = resample(own, step)
            other = resample(other, step)
            n = min(len(own), len(other))
            sarc = arc_length(own[:n])
            blend_len = min(max(_LANE_CHANGE_MIN_M, length / 3, LANE_CHANGE_S * speed), 0.9 * sarc[-1])
            w = np.clip(sarc / blend_len, 0, 1)
            w = w * w * (3 - 2 * w)  # smoothstep
            poly = (1 - w)[:, None] * own[:n] + w[:, None] * other[:n]
            ids = [lane_id] + ids_nb
        poly = resample(poly, step) if arc_length(poly)[-1] > step else poly
        limit = min(self.lane(i).speed_limit for i in ids)
        return Reference(policy=policy, points=poly, lane_ids=tuple(ids), speed_limit=limit)

    def feasible_policies(self, x: float, y: float, yaw: float) -> list[Policy]:
        """Policies with a reference line from this pose (FORWARD and YIELD always)."""
        lid, s, _ = self.project(np.array([[x, y]]), np.array([yaw]))
        ln = self.lane(int(lid[0]))
        out = [Policy.FORWARD, Policy.YIELD]
        for pol in (Policy.TURN_LEFT, Policy.TURN_RIGHT):
            if self._turn_path(ln.lane_id, pol, _TURN_SEARCH_M, float(s[0])) is not None:
                out.append(pol)
        if ln.left_neighbor is not None and ln.left_type == BoundaryType.BROKEN:
            out.append(Policy.LANE_CHANGE_LEFT)
        if ln.right_neighbor is not None and ln.right_type == BoundaryType.BROKEN:
            out.append(Policy.LANE_CHANGE_RIGHT)
        return out

    def next_stop_line(self, lane_id: int, s: float, search_m: float = 80.0) -> tuple[StopLine, float] | None:
        """First stop line ahead of (lane_id, s) along forward successors, and the distance to it [m]."""
        dist, cur, s_on = 0.0, lane_id, s
        while dist < search_m:
            ahead = [sl for sl in self.stop_lines_on(cur) if sl.s >= s_on - 1e-6]
            if ahead:
                sl = min(ahead, key=lambda q: q.s)
                return sl, dist + sl.s - s_on
            ln = self.lane(cur)
            dist += ln.length - s_on
            if not ln.successors:
                return None
            fwd = [sid for sid, pol in zip(ln.successors, ln.successor_policies) if pol == Policy.FORWARD]
            cur, s_on = (fwd or list(ln.successors))[0], 0.0
        return None
