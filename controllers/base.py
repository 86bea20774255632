"""The shared driving core of the controllers: lane plans, IDM, pure pursuit, path queries.

The controller interface (`Observation` in, `Command` out) is `sim.control`; its names are re-exported here.
"""

from __future__ import annotations

import math
from bisect import bisect_left
from collections.abc import Callable

import numpy as np

from sim.car import CarParams
from sim.control import Controller, Observation
from sim.geometry import arc_length
from sim.lane_graph import dead_ends
from sim.lanemap import Lane, LaneMap
from sim.types import FRAME_DT, AgentKind, AgentState, Snapshot

DEFAULT_CAR = CarParams()
FRONT_OFFSET = DEFAULT_CAR.length - DEFAULT_CAR.rear_overhang  # [m] rear axle to front bumper
STANDING_CLEARANCE = 0.5 * DEFAULT_CAR.width + 0.7  # [m] path distance at which a standing pedestrian blocks
MAX_DECEL = 8.0  # [m/s^2] hardest braking any driver asks for (tyre limit is about 9.8)


def accel_pedal(accel: float, speed: float, params: CarParams = DEFAULT_CAR) -> float:
    """Pedal in [-1, 1] that gives longitudinal acceleration `accel` [m/s^2] at `speed` [m/s] (rigid-car model)."""
    r = params.wheel_radius
    if speed < 0.3 and accel <= 0.0:
        return -1.0  # hold still
    force = params.mass * accel + 4 * params.rolling_damping * max(speed, 0.0) / r / r
    if force >= 0:
        u = force * r / (2 * params.max_drive_torque)
    else:
        u = force * r / (4 * params.max_brake_torque)
    return float(min(max(u, -1.0), 1.0))


def pure_pursuit(me: AgentState, target: np.ndarray, wheelbase: float = DEFAULT_CAR.wheelbase) -> float:
    """Bicycle-model pure-pursuit steering angle [rad] from the rear axle towards a world point `target` [m]."""
    dx, dy = target[0] - me.x, target[1] - me.y
    c, s = math.cos(me.yaw), math.sin(me.yaw)
    lx, ly = c * dx + s * dy, -s * dx + c * dy
    ld2 = max(lx * lx + ly * ly, 1e-6)
    return math.atan(2.0 * wheelbase * ly / ld2)


def idm_accel(v: float, v0: float, gap: float, dv: float, a_max: float, b: float, t_gap: float, s0: float) -> float:
    """Intelligent Driver Model acceleration [m/s^2].

    Args:
        v: own speed [m/s]; v0: desired speed [m/s]; gap: bumper gap to the leader [m] (inf for none);
        dv: approach rate v - v_leader [m/s]; a_max: max acceleration [m/s^2]; b: comfortable decel [m/s^2];
        t_gap: desired time headway [s]; s0: standstill gap [m].
    """
    free = 1.0 - (max(v, 0.0) / max(v0, 0.1)) ** 4
    if not math.isfinite(gap):
        return a_max * free
    s_star = s0 + max(0.0, v * t_gap + v * dv / (2.0 * math.sqrt(a_max * b)))
    return max(a_max * (free - (s_star / max(gap, 0.1)) ** 2), -MAX_DECEL)


def ou_step(x: float, rng: np.random.Generator, sigma: float, tau: float, dt: float = FRAME_DT) -> float:
    """One exact step of an Ornstein-Uhlenbeck process with stationary std `sigma` and correlation time `tau` [s]."""
    rho = math.exp(-dt / tau)
    return rho * x + sigma * math.sqrt(1.0 - rho * rho) * float(rng.standard_normal())


