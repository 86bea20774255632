"""Road network specs: roads, intersections, towns; their validation (attachment, overlaps) and junction shapes.

The reference-line geometry (segments, sampling, offsets, Dubins links, connectors) is in `sim.segments`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from sim.geometry import arc_length, convex_hull, points_in_polygon
from sim.segments import Segment, offset, sample_segments

ARMS = ("E", "N", "W", "S")
CONNECTOR_BASE = 1_000_000
CROSSWALK_WIDTH = 3.0  # [m]
CROSSWALK_GAP = 1.0  # [m] from the stop line to the crosswalk's near edge
BOX_MARGIN = CROSSWALK_GAP + CROSSWALK_WIDTH + 0.5  # [m] mouth distance beyond the widest crossing road edge


def _check_int(owner: str, name: str, v, lo: int, hi: int) -> None:
    if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or not lo <= v <= hi:
        raise ValueError(f"{owner}.{name} = {v!r}; expected an integer in [{lo}, {hi}]")


def _check_pos(owner: str, name: str, v, zero_ok: bool = False) -> None:
    if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0 or (v == 0 and not zero_ok):
        raise ValueError(f"{owner}.{name} = {v!r}; expected a finite number {'>=' if zero_ok else '>'} 0")


@dataclass(frozen=True)
class RoadSpec:
    """A two-way (or one-way) road: a reference line of segments from a start pose, and its lanes.

    `start_node` / `end_node` name the intersection whose arm mouth the road starts / ends at (None: a
    free end, a dead end at the map border).
    """

    road_id: int
    start: tuple[float, float, float]  # (x [m], y [m], yaw [rad])
    segments: tuple[Segment, ...]
    lanes_forward: int = 1
    lanes_backward: int = 1
    lane_width: float = 3.5  # [m]
    speed_limit: float = 13.9  # [m/s]
    start_node: int | None = None
    end_node: int | None = None
    crosswalks: tuple[float, ...] = ()  # [m] arc lengths of mid-block crosswalks

    def __post_init__(self) -> None:
        owner = f"RoadSpec(road_id={self.road_id!r})"
        _check_int(owner, "road_id", self.road_id, 0, 99_999)
        _check_int(owner, "lanes_forward", self.lanes_forward, 1, 3)
        _check_int(owner, "lanes_backward", self.lanes_backward, 0, 3)
        _check_pos(owner, "lane_width", self.lane_width)
        _check_pos(owner, "speed_limit", self.speed_limit)
        if len(self.start) != 3 or not all(math.isfinite(float(v)) for v in self.start):
            raise ValueError(f"{owner}.start = {self.start!r}; expected a finite (x [m], y [m], yaw [rad])")
        object.__setattr__(self, "segments", tuple(self.segments))
        if not self.segments or not all(isinstance(s, Segment) for s in self.segments):
            raise ValueError(f"{owner}.segments = {self.segments!r}; expected a non-empty tuple of Segment")
        for i, seg in enumerate(self.segments):
            inner = self.lanes_backward if seg.angle > 0 else self.lanes_forward
            if seg.radius and seg.radius <= inner * self.lane_width:
                raise ValueError(
                    f"{owner}.segments[{i}].radius = {seg.radius!r}; expected > {inner * self.lane_width} m, "
                    "the road's half width on the inside of the curve"
                )
        object.__setattr__(self, "crosswalks", tuple(float(c) for c in self.crosswalks))
        for c in self.crosswalks:
            if not 0 < c < self.length:
                raise ValueError(
                    f"{owner}.crosswalks = {self.crosswalks!r}; {c!r} is not an arc length in (0, {self.length:.1f}) m"
                )

    @property
    def length(self) -> float:
        """Reference-line length [m]."""
        return float(sum(s.arc_length for s in self.segments))

    @property
    def half_widths(self) -> tuple[float, float]:
        """(left [m], right [m]) extent of the road surface from the reference line."""
        return self.lanes_backward * self.lane_width, self.lanes_forward * self.lane_width

    def sample(self) -> tuple[np.ndarray, np.ndarray]:
        """Reference line points (K, 2) [m] and headings (K,) [rad], every ~1 m (read-only, computed once)."""
        return self._samples

    @functools.cached_property
    def _samples(self) -> tuple[np.ndarray, np.ndarray]:
        pts, yaws = sample_segments(self.start, self.segments)
        pts.setflags(write=False)
        yaws.setflags(write=False)
        return pts, yaws


@dataclass(frozen=True)
class IntersectionSpec:
    """A 4-way or T intersection; arms are named directions, each with one road at its mouth."""

    node_id: int
    centre: tuple[float, float]  # [m]
    arms: tuple[str, ...] = ARMS
    yaw: float = 0.0  # [rad] direction of arm "E"
    half_size: float = 12.0  # [m] centre to each arm's mouth (its stop line)
    signalised: bool = True
    green_s: float = 12.0  # [s]
    amber_s: float = 3.0  # [s]
    red_s: float = 17.0  # [s]
    offsets: tuple[float, ...] | None = None  # [s] light offset per arm (order of `arms`); None: E/W 0, N/S red_s

    def __post_init__(self) -> None:
        owner = f"IntersectionSpec(node_id={self.node_id!r})"
        _check_int(owner, "node_id", self.node_id, 0, 9_999)
        object.__setattr__(self, "arms", tuple(self.arms))
        if len(self.arms) not in (3, 4) or len(set(self.arms)) != len(self.arms) or not set(self.arms) <= set(ARMS):
            raise ValueError(f"{owner}.arms = {self.arms!r}; expected 3 or 4 distinct names of {ARMS}")
        _check_pos(owner, "half_size", self.half_size)
        for name in ("green_s", "amber_s", "red_s"):
            _check_pos(owner, name, getattr(self, name), zero_ok=True)
        if self.green_s + self.amber_s + self.red_s <= 0:
            raise ValueError(f"{owner}: green_s + amber_s + red_s = 0; expected a cycle > 0 s")
        if self.offsets is None:
            if self.red_s < self.green_s + self.amber_s:
                raise ValueError(
                    f"{owner}.red_s = {self.red_s!r}; default offsets need red_s >= green_s + amber_s "
                    f"= {self.green_s + self.amber_s} s so crossing directions alternate"
                )
        elif len(self.offsets) != len(self.arms) or not all(math.isfinite(o) for o in self.offsets):
            raise ValueError(f"{owner}.offsets = {self.offsets!r}; expected {len(self.arms)} finite offsets [s]")

    def arm_yaw(self, arm: str) -> float:
        """Direction [rad] from the centre out along `arm`."""
        return self.yaw + ARMS.index(arm) * math.pi / 2

    def mouth(self, arm: str) -> tuple[float, float, float]:
        """Pose (x [m], y [m], yaw [rad] pointing away from the centre) where the arm's road meets the box."""
        a = self.arm_yaw(arm)
        return (self.centre[0] + self.half_size * math.cos(a), self.centre[1] + self.half_size * math.sin(a), a)

    def light_offset(self, arm: str) -> float:
        """Light offset [s] of the approach on `arm`."""
        if self.offsets is not None:
            return float(self.offsets[self.arms.index(arm)])
        return 0.0 if arm in ("E", "W") else float(self.red_s)


