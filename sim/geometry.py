"""Plane geometry shared by maps, worlds and predictors: angles, polylines, segment indexes, footprints, polygons.

Conventions: points are (N, 2) [m] arrays in one planar frame; angles are [rad], counter-clockwise from +x.

- Angles: `wrap_angle` is the one wrapping, to (-pi, pi]; `heading_gap` is the absolute difference of two
  headings in [0, pi].
- Polylines: `arc_length`, `resample` (constant spacing), `resample_count` (n points), `drop_duplicates`,
  `polyline_headings`, `segment_of` (which piece an arc length falls on).
- `SegmentIndex`: exact nearest-segment queries on many polylines (chunked bounding boxes, and a grid hash
  for many scattered poses), with an optional heading-aware score.
- Footprints: `box_corners` (centre pose), `vehicle_corners` (rear-axle pose).
- Polygons: `convex_hull` (scipy), `PolygonSet` / `points_in_polygon` (shapely 2), `convex_polygon_sdf`,
  `segments_cross`.

Some functions keep a hand-written numpy form where shapely or scipy would change results: each says why.
"""

from __future__ import annotations

import math

import numpy as np
import shapely
import shapely.ops
from scipy.spatial import ConvexHull

HEADING_WEIGHT = 4.0  # [m/rad] heading difference in the segment score
AGAINST_PENALTY = 1e3  # [m] score added to segments pointing more than 90 deg against the heading


# ------------------------------------------------------------------------------------------------ angles
def wrap_angle(a):
    """Angle(s) [rad] wrapped to (-pi, pi] (the one range used everywhere).

    Computed as atan2(sin a, cos a), accurate to about 1 ulp: with `math` for a Python or numpy scalar
    (returns a float), with numpy ufuncs for an array (returns an array of the same shape). The two paths may
    differ in the last bit (numpy's vectorised sin/cos are not libm's). -pi maps to +pi.
    """
    if np.ndim(a) == 0 and not isinstance(a, np.ndarray):
        r = math.atan2(math.sin(a), math.cos(a))
        return math.pi if r == -math.pi else r
    arr = np.asarray(a, dtype=float)
    r = np.arctan2(np.sin(arr), np.cos(arr))
    return np.where(r == -math.pi, math.pi, r)


def heading_gap(a, b) -> np.ndarray:
    """Absolute heading difference |wrap(a - b)| [rad] in [0, pi] (broadcast; any input range)."""
    return np.abs(np.remainder(np.asarray(a) - b + math.pi, 2 * math.pi) - math.pi)


# --------------------------------------------------------------------------------------------- polylines
def arc_length(poly: np.ndarray) -> np.ndarray:
    """Cumulative arc length (K,) [m] of a polyline (K, 2)."""
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def resample_count(poly: np.ndarray, n: int) -> np.ndarray:
    """`n` points (n, 2) evenly spaced in arc length along a polyline (K, 2), both ends kept."""
    s = arc_length(poly)
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, poly[:, 0]), np.interp(t, s, poly[:, 1])], axis=1)


def resample(poly: np.ndarray, step: float) -> np.ndarray:
    """A polyline (K, 2) resampled at a constant spacing of at most `step` [m], both ends kept (>= 2 points)."""
    total = arc_length(poly)[-1]
    return resample_count(poly, max(2, int(math.ceil(total / step)) + 1))


def drop_duplicates(poly: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """The polyline without points closer than `tol` [m] to their predecessor (the first point is kept)."""
    keep = np.concatenate([[True], np.linalg.norm(np.diff(poly, axis=0), axis=1) > tol])
    return poly[keep]


def polyline_headings(poly: np.ndarray) -> np.ndarray:
    """Heading [rad] at each vertex of a polyline (K, 2): the mean direction of its adjacent pieces."""
    d = np.diff(poly, axis=0)
    u = d / np.linalg.norm(d, axis=1, keepdims=True)
    v = np.concatenate([u[:1], u[:-1] + u[1:], u[-1:]])
    return np.arctan2(v[:, 1], v[:, 0])


def segment_of(cum: np.ndarray, s) -> np.ndarray:
    """Index k of the piece [cum[k], cum[k+1]] holding each arc length s, clipped to the polyline's pieces.

    Args:
        cum: (K,) cumulative arc length [m] (`arc_length`), non-decreasing.
        s: arc length(s) [m].
    """
    return np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(cum) - 2)