class _LaneGeom:
    """Centre-line segments of one lane for fast single-lane projection near a known arc length (`s_hint`
    windows the search: what a driver following its lane needs every frame; `sim.geometry.SegmentIndex` is
    the map-wide nearest-segment index), with the smoothed curvature the speed choice reads."""

    def __init__(self, lane: Lane) -> None:
        self.pts = lane.centerline
        self.s = arc_length(self.pts)
        self.s_list = self.s.tolist()
        d = np.diff(self.pts, axis=0)
        self.seg_len = np.linalg.norm(d, axis=1)
        self.dir = d / self.seg_len[:, None]
        self.px, self.py = self.pts[:-1, 0].copy(), self.pts[:-1, 1].copy()  # segment starts, contiguous columns
        self.xs, self.ys = self.pts[:, 0].copy(), self.pts[:, 1].copy()  # the points' columns, contiguous
        self.dx, self.dy = self.dir[:, 0].copy(), self.dir[:, 1].copy()
        self.length = float(self.s[-1])
        # Unsigned curvature [1/m] at the points: heading change over arc length, smoothed over ~5 m.
        if len(self.pts) >= 3:
            h = np.unwrap(np.arctan2(self.dir[:, 1], self.dir[:, 0]))
            mid = 0.5 * (self.s[:-1] + self.s[1:])
            k = np.abs(np.diff(h)) / np.maximum(np.diff(mid), 1e-6)
            k = np.concatenate([k[:1], k, k[-1:]])  # interior points carry the turn between their segments
            kernel = min(len(k), max(1, int(round(5.0 / max(self.length / len(self.pts), 1e-6)))))
            self.kappa = np.convolve(k, np.ones(kernel) / kernel, mode="same") if kernel > 1 else k
        else:
            self.kappa = np.zeros(len(self.pts))

    def project(self, x: float, y: float, s_hint: float | None = None) -> tuple[float, float, float]:
        """Arc length s [m], signed lateral offset d [m] (left +) and distance [m] of a point.

        With `s_hint` [m] (the last known s) only segments from 20 m before to 40 m after it are searched,
        falling back to the whole lane when the point is not within 3 m of that window.
        """
        a, b = 0, len(self.seg_len)
        if s_hint is not None:
            a = max(bisect_left(self.s_list, s_hint - 20.0) - 1, 0)  # np.searchsorted (left), on a list: faster
            b = min(bisect_left(self.s_list, s_hint + 40.0) + 1, len(self.seg_len))
        rx, ry = x - self.px[a:b], y - self.py[a:b]  # the components of (x, y) - pts, as arrays
        dx, dy = self.dx[a:b], self.dy[a:b]
        t = np.minimum(np.maximum(rx * dx + ry * dy, 0.0), self.seg_len[a:b])
        ex, ey = rx - t * dx, ry - t * dy
        dist = ex * ex + ey * ey
        j = int(dist.argmin())
        if s_hint is not None and dist[j] > 9.0 and (a, b) != (0, len(self.seg_len)):
            return self.project(x, y)
        cross = dx[j] * ey[j] - dy[j] * ex[j]
        return float(self.s[a + j] + t[j]), math.copysign(math.sqrt(dist[j]), cross + 0.0), math.sqrt(dist[j])


class _GeomTable(dict):
    """lane id -> _LaneGeom of one map, built on first use."""

    def __init__(self, lanemap: LaneMap) -> None:
        super().__init__()
        self.lanemap = lanemap

    def __missing__(self, lane_id: int) -> _LaneGeom:
        g = self[lane_id] = _LaneGeom(self.lanemap.lane(lane_id))
        return g


def geom_table(lanemap: LaneMap) -> _GeomTable:
    """The lane-geometry table of a map (owned by the map: `LaneMap.derived`)."""
    return lanemap.derived("controllers.lane_geom", _GeomTable)


def lane_geom(lanemap: LaneMap, lane_id: int) -> _LaneGeom:
    """The cached geometry of a lane."""
    return geom_table(lanemap)[lane_id]


