"""Road network specs and geometry: segments, roads, intersections, towns; sampling, offsets, Dubins links, connectors."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from sim.geometry import arc_length, convex_hull, points_in_polygon, wrap_angle

SAMPLE_STEP = 1.0  # [m] spacing of sampled road polylines
ARMS = ("E", "N", "W", "S")
CONNECTOR_BASE = 1_000_000
CROSSWALK_WIDTH = 3.0  # [m]
CROSSWALK_GAP = 1.0  # [m] from the stop line to the crosswalk's near edge
BOX_MARGIN = CROSSWALK_GAP + CROSSWALK_WIDTH + 0.5  # [m] mouth distance beyond the widest crossing road edge


@dataclass(frozen=True)
class Segment:
    """One piece of a road's reference line: a straight (radius 0) or a circular arc.

    Use `Segment.straight(length)` or `Segment.arc(radius, angle)`.
    """

    length: float = 0.0  # [m] straight length; 0 for an arc
    radius: float = 0.0  # [m] arc radius; 0 for a straight
    angle: float = 0.0  # [rad] signed arc angle, left (counter-clockwise) positive; 0 for a straight

    def __post_init__(self) -> None:
        for name in ("length", "radius", "angle"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise ValueError(f"Segment.{name} = {v!r}; expected a finite number")
        if self.radius == 0.0:
            if not self.length > 0 or self.angle != 0.0:
                raise ValueError(
                    f"Segment.length = {self.length!r} (angle {self.angle!r}); a straight needs length > 0 [m] and angle 0"
                )
        else:
            if not self.radius > 0:
                raise ValueError(f"Segment.radius = {self.radius!r}; expected > 0 [m] (or 0 for a straight)")
            if self.angle == 0.0 or abs(self.angle) > 2 * math.pi or self.length != 0.0:
                raise ValueError(
                    f"Segment.angle = {self.angle!r} (length {self.length!r}); an arc needs 0 < |angle| <= 2 pi [rad] and length 0"
                )

    @staticmethod
    def straight(length: float) -> Segment:
        """A straight piece of `length` [m]."""
        return Segment(length=float(length))

    @staticmethod
    def arc(radius: float, angle: float) -> Segment:
        """A circular arc of `radius` [m] turning by `angle` [rad], left positive."""
        return Segment(radius=float(radius), angle=float(angle))

    @property
    def arc_length(self) -> float:
        """Length along the reference line [m]."""
        return self.length if self.radius == 0.0 else self.radius * abs(self.angle)

    @property
    def curvature(self) -> float:
        """Signed curvature [1/m], left positive."""
        return 0.0 if self.radius == 0.0 else math.copysign(1.0 / self.radius, self.angle)


def sample_segments(
    start: tuple[float, float, float], segments: tuple[Segment, ...], step: float = SAMPLE_STEP
) -> tuple[np.ndarray, np.ndarray]:
    """Sample a chain of segments from a start pose, analytically.

    Args:
        start: (x [m], y [m], yaw [rad]) of the first point.
        segments: the chain.
        step: largest spacing [m] of the samples.

    Returns:
        points (K, 2) [m] and headings (K,) [rad], including both ends, no duplicate joints.
    """
    x, y, h = (float(v) for v in start)
    pts, yaws = [np.array([[x, y]])], [np.array([h])]
    for seg in segments:
        n = max(1, math.ceil(seg.arc_length / step - 1e-9))
        u = np.arange(1, n + 1) / n
        if seg.radius == 0.0:
            sx = x + u * seg.length * math.cos(h)
            sy = y + u * seg.length * math.sin(h)
            sh = np.full(n, h)
        else:
            k = seg.curvature
            sh = h + u * seg.angle
            sx = x + (np.sin(sh) - math.sin(h)) / k
            sy = y - (np.cos(sh) - math.cos(h)) / k
        pts.append(np.stack([sx, sy], axis=1))
        yaws.append(sh)
        x, y, h = float(sx[-1]), float(sy[-1]), float(sh[-1])
    return np.concatenate(pts), np.concatenate(yaws)


def end_pose(start: tuple[float, float, float], segments: tuple[Segment, ...]) -> tuple[float, float, float]:
    """Pose (x [m], y [m], yaw [rad]) at the end of a segment chain, yaw wrapped to (-pi, pi]."""
    x, y, h = (float(v) for v in start)
    for seg in segments:
        if seg.radius == 0.0:
            x, y = x + seg.length * math.cos(h), y + seg.length * math.sin(h)
        else:
            k, h1 = seg.curvature, h + seg.angle
            x, y, h = x + (math.sin(h1) - math.sin(h)) / k, y - (math.cos(h1) - math.cos(h)) / k, h1
    return x, y, wrap_angle(h)


def offset(points: np.ndarray, yaws: np.ndarray, d: float) -> np.ndarray:
    """Points moved by `d` [m] along the left normal of their headings (exact parallel curves of arcs)."""
    return points + d * np.stack([-np.sin(yaws), np.cos(yaws)], axis=1)


def dubins(start: tuple[float, float, float], goal: tuple[float, float, float], radius: float) -> tuple[Segment, ...]:
    """Shortest arc-straight-arc (Dubins CSC) chain from `start` to `goal` poses with arcs of `radius` [m].

    Raises:
        ValueError: when no CSC chain joins the poses (they are closer than the turning circles allow).
    """
    best, best_len = None, math.inf
    p0, p1 = np.array(start[:2], float), np.array(goal[:2], float)
    h0, h1 = float(start[2]), float(goal[2])
    left = lambda h: np.array([-math.sin(h), math.cos(h)])  # noqa: E731
    two_pi = 2 * math.pi
    for s0, s1 in ((1, 1), (-1, -1), (1, -1), (-1, 1)):
        c0, c1 = p0 + s0 * radius * left(h0), p1 + s1 * radius * left(h1)
        v = c1 - c0
        dist = float(np.hypot(*v))
        if s0 == s1:
            psi, straight = math.atan2(v[1], v[0]), dist
        else:
            if dist < 2 * radius:
                continue
            straight = math.sqrt(max(dist * dist - 4 * radius * radius, 0.0))
            psi = math.atan2(v[1], v[0]) + s0 * math.atan2(2 * radius, straight)
        a0 = s0 * ((s0 * (psi - h0)) % two_pi)
        a1 = s1 * ((s1 * (h1 - psi)) % two_pi)
        a0, a1 = (0.0 if abs(a) > two_pi - 1e-7 else a for a in (a0, a1))
        segs = []
        if abs(a0) > 1e-9:
            segs.append(Segment.arc(radius, a0))
        if straight > 1e-9:
            segs.append(Segment.straight(straight))
        if abs(a1) > 1e-9:
            segs.append(Segment.arc(radius, a1))
        if not segs:
            continue
        ex, ey, eh = end_pose(start, tuple(segs))
        if math.hypot(ex - goal[0], ey - goal[1]) > 1e-6 or abs(wrap_angle(eh - h1)) > 1e-6:
            continue
        total = sum(s.arc_length for s in segs)
        if total < best_len:
            best, best_len = tuple(segs), total
    if best is None:
        raise ValueError(f"dubins: no arc-straight-arc chain of radius {radius} m joins {start} to {goal}")
    return best


def connector_polyline(
    p0: np.ndarray, h0: float, p1: np.ndarray, h1: float, step: float = SAMPLE_STEP
) -> np.ndarray:
    """Centre line of an intersection connector from pose (p0, h0) to pose (p1, h1).

    A turn is a straight, a circular fillet tangent to both headings and a straight; a straight
    movement blends the lateral offset with a smoothstep so both ends keep their headings.

    Returns:
        (K, 2) [m] polyline from exactly p0 to exactly p1.
    """
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    turn = wrap_angle(h1 - h0)
    u0 = np.array([math.cos(h0), math.sin(h0)])
    rel = p1 - p0
    if abs(turn) < 0.1:
        along = float(rel @ u0)
        lat = float(rel @ np.array([-u0[1], u0[0]]))
        n = max(2, math.ceil(abs(along) / step) + 1)
        t = np.linspace(0.0, 1.0, n)
        w = t * t * (3 - 2 * t)
        return p0 + np.outer(t * along, u0) + np.outer(w * lat, [-u0[1], u0[0]])
    pts, _ = sample_segments((p0[0], p0[1], h0), fillet(p0, h0, p1, h1), step)
    pts[-1] = p1
    return pts


def fillet(
    p0: np.ndarray, h0: float, p1: np.ndarray, h1: float, radius: float | None = None
) -> tuple[Segment, ...]:
    """Straight, arc, straight from pose (p0, h0) to pose (p1, h1) whose heading rays meet ahead of p0.

    Args:
        radius: arc radius [m]; None takes the largest that fits.

    Raises:
        ValueError: when the rays do not meet ahead (no such turn) or `radius` is too large.
    """
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    turn = wrap_angle(h1 - h0)
    u0 = np.array([math.cos(h0), math.sin(h0)])
    u1 = np.array([math.cos(h1), math.sin(h1)])
    if abs(turn) < 1e-6:
        raise ValueError(f"fillet: headings {h0:.3f} and {h1:.3f} rad are parallel; no turn")
    l0, l1 = (float(v) for v in np.linalg.solve(np.stack([u0, u1], axis=1), p1 - p0))  # p0 + l0 u0 + l1 u1 = p1
    if l0 <= 0 or l1 <= 0:
        raise ValueError(f"fillet: headings {h0:.3f} -> {h1:.3f} rad from {p0} to {p1} do not form a turn")
    k = math.tan(abs(turn) / 2)
    tangent = min(l0, l1) if radius is None else radius * k
    if tangent > min(l0, l1) + 1e-9:
        raise ValueError(f"fillet: radius = {radius!r} m does not fit; largest is {min(l0, l1) / k:.2f} m")
    segs = []
    if l0 - tangent > 1e-6:
        segs.append(Segment.straight(l0 - tangent))
    segs.append(Segment.arc(tangent / k, turn))
    if l1 - tangent > 1e-6:
        segs.append(Segment.straight(l1 - tangent))
    return tuple(segs)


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
