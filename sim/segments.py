"""Reference-line geometry of roads: straight and arc segments, analytic sampling, offsets, Dubins links, connectors."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.geometry import wrap_angle

SAMPLE_STEP = 1.0  # [m] spacing of sampled road polylines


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