class LanePlan:
    """The lanes a car means to drive, starting with the one it is on, and its progress (s, d) along them.

    Successors at branches are picked by `choose(lane) -> lane_id | None`; the plan is extended to
    `horizon_m` metres ahead and records each branch decision so a new intention can replace it.
    """

    def __init__(self, lanemap: LaneMap, choose: Callable[[Lane], int | None], horizon_m: float = 90.0) -> None:
        self.map = lanemap
        self.geoms = geom_table(lanemap)
        self.choose = choose
        self.horizon_m = horizon_m
        self.lanes: list[int] = []
        self.s = 0.0  # [m] along lanes[0]
        self.d = 0.0  # [m] lateral offset from lanes[0]
        self.entered: list[int] = []  # every lane driven so far, in order
        self.tracking = False  # self.s is valid on lanes[0] (windowed projection)

    def start(self, me: AgentState) -> None:
        """Place the plan on the lane nearest to the pose of `me`."""
        lid = me.lane_id if me.lane_id >= 0 else self.map.locate(me.x, me.y, me.yaw, max_offset=1e9)
        self.lanes = [int(lid)]
        self.entered = [int(lid)]
        self.tracking = False
        self.update(me.x, me.y)

    def switch_to(self, lane_id: int, x: float, y: float) -> None:
        """Replace the current lane (a lane change) and re-plan from it."""
        self.lanes = [lane_id]
        self.entered.append(lane_id)
        self.tracking = False
        self.update(x, y)

    def extend(self) -> None:
        """Plan successors until `horizon_m` metres lie ahead (after a truncation, say)."""
        ahead = self.geoms[self.lanes[0]].length - self.s
        for lid in self.lanes[1:]:
            ahead += self.geoms[lid].length
        while ahead < self.horizon_m:
            nxt = self.choose(self.map.lane(self.lanes[-1]))
            if nxt is None:
                break
            self.lanes.append(nxt)
            ahead += self.geoms[nxt].length

    def update(self, x: float, y: float) -> None:
        """Advance along the plan to the position (x, y) [m] and extend it to the horizon."""
        while True:
            g = self.geoms[self.lanes[0]]
            s, d, dist = g.project(x, y, self.s if self.tracking else None)
            self.tracking = True
            if len(self.lanes) > 1 and s >= g.length - 1e-6:
                s1, d1, dist1 = self.geoms[self.lanes[1]].project(x, y)
                if dist1 <= dist + 0.5:
                    self.lanes.pop(0)
                    self.entered.append(self.lanes[0])
                    self.tracking = False
                    continue
            self.s, self.d = s, d
            break
        self.extend()

    def truncate_after(self, index: int) -> None:
        """Forget planned lanes after `index` (0 = the current lane), so they are chosen again."""
        del self.lanes[index + 1 :]

    def _pieces(self, length: float):
        """(geometry, offset along the path [m], start arc length on the lane [m]) of the lanes ahead."""
        offset = 0.0
        for i, lid in enumerate(self.lanes):
            g = self.geoms[lid]
            s0 = self.s if i == 0 else 0.0
            yield g, offset, s0
            offset += g.length - s0
            if offset >= length:
                return

    def path(self, length: float, step: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """Centre line ahead of the car: points (M, 2) [m] every `step` m from s, and their arc lengths (M,)."""
        pieces = list(self._pieces(length))
        total = min(length, pieces[-1][1] + pieces[-1][0].length - pieces[-1][2])
        q = np.arange(0.0, max(total, step) + 1e-9, step)
        out = np.empty((len(q), 2))
        kappa = np.zeros(len(q))
        # Each piece owns the points from its offset on up to the next piece's (q is sorted): a slice each.
        starts = q.searchsorted([off - 1e-9 for _, off, _ in pieces]).tolist() + [len(q)]
        for (g, off, s0), a, b in zip(pieces, starts, starts[1:]):
            if a < b:
                at = q[a:b] - off + s0
                out[a:b, 0] = np.interp(at, g.s, g.xs)
                out[a:b, 1] = np.interp(at, g.s, g.ys)
                kappa[a:b] = np.interp(at, g.s, g.kappa)
        self._path_kappa = (q, kappa)  # `curvature(q)` of this very q, computed along
        return out, q

    def curvature(self, q: np.ndarray) -> np.ndarray:
        """Unsigned lane curvature [1/m] at path arc lengths `q` [m] (as returned by `path`)."""
        cached = getattr(self, "_path_kappa", None)
        if cached is not None and cached[0] is q:
            return cached[1].copy()
        out = np.zeros(len(q))
        for g, off, s0 in self._pieces(float(q[-1]) if len(q) else 0.0):
            m = q >= off - 1e-9
            out[m] = np.interp(q[m] - off + s0, g.s, g.kappa)
        return out

    def ahead_m(self) -> float:
        """Planned distance ahead [m] (smaller than the horizon at a dead end)."""
        total = self.geoms[self.lanes[0]].length - self.s
        return total + sum(self.geoms[lid].length for lid in self.lanes[1:])


def project_on_path(pts: np.ndarray, q: np.ndarray, x: float, y: float) -> tuple[float, float]:
    """Arc length [m] along a path (points `pts`, arc lengths `q`) and unsigned lateral distance [m] of (x, y)."""
    d2 = (pts[:, 0] - x) ** 2 + (pts[:, 1] - y) ** 2
    j = int(d2.argmin())
    return float(q[j]), math.sqrt(float(d2[j]))


class _SnapshotArrays:
    """The agents of one snapshot as arrays, built once per snapshot for all drivers (`snapshot_arrays`)."""

    def __init__(self, snapshot: Snapshot) -> None:
        self.cars = [a for a in snapshot.agents if a.kind != AgentKind.PEDESTRIAN]
        self.car_id = np.array([a.agent_id for a in self.cars], dtype=int)
        self.car_x = np.array([a.x for a in self.cars], dtype=float)
        self.car_y = np.array([a.y for a in self.cars], dtype=float)
        self.car_speed = np.array([a.speed for a in self.cars], dtype=float)
        self.car_yaw = np.array([a.yaw for a in self.cars], dtype=float)
        self.peds = np.array([(a.x, a.y, a.yaw, a.speed) for a in snapshot.agents if a.kind == AgentKind.PEDESTRIAN],
                             dtype=float).reshape(-1, 4)


_RECENT_SNAPSHOTS: dict[int, tuple[Snapshot, _SnapshotArrays]] = {}  # id -> (snapshot, arrays), oldest first
_RECENT_MAX = 16  # every driver of a frame reads the same snapshot; a lagged human one of the last few


def snapshot_arrays(snapshot: Snapshot) -> _SnapshotArrays:
    """The arrays of `snapshot`, cached for the last few snapshots asked for (held, so their ids stay unique)."""
    got = _RECENT_SNAPSHOTS.get(id(snapshot))
    if got is None or got[0] is not snapshot:
        got = _RECENT_SNAPSHOTS[id(snapshot)] = (snapshot, _SnapshotArrays(snapshot))
        while len(_RECENT_SNAPSHOTS) > _RECENT_MAX:
            del _RECENT_SNAPSHOTS[next(iter(_RECENT_SNAPSHOTS))]
    return got[1]


def nearest_points(pts: np.ndarray, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`project_on_path` of many points at once: the index of the nearest path point (M, 2) to each point
    (x, y) (N,) and the squared distance [m^2] to it."""
    d2 = (pts[None, :, 0] - x[:, None]) ** 2 + (pts[None, :, 1] - y[:, None]) ** 2
    j = d2.argmin(axis=1) if len(x) else np.zeros(0, int)
    return j, d2[np.arange(len(x)), j]


def along_path(speed: float, yaw: float, pts: np.ndarray, q: np.ndarray, s: float) -> float:
    """Speed [m/s] along a path (points `pts`, arc lengths `q`) at arc length `s` of a car at `speed` heading `yaw`."""
    j = min(int(round(s / max(q[1] - q[0], 1e-6))), len(pts) - 2)
    hx, hy = pts[j + 1] - pts[j]
    return speed * (math.cos(yaw) * hx + math.sin(yaw) * hy) / max(math.hypot(hx, hy), 1e-9)


def _project_cars(arr: _SnapshotArrays, keep: np.ndarray, pts: np.ndarray, q: np.ndarray):
    """Indices (into arr.cars) of the kept cars with their `project_on_path` arc lengths and distances."""
    idx = keep.nonzero()[0]
    d2 = (pts[None, :, 0] - arr.car_x[idx, None]) ** 2 + (pts[None, :, 1] - arr.car_y[idx, None]) ** 2
    j = d2.argmin(axis=1) if len(idx) else np.zeros(0, int)
    return idx.tolist(), q[j].tolist(), np.sqrt(d2[np.arange(len(idx)), j]).tolist()


def cars_on_path(
    snapshot: Snapshot, me: AgentState, pts: np.ndarray, q: np.ndarray, half_width: float
) -> list[tuple[float, float, AgentState]]:
    """Cars whose rear axle lies on the path ahead: (arc length [m], speed along the path [m/s], state)."""
    out = []
    reach = q[-1] + 5.0
    arr = snapshot_arrays(snapshot)
    keep = (arr.car_id != me.agent_id) & ((arr.car_x - me.x) ** 2 + (arr.car_y - me.y) ** 2 <= reach * reach)
    for i, s, lat in zip(*_project_cars(arr, keep, pts, q)):
        if s <= 0.5 or lat > half_width:
            continue
        a = arr.cars[i]
        out.append((s, along_path(a.speed, a.yaw, pts, q, s), a))
    return out


def cars_converging(
    snapshot: Snapshot, me: AgentState, pts: np.ndarray, q: np.ndarray, half_width: float,
    horizon: tuple[float, ...] = (1.0, 2.0),
) -> list[tuple[float, float, AgentState]]:
    """Cars not on the path now whose constant-turn-rate prediction puts them on it ahead of this car.

    Catches merges (two connectors into one lane) and crossing traffic. Near-ties go to the lower agent id,
    so two cars merging side by side do not both yield or both go.

    Returns:
        (gap-equivalent arc length [m] = their predicted arc length minus this car's predicted travel,
        their speed along the path [m/s], state) per car.
    """
    out = []
    reach = q[-1]
    v = max(me.speed, 0.0)
    arr = snapshot_arrays(snapshot)
    keep = (arr.car_id != me.agent_id) & (arr.car_speed >= 0.5)
    keep &= (arr.car_x - me.x) ** 2 + (arr.car_y - me.y) ** 2 <= reach * reach
    for i, _, lat_now in zip(*_project_cars(arr, keep, pts, q)):
        if lat_now <= half_width:  # on the path already: cars_on_path handles it
            continue
        a = arr.cars[i]
        for t in horizon:
            yaw = a.yaw + a.yaw_rate * t
            px = a.x + a.speed * t * math.cos(0.5 * (a.yaw + yaw))
            py = a.y + a.speed * t * math.sin(0.5 * (a.yaw + yaw))
            s, lat = project_on_path(pts, q, px, py)
            if lat > half_width or s <= 0.5 or s >= q[-1] - 0.5:
                continue
            margin = -1.0 if a.agent_id < me.agent_id else 1.0
            if s - v * t > margin:
                out.append((s - v * t, max(along_path(a.speed, yaw, pts, q, s), 0.0), a))
            break
    return out


_PED_T = np.arange(0.0, 3.0 + 1e-9, 0.5)  # [s] look-ahead times of pedestrian_stop's default look_s


def pedestrian_stop(snapshot: Snapshot, pts: np.ndarray, q: np.ndarray, corridor: float,
                    look_s: float = 3.0) -> float:
    """Arc length [m] of the nearest pedestrian who is, or within `look_s` seconds will be, on the path; inf if none."""
    reach = q[-1] + look_s * 2.0
    x0, y0 = pts[0]
    peds = snapshot_arrays(snapshot).peds
    st = peds[(peds[:, 0] - x0) ** 2 + (peds[:, 1] - y0) ** 2 < reach * reach]
    if not len(st):
        return math.inf
    t = _PED_T if look_s == 3.0 else np.arange(0.0, look_s + 1e-9, 0.5)
    px = st[:, 0:1] + t[None] * (st[:, 3:4] * np.cos(st[:, 2:3]))  # (P, K) predicted positions, walking straight
    py = st[:, 1:2] + t[None] * (st[:, 3:4] * np.sin(st[:, 2:3]))
    d2 = (px[..., None] - pts[:, 0]) ** 2 + (py[..., None] - pts[:, 1]) ** 2  # (P, K, M)
    j = d2.argmin(axis=2)
    # A walking pedestrian blocks within `corridor`; one standing still (e.g. waiting on the kerb at a
    # corner the path sweeps past) only when it is in the way of the car body itself.
    c = np.where(st[:, 3:4] > 0.05, corridor, min(corridor, STANDING_CLEARANCE))
    on = (d2.min(axis=2) < c * c) & (q[j] > 0.0) & (q[j] < q[-1] - 1.0)  # d2 at j
    return float(q[j][on].min()) if on.any() else math.inf


__all__ = ["Controller", "Observation", "dead_ends"]  # re-exported from sim (the interface lives there)
