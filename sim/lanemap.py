"""The lane map: lanes as polylines with typed boundaries, lane graph, stop lines, lights, and vectorised queries.

One abstraction holds both the procedural towns (`sim.town`) and CommonRoad lanelet maps
(`sim.commonroad`): a lane is a centre polyline with a left and a right boundary polyline, each
boundary typed SOLID / BROKEN / NONE, successors that each realise a policy (forward, turn left,
turn right), and same-direction left/right neighbours (lane changes). The records live in `sim.lanes`,
the reference-line queries in `sim.routes` (mixed into `LaneMap`); both are re-exported here.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass, field
from typing import TypeVar

import numpy as np

from sim.geometry import PolygonSet, SegmentIndex, arc_length, heading_gap
from sim.lanes import Crosswalk, Lane, Reference, StopLine, TrafficLight, _as_polyline
from sim.routes import LANE_CHANGE_S, RouteQueries
from sim.types import BoundaryType, Policy

__all__ = [
    "LANE_CHANGE_S",
    "Crosswalk",
    "Lane",
    "LaneMap",
    "Reference",
    "StopLine",
    "TrafficLight",
    "arc_length",
]

_LOCATE_CELL_M = 6.0  # [m] grid cell of `locate_many` (>= its max_offset)
_QUERY_BATCH = 256  # points per vectorised nearest-segment query (bounds memory, keeps candidates local)
QUERY_MEMO = 4096  # exact single-pose queries kept per map (`LaneMap.query_memo`)
BRANCH_CHORD_M = 30.0  # [m] a successor's first stretch whose direction tells the straight branch at a split
T = TypeVar("T")


@dataclass
class LaneMap(RouteQueries):
    """The road network plus vectorised queries. Construct with lanes; geometry indexes are built once.

    Data derived from the map's geometry (rasters, indexes, polygon tables) is owned by the map object:
    `derived(key, build)` computes `build(lanemap)` once per map and key and keeps it as long as the map
    lives (a copy such as `with_lights`, or a pickled map in a worker process, starts empty). Modules that
    derive per-map data use it instead of module-level caches keyed by `id()`; keys are namespaced by the
    caller, e.g. ``("costmap.raster", resolution)``. Treat the map as immutable after construction.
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
        self._straight = {ln.lane_id: self._straightest(ln) for ln in self.lanes}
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

    def forward_successor(self, lane_id: int, straight_only: bool = False) -> int | None:
        """The lane that straight on leads to from the end of `lane_id`: its FORWARD successor, at a split into
        several FORWARD branches (a real map's lane that forks, e.g. at an exit) the one that turns least from the
        lane's end direction over its first BRANCH_CHORD_M; without a FORWARD successor the first successor (None
        with `straight_only`); None without successors."""
        sid = self._straight[lane_id]
        if sid is not None or straight_only:
            return sid
        succ = self.lane(lane_id).successors
        return succ[0] if succ else None

    def _straightest(self, ln: Lane) -> int | None:
        fwd = [sid for sid, pol in zip(ln.successors, ln.successor_policies) if pol == Policy.FORWARD]
        if len(fwd) < 2:
            return fwd[0] if fwd else None

        def direction(poly: np.ndarray, at_end: bool) -> float:
            s = arc_length(poly)
            if at_end:
                a = np.array([np.interp(s[-1] - BRANCH_CHORD_M, s, poly[:, k]) for k in (0, 1)])
                d = poly[-1] - a
            else:
                d = np.array([np.interp(BRANCH_CHORD_M, s, poly[:, k]) for k in (0, 1)]) - poly[0]
            return math.atan2(d[1], d[0])

        h = direction(ln.centerline, True)
        return min(fwd, key=lambda sid: float(heading_gap(direction(self.lane(sid).centerline, False), h)))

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
        key, memo = None, None
        if len(pts) == 1:  # a pose is projected by several queries in a row (policies, references, features, methods)
            key = ("project", pts.tobytes(), None if hd is None else hd.tobytes(), lane_id)
            memo = self.query_memo()
            if key in memo:
                return tuple(a.copy() for a in memo[key])
        mask = None if lane_id is None else (self._seg_lane == lane_id)
        if mask is not None and not mask.any():
            raise KeyError(f"lane_id {lane_id} not in map {self.name!r}")
        out_l, out_s, out_d = [], [], []
        for i in range(0, len(pts), _QUERY_BATCH):
            j, t, d, _ = self._centre.nearest(pts[i : i + _QUERY_BATCH], None if hd is None else hd[i : i + _QUERY_BATCH], mask)
            out_l.append(self._seg_lane[j])
            out_s.append(self._seg_s0[j] + t)
            out_d.append(d)
        out = np.concatenate(out_l), np.concatenate(out_s), np.concatenate(out_d)
        if memo is not None:
            memo[key] = tuple(a.copy() for a in out)
        return out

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

    def __getstate__(self) -> dict:
        """Pickles and copies carry the map, not its derived data (rasters can be large): they rebuild it."""
        state = self.__dict__.copy()
        state["_derived"] = {}
        return state

    def query_memo(self) -> dict:
        """The memo of exact single-pose queries (`project` of one point, `reference_line`): the same pose is queried
        by every policy, reference and feature of a vehicle, and by every method predicting it in a round. Results
        are the ones a fresh call gives (keys are the arguments' exact bytes); at QUERY_MEMO entries it starts over."""
        memo = self.derived(("lanemap.query_memo",), lambda _: {})
        if len(memo) >= QUERY_MEMO:
            memo.clear()
        return memo

    def clear_query_memo(self) -> None:
        """Forget every memoised query (a benchmark timing a vehicle's first prediction calls this)."""
        self.query_memo().clear()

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

    def into_drivable(self, points: np.ndarray, margin: float = 0.05) -> np.ndarray:
        """Points (N, 2) [m] with those outside every lane and junction polygon moved to the nearest drivable point
        (`margin` [m] inside); the rest unchanged."""
        return self._polygon_set.nearest_inside(points, margin)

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