@dataclass(frozen=True)
class TownSpec:
    """A whole road network; validated for connectivity, box sizes and overlaps on construction."""

    roads: tuple[RoadSpec, ...]
    intersections: tuple[IntersectionSpec, ...] = ()
    name: str = "town"

    def __post_init__(self) -> None:
        object.__setattr__(self, "roads", tuple(self.roads))
        object.__setattr__(self, "intersections", tuple(self.intersections))
        if not self.roads:
            raise ValueError(f"TownSpec({self.name!r}).roads is empty; expected at least one road")
        ids = [r.road_id for r in self.roads]
        if len(set(ids)) != len(ids):
            raise ValueError(f"TownSpec({self.name!r}).roads: duplicate road_id in {ids}")
        nodes = [n.node_id for n in self.intersections]
        if len(set(nodes)) != len(nodes):
            raise ValueError(f"TownSpec({self.name!r}).intersections: duplicate node_id in {nodes}")
        attach_roads(self)
        problem = find_overlap(self)
        if problem:
            raise ValueError(f"TownSpec({self.name!r}).roads: {problem}")


def attach_roads(town: TownSpec, tol_m: float = 0.5, tol_rad: float = 0.02) -> dict[tuple[int, str], tuple[RoadSpec, bool]]:
    """Map (node_id, arm) -> (road, road_ends_here); raise ValueError for any unmatched end or arm."""
    by_node = {n.node_id: n for n in town.intersections}
    out: dict[tuple[int, str], tuple[RoadSpec, bool]] = {}
    for road in town.roads:
        pts, yaws = road.sample()
        for field_name, node_id, pose, ends in (
            ("start_node", road.start_node, (*pts[0], yaws[0]), False),
            ("end_node", road.end_node, (*pts[-1], yaws[-1] + math.pi), True),
        ):
            if node_id is None:
                continue
            if node_id not in by_node:
                raise ValueError(f"RoadSpec(road_id={road.road_id}).{field_name} = {node_id!r}; no intersection has that id")
            node = by_node[node_id]
            match = [
                arm
                for arm in node.arms
                if math.dist(node.mouth(arm)[:2], pose[:2]) < tol_m
                and abs(math.remainder(node.arm_yaw(arm) - pose[2], 2 * math.pi)) < tol_rad
            ]
            if not match:
                raise ValueError(
                    f"RoadSpec(road_id={road.road_id}).{field_name} = {node_id}: the road's "
                    f"{'end' if ends else 'start'} ({pose[0]:.2f}, {pose[1]:.2f}) is at no arm mouth of the intersection "
                    f"(mouths {[tuple(round(v, 2) for v in node.mouth(a)[:2]) for a in node.arms]}, pointing outward)"
                )
            key = (node_id, match[0])
            if key in out:
                raise ValueError(f"IntersectionSpec(node_id={node_id}).arms: arm {match[0]!r} has two roads")
            out[key] = (road, ends)
    for node in town.intersections:
        widest = 0.0
        for arm in node.arms:
            if (node.node_id, arm) not in out:
                raise ValueError(
                    f"IntersectionSpec(node_id={node.node_id}).arms has {arm!r} with no road; "
                    "expected a road starting or ending at every arm mouth (disconnected intersection)"
                )
            widest = max(widest, *out[(node.node_id, arm)][0].half_widths)
        if node.half_size < widest + BOX_MARGIN:
            raise ValueError(
                f"IntersectionSpec(node_id={node.node_id}).half_size = {node.half_size!r}; expected >= "
                f"{widest + BOX_MARGIN:.2f} m (widest road edge + crosswalk)"
            )
    return out