class SegmentIndex:
    """The segments of many polylines, numbered polyline by polyline, for exact nearest-segment queries.

    The score of a segment for a point is its distance [m]; with a heading it adds HEADING_WEIGHT times the
    heading difference and AGAINST_PENALTY for segments more than 90 deg against it. Ties go to the lowest
    segment index, so every query method returns the same segment as a full scan.

    `nearest` groups segments in runs of `chunk` consecutive pieces of one polyline, keeps the runs whose
    box lies within a radius of the queried points, and widens the radius for the points whose best score
    exceeds it. `local_nearest` hashes segments into square cells, for many scattered poses at once.
    """

    def __init__(self, polylines: list[np.ndarray], chunk: int = 16) -> None:
        a, b, cid, n_chunks = [], [], [], 0
        for poly in polylines:
            m = len(poly) - 1
            a.append(poly[:-1])
            b.append(poly[1:])
            cid.append(n_chunks + np.arange(m) // chunk)
            n_chunks += -(-m // chunk)
        self.a = np.concatenate(a) if a else np.zeros((0, 2))
        self.b = np.concatenate(b) if b else np.zeros((0, 2))
        self.chunk_of = np.concatenate(cid) if cid else np.zeros(0, int)
        d = self.b - self.a
        self.length = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])
        self.ux = d[:, 0] / np.maximum(self.length, 1e-12)
        self.uy = d[:, 1] / np.maximum(self.length, 1e-12)
        self.yaw = np.arctan2(d[:, 1], d[:, 0])
        lo, hi = np.minimum(self.a, self.b), np.maximum(self.a, self.b)
        self.lo = np.full((n_chunks, 2), np.inf)
        self.hi = np.full((n_chunks, 2), -np.inf)
        np.minimum.at(self.lo, self.chunk_of, lo)
        np.maximum.at(self.hi, self.chunk_of, hi)
        self._grids: dict[float, tuple[dict[tuple[int, int], list[int]], dict[tuple[int, int], np.ndarray]]] = {}

    def __len__(self) -> int:
        return len(self.a)

    @staticmethod
    def score(dist: np.ndarray, dyaw: np.ndarray) -> np.ndarray:
        """Heading-aware score [m] of segments at distance `dist` [m] and heading gap `dyaw` [rad]."""
        return dist + HEADING_WEIGHT * dyaw + np.where(dyaw > math.pi / 2, AGAINST_PENALTY, 0.0)

    def kernel(self, pts: np.ndarray, idx: np.ndarray, headings: np.ndarray | None):
        """Exact (t [m], signed lateral [m], distance [m], score) of points (N, 2) against segments `idx`.

        Every output is (N, len(idx)); t is the distance along the segment of the nearest point on it,
        the lateral sign is + left of the segment's direction.
        """
        rx = pts[:, 0, None] - self.a[None, idx, 0]
        ry = pts[:, 1, None] - self.a[None, idx, 1]
        ux, uy = self.ux[idx], self.uy[idx]
        t = np.clip(rx * ux + ry * uy, 0.0, self.length[idx])
        fx, fy = rx - t * ux, ry - t * uy
        dist = np.sqrt(fx * fx + fy * fy)
        score = dist
        if headings is not None:
            score = self.score(dist, heading_gap(headings[:, None], self.yaw[None, idx]))
        return t, ux * fy - uy * fx, dist, score

    def nearest(
        self, pts: np.ndarray, headings: np.ndarray | None = None, allowed: np.ndarray | None = None, radius: float = 4.0
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Best segment per point (lowest score, ties to the lowest index) and its t, lateral offset, score.

        Args:
            pts: (N, 2) [m].
            headings: (N,) [rad] or None; scores add the heading terms when given.
            allowed: (M,) bool mask of the segments to search (default all).
            radius: [m] first prefilter radius.

        Returns:
            seg (N,) int, t (N,) [m] along it, signed distance (N,) [m] (left +), score (N,) (the distance
            without headings; inf where no segment is allowed).
        """
        n = len(pts)
        out = [np.zeros(n, int), np.zeros(n), np.zeros(n), np.full(n, np.inf)]
        todo = np.arange(n)
        r = radius
        while len(todo):
            p = pts[todo]
            full = not np.isfinite(r)
            if full:
                keep = np.ones(len(self.a), bool) if allowed is None else allowed
            else:
                qlo, qhi = p.min(axis=0) - r, p.max(axis=0) + r  # chunks off this box are > r from every point
                keep = np.all((self.hi >= qlo) & (self.lo <= qhi), axis=1)[self.chunk_of]
                if allowed is not None:
                    keep &= allowed
            idx = np.flatnonzero(keep)
            if len(idx):
                t, lat, dist, score = self.kernel(p, idx, None if headings is None else headings[todo])
                j = np.argmin(score, axis=1)
                k = np.arange(len(todo))
                best = score[k, j]
                done = np.ones(len(todo), bool) if full else best <= r
                sel = todo[done]
                out[0][sel], out[1][sel] = idx[j[done]], t[k[done], j[done]]
                out[2][sel] = np.sign(lat[k[done], j[done]] + 0.0) * dist[k[done], j[done]]
                out[3][sel] = best[done]
                todo = todo[~done]
            elif full:
                break
            r = np.inf if r > 200.0 else r * 4.0
        return out[0], out[1], out[2], out[3]

    def min_distance(self, pts: np.ndarray, radius: float = 4.0) -> np.ndarray:
        """(N,) distance [m] from each point to the nearest segment (inf with no segments)."""
        if len(self.a) == 0:
            return np.full(len(pts), np.inf)
        return self.nearest(pts, None, None, radius)[3]  # without headings the score is the distance

    def _grid(self, cell: float):
        got = self._grids.get(cell)
        if got is None:
            lo = np.floor(np.minimum(self.a, self.b) / cell).astype(int)
            hi = np.floor(np.maximum(self.a, self.b) / cell).astype(int)
            grid: dict[tuple[int, int], list[int]] = {}
            single = np.all(lo == hi, axis=1)
            keys, inverse = np.unique(lo[single], axis=0, return_inverse=True)
            ks = np.flatnonzero(single)
            order = np.argsort(inverse.ravel(), kind="stable")
            bounds = np.searchsorted(inverse.ravel()[order], np.arange(len(keys) + 1))
            for c, key in enumerate(keys):
                grid[(int(key[0]), int(key[1]))] = ks[order[bounds[c] : bounds[c + 1]]].tolist()
            for k in np.flatnonzero(~single):  # segments over several cells (long straights)
                for ix in range(lo[k, 0], hi[k, 0] + 1):
                    for iy in range(lo[k, 1], hi[k, 1] + 1):
                        grid.setdefault((ix, iy), []).append(int(k))
            got = self._grids[cell] = (grid, {})
        return got

    def local_nearest(
        self, x: np.ndarray, y: np.ndarray, headings: np.ndarray, cell: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Heading-aware best segment of many scattered poses among the segments of their 3 x 3 grid cells.

        A pose's best candidate is the global best (as `nearest` finds it) whenever its score is <= `cell`
        [m]: any segment scoring that low is within `cell` of the pose, inside its 3 x 3 cells.

        Args:
            x, y: (N,) [m] positions; headings: (N,) [rad].
            cell: grid cell size [m] (grids are built once per size).

        Returns:
            seg (N,) int best candidate (-1 without candidates), its distance (N,) [m], its score (N,)
            (inf without candidates), and the distance (N,) [m] to the closest candidate (inf without).
        """
        grid, near = self._grid(cell)
        cx, cy = np.floor(x / cell).astype(int).tolist(), np.floor(y / cell).astype(int).tolist()
        cands = []
        for ix, iy in zip(cx, cy):
            got = near.get((ix, iy))
            if got is None:
                parts = [grid.get((ix + dx, iy + dy), []) for dx in (-1, 0, 1) for dy in (-1, 0, 1)]
                got = near[(ix, iy)] = np.unique(np.array([k for p in parts for k in p], int))
            cands.append(got)
        n = len(cands)
        seg, dist_at, best, closest = np.full(n, -1), np.full(n, np.inf), np.full(n, np.inf), np.full(n, np.inf)
        sizes = np.array([len(c) for c in cands], int)
        if not sizes.sum():
            return seg, dist_at, best, closest
        idx = np.concatenate(cands)
        car = np.repeat(np.arange(n), sizes)
        rx, ry = x[car] - self.a[idx, 0], y[car] - self.a[idx, 1]
        ux, uy = self.ux[idx], self.uy[idx]
        t = np.clip(rx * ux + ry * uy, 0.0, self.length[idx])
        fx, fy = rx - t * ux, ry - t * uy
        dist = np.sqrt(fx * fx + fy * fy)
        score = self.score(dist, heading_gap(headings[car], self.yaw[idx]))
        some = sizes > 0
        st = (np.cumsum(sizes) - sizes)[some]
        low = np.minimum.reduceat(score, st)
        ties = np.flatnonzero(score == np.repeat(low, sizes[some]))
        j = ties[np.searchsorted(ties, st)]  # first minimum of each pose: the lowest segment index among ties
        seg[some], dist_at[some], best[some] = idx[j], dist[j], low
        closest[some] = np.minimum.reduceat(dist, st)
        return seg, dist_at, best, closest


# -------------------------------------------------------------------------------------------- footprints
def box_corners(x: float, y: float, yaw: float, half_length: float, half_width: float) -> np.ndarray:
    """(4, 2) [m] corners of a box centred at (x, y) with heading `yaw`: front-left first, counter-clockwise."""
    c, s = math.cos(yaw), math.sin(yaw)
    local = np.array([[half_length, half_width], [-half_length, half_width], [-half_length, -half_width],
                      [half_length, -half_width]])
    return local @ np.array([[c, s], [-s, c]]) + np.array([x, y])


def vehicle_corners(x: float, y: float, yaw: float, length: float, width: float, rear_overhang: float) -> np.ndarray:
    """(4, 2) [m] footprint corners of a vehicle whose pose is its rear-axle centre (see `box_corners`)."""
    ahead = 0.5 * length - rear_overhang  # rear axle to the box centre
    return box_corners(x + ahead * math.cos(yaw), y + ahead * math.sin(yaw), yaw, 0.5 * length, 0.5 * width)


# ---------------------------------------------------------------------------------------------- polygons
def convex_hull(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull (H, 2) of points (N, 2) (scipy's Qhull), starting at the lowest (x, y).

    Duplicate points count once; collinear points on an edge are not vertices. Fewer than 3 distinct points
    come back sorted.
    """
    pts = np.unique(np.asarray(points, dtype=float).reshape(-1, 2), axis=0)
    if len(pts) < 3:
        return pts
    v = pts[ConvexHull(pts).vertices]  # counter-clockwise in 2-D
    first = min(range(len(v)), key=lambda i: (v[i, 0], v[i, 1]))
    return np.roll(v, -first, axis=0)


def points_in_polygon(polygon: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N,) bool: the points (N, 2) lie inside or on the boundary of the polygon (K, 2) (shapely)."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    return shapely.intersects_xy(shapely.Polygon(polygon), pts[:, 0], pts[:, 1])


class PolygonSet:
    """Many polygons (K_i, 2) [m] with bounding boxes, for "inside any of them" queries (shapely, prepared)."""

    def __init__(self, polygons: list[np.ndarray]) -> None:
        self.polygons = [np.asarray(p, dtype=float) for p in polygons]
        self.lo = np.array([p.min(axis=0) for p in self.polygons]).reshape(-1, 2)
        self.hi = np.array([p.max(axis=0) for p in self.polygons]).reshape(-1, 2)
        self._shapes = [shapely.Polygon(p) for p in self.polygons]
        for g in self._shapes:
            shapely.prepare(g)

    def __len__(self) -> int:
        return len(self.polygons)

    def overlapping(self, lo: np.ndarray, hi: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Indices of the polygons whose bounding box meets the box [lo, hi] grown by `margin` [m]."""
        return np.flatnonzero(np.all((self.hi >= np.asarray(lo) - margin) & (self.lo <= np.asarray(hi) + margin), axis=1))

    def contains_any(self, points: np.ndarray, batch: int = 4096) -> np.ndarray:
        """(N,) bool: the point lies inside (or on the boundary of) some polygon."""
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        inside = np.zeros(len(pts), dtype=bool)
        for i in range(0, len(pts), batch):
            p = pts[i : i + batch]
            box = (
                (p[:, None, 0] >= self.lo[None, :, 0]) & (p[:, None, 0] <= self.hi[None, :, 0])
                & (p[:, None, 1] >= self.lo[None, :, 1]) & (p[:, None, 1] <= self.hi[None, :, 1])
            )
            hit = inside[i : i + batch]
            for k in np.flatnonzero(box.any(axis=0)):
                cand = box[:, k] & ~hit
                if cand.any():
                    hit[cand] = shapely.intersects_xy(self._shapes[k], p[cand, 0], p[cand, 1])
        return inside


    def nearest_inside(self, points: np.ndarray, margin: float = 0.05, search: float = 20.0) -> np.ndarray:
        """Points (N, 2) with each one outside every polygon moved to the nearest point of the polygons, `margin` [m]
        further inside along the move; points inside, or farther than `search` [m] from every polygon, stay."""
        pts = np.array(np.atleast_2d(points), dtype=float)
        for i in np.flatnonzero(~self.contains_any(pts)):
            p = pts[i]
            best, near = search, None
            for k in self.overlapping(p, p, search):
                q = np.asarray(shapely.ops.nearest_points(self._shapes[k].exterior, shapely.Point(p))[0].coords[0])
                d = float(np.hypot(*(q - p)))
                if d < best:
                    best, near = d, q
            if near is not None:
                step = (near - p) / max(best, 1e-9)
                inner = near + margin * step
                pts[i] = inner if self.contains_any(inner[None])[0] else near
        return pts


def convex_polygon_sdf(points: np.ndarray, polygons: list[np.ndarray], far: float = np.inf) -> np.ndarray:
    """Signed distance [m] of points (..., 2) to the nearest of some convex polygons: > 0 outside, < 0 inside.

    Vectorised numpy over all points at once (a raster of cell centres); a per-point shapely distance would
    be slower and would move the last bits of the cost maps built on it. `far` is the value with no polygons.
    """
    pts = np.asarray(points, dtype=float)
    best = np.full(pts.shape[:-1], far)
    for poly in polygons:
        a = np.asarray(poly, dtype=float)
        b = np.roll(a, -1, axis=0)
        e = b - a
        rel = pts[..., None, :] - a
        t = np.clip(np.sum(rel * e, -1) / np.maximum(np.sum(e * e, -1), 1e-12), 0.0, 1.0)
        dist = np.min(np.linalg.norm(rel - t[..., None] * e, axis=-1), axis=-1)
        cross = e[:, 0] * rel[..., 1] - e[:, 1] * rel[..., 0]
        inside = np.all(cross >= 0, axis=-1) | np.all(cross <= 0, axis=-1)
        best = np.minimum(best, np.where(inside, -dist, dist))
    return best


def segments_cross(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """Whether segments p0-p1 (K, 2) properly cross segments q0-q1 (E, 2): (K, E) bool.

    A proper crossing meets in one point interior to both (touching or collinear pieces do not cross), as
    shapely's `crosses`; written with orientation signs so all K x E pairs are one numpy expression.
    """

    def orient(a, b, c):
        return (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0])

    P0, P1 = np.asarray(p0)[:, None], np.asarray(p1)[:, None]
    Q0, Q1 = np.asarray(q0)[None], np.asarray(q1)[None]
    return (orient(P0, P1, Q0) * orient(P0, P1, Q1) < 0) & (orient(Q0, Q1, P0) * orient(Q0, Q1, P1) < 0)