def _road_polygon(road: RoadSpec, shrink: float = 0.0) -> np.ndarray:
    pts, yaws = road.sample()
    hl, hr = road.half_widths
    return np.concatenate([offset(pts, yaws, hl - shrink), offset(pts, yaws, -(hr - shrink))[::-1]])


def find_overlap(town: TownSpec) -> str | None:
    """A sentence naming two overlapping road surfaces (or a road and a foreign intersection box, or a road
    that runs over itself), else None."""
    for r in town.roads:
        pts, _ = r.sample()
        s = arc_length(pts)
        width = sum(r.half_widths)
        far = np.abs(s[:, None] - s[None, :]) > math.pi * width + 1.0  # farther apart along the road than a U-turn
        near = np.linalg.norm(pts[:, None] - pts[None, :], axis=2) < width - 0.1
        if np.any(far & near):
            return f"road {r.road_id} overlaps itself; expected a road that does not cross or touch itself"
    shapes = [(f"road {r.road_id}", _road_polygon(r), _road_polygon(r, 0.05), {r.start_node, r.end_node}) for r in town.roads]
    for n in town.intersections:
        box = junction_polygon(n, road_widths_at(town, n))
        c = np.asarray(n.centre)
        shapes.append((f"intersection {n.node_id}", box, c + 0.98 * (box - c), {n.node_id}))
    boxes = [(s[1].min(axis=0), s[1].max(axis=0)) for s in shapes]
    for i, (name_a, poly_a, _, nodes_a) in enumerate(shapes):
        for j, (name_b, _, inner_b, nodes_b) in enumerate(shapes):
            if i == j or (name_a.startswith("inter") and name_b.startswith("inter")):
                continue
            if name_a.startswith("inter") or name_b.startswith("inter"):
                if (nodes_a & nodes_b) - {None}:
                    continue
            lo, hi = np.maximum(boxes[i][0], boxes[j][0]), np.minimum(boxes[i][1], boxes[j][1])
            if np.any(lo > hi):
                continue
            if points_in_polygon(poly_a, inner_b).any():
                return f"{name_a} and {name_b} overlap; expected disjoint road surfaces"
    return None


def road_widths_at(town: TownSpec, node: IntersectionSpec) -> dict[str, tuple[float, float]]:
    """Per arm of `node`, (left, right) road half widths seen from the box looking out along the arm."""
    out = {}
    for road in town.roads:
        for node_id, ends in ((road.start_node, False), (road.end_node, True)):
            if node_id != node.node_id:
                continue
            pts, yaws = road.sample()
            p = pts[-1] if ends else pts[0]
            arm = min(node.arms, key=lambda a: math.dist(node.mouth(a)[:2], p))
            hl, hr = road.half_widths
            out[arm] = (hr, hl) if ends else (hl, hr)
    return out


def _mouth_corners(node: IntersectionSpec, widths: dict[str, tuple[float, float]]) -> list[tuple[str, np.ndarray]]:
    out = []
    for arm in node.arms:
        x, y, a = node.mouth(arm)
        hl, hr = widths.get(arm, (0.0, 0.0))
        n = np.array([-math.sin(a), math.cos(a)])
        out += [(arm, np.array([x, y]) + hl * n), (arm, np.array([x, y]) - hr * n)]
    return out


def junction_polygon(node: IntersectionSpec, widths: dict[str, tuple[float, float]]) -> np.ndarray:
    """Convex box (H, 2) [m] spanned by the arms' mouth edges (widths: per arm (left, right) looking out)."""
    return convex_hull(np.array([p for _, p in _mouth_corners(node, widths)]))


def junction_curbs(node: IntersectionSpec, widths: dict[str, tuple[float, float]]) -> list[np.ndarray]:
    """The box edges that join two different arms (its corners, a T's closed side), as (2, 2) [m] segments."""
    corners = _mouth_corners(node, widths)
    hull = junction_polygon(node, widths)
    arm_of = [min(corners, key=lambda c: float(np.linalg.norm(c[1] - v)))[0] for v in hull]
    return [
        np.stack([hull[i], hull[(i + 1) % len(hull)]])
        for i in range(len(hull))
        if arm_of[i] != arm_of[(i + 1) % len(hull)]
    ]
