"""The traffic queries of many drivers at once: cars on or converging onto each driver's path, the nearest
pedestrian stop and the braking curves ask for, for all drivers that perceive the same snapshot in one array
pass; and `act_many`, the autopilots' frame with them.

Each driver's answer equals `controllers.base.cars_on_path`, `cars_converging` and `pedestrian_stop` on its
own path (the same elementwise arithmetic; the paths are padded to a common length with far points).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from controllers.base import (
    _PED_T,
    STANDING_CLEARANCE,
    Observation,
    accel_pedal,
    along_path,
    cars_converging,
    cars_on_path,
    pedestrian_stop,
    snapshot_arrays,
)
from sim.types import AgentState, Command, Snapshot

Path = tuple[np.ndarray, np.ndarray]  # points (M, 2) [m] and their arc lengths (M,) [m], as `LanePlan.path`
Hits = list[tuple[float, float, AgentState]]  # (arc length [m], speed along the path [m/s], state) per car


class PathBatch:
    """D paths padded to a common length M: x, y (D, M) [m] with +inf after each path's end (never nearest),
    arc lengths q (D, M) [m] with each path's last value, `valid` (D, M) the real points, `last` (D,) [m]."""

    def __init__(self, paths: Sequence[Path]) -> None:
        self.paths = list(paths)
        self.lens = np.array([len(q) for _, q in self.paths], int)
        m = int(self.lens.max()) if len(self.paths) else 0
        self.valid = np.arange(m)[None, :] < self.lens[:, None]
        pts = np.concatenate([p for p, _ in self.paths]) if self.paths else np.zeros((0, 2))
        qs = np.concatenate([q for _, q in self.paths]) if self.paths else np.zeros(0)
        self.x, self.y = np.full(self.valid.shape, np.inf), np.full(self.valid.shape, np.inf)
        self.x[self.valid], self.y[self.valid] = pts[:, 0], pts[:, 1]  # row-major fill: path after path
        self.last = qs[np.cumsum(self.lens) - 1] if self.paths else np.zeros(0)
        self.q = np.repeat(self.last[:, None], m, axis=1)
        self.q[self.valid] = qs
        self.rows = np.arange(len(self.paths))[:, None]

    def __len__(self) -> int:
        return len(self.paths)

    def take(self, rows: Sequence[int]) -> PathBatch:
        """The batch of the paths `rows` (in that order), padded as this one."""
        if list(rows) == list(range(len(self.paths))):
            return self
        sub = object.__new__(PathBatch)
        r = np.asarray(rows, int)
        sub.paths, sub.lens, sub.valid = [self.paths[i] for i in r], self.lens[r], self.valid[r]
        sub.x, sub.y, sub.q, sub.last = self.x[r], self.y[r], self.q[r], self.last[r]
        sub.rows = np.arange(len(r))[:, None]
        return sub


def traffic_many(snapshot: Snapshot, mes: Sequence[AgentState], batch: PathBatch, half_width: float,
                 horizon: tuple[float, ...] = (1.0, 2.0)) -> list[tuple[Hits, Hits]]:
    """(`cars_on_path`, `cars_converging`) of each driver `mes[k]` on its path `batch.paths[k]`."""
    arr = snapshot_arrays(snapshot)
    out: list[tuple[Hits, Hits]] = [([], []) for _ in mes]
    if not len(mes) or not len(arr.cars):
        return out
    me = np.array([(m.x, m.y, m.agent_id) for m in mes])
    near2 = (arr.car_x[None, :] - me[:, 0:1]) ** 2 + (arr.car_y[None, :] - me[:, 1:2]) ** 2  # (D, N)
    reach_on = batch.last + 5.0
    ks, cs = ((arr.car_id[None, :] != me[:, 2:3]) & (near2 <= (reach_on * reach_on)[:, None])).nonzero()
    if not len(ks):
        return out
    # The (driver, car) pairs within reach, row-major: each driver's cars in snapshot order.
    d2 = (batch.x[ks] - arr.car_x[cs, None]) ** 2 + (batch.y[ks] - arr.car_y[cs, None]) ** 2  # (P, M)
    s_all = batch.q[ks, d2.argmin(axis=1)]  # arc length of each pair's nearest path point
    lat = np.sqrt(d2.min(axis=1))  # the distance to it
    for n in ((s_all > 0.5) & (lat <= half_width)).nonzero()[0].tolist():
        k, i = int(ks[n]), int(cs[n])
        a, s = arr.cars[i], float(s_all[n])
        pts, q = batch.paths[k]
        out[k][0].append((s, along_path(a.speed, a.yaw, pts, q, s), a))
    reach2 = batch.last * batch.last
    cand = (arr.car_speed[cs] >= 0.5) & (near2[ks, cs] <= reach2[ks]) & (lat > half_width)
    ks, cs = ks[cand], cs[cand]
    if not len(ks) or not horizon:
        return out
    # Constant-turn-rate predictions of the candidate cars (each car's own, whichever path it is tested on).
    cars = sorted(set(cs.tolist()))
    row = np.zeros(len(arr.cars), int)
    row[cars] = np.arange(len(cars))
    wx, wy, wyaw = [], [], []
    for i in cars:
        a = arr.cars[i]
        yaws = [a.yaw + a.yaw_rate * t for t in horizon]
        wx.append([a.x + a.speed * t * math.cos(0.5 * (a.yaw + y)) for t, y in zip(horizon, yaws)])
        wy.append([a.y + a.speed * t * math.sin(0.5 * (a.yaw + y)) for t, y in zip(horizon, yaws)])
        wyaw.append(yaws)
    qx, qy = np.array(wx)[row[cs]], np.array(wy)[row[cs]]  # (P, H) for the (driver, car) pairs
    e2 = (batch.x[ks][:, None, :] - qx[..., None]) ** 2 + (batch.y[ks][:, None, :] - qy[..., None]) ** 2  # (P, H, M)
    sp = batch.q[ks[:, None], e2.argmin(axis=2)]
    latp = np.sqrt(e2.min(axis=2))
    fits = ~((latp > half_width) | (sp <= 0.5) | (sp >= (batch.last[ks] - 0.5)[:, None]))
    for n in fits.any(axis=1).nonzero()[0].tolist():
        k, i = int(ks[n]), int(cs[n])
        h = int(fits[n].argmax())  # the first horizon at which the car is on the path decides
        me_k, a, t, s = mes[k], arr.cars[i], horizon[h], float(sp[n, h])
        v = max(me_k.speed, 0.0)
        margin = -1.0 if a.agent_id < me_k.agent_id else 1.0
        if s - v * t > margin:
            pts, q = batch.paths[k]
            along = along_path(a.speed, wyaw[row[i]][h], pts, q, s)
            out[k][1].append((s - v * t, max(along, 0.0), a))
    return out


def pedestrian_stop_many(snapshot: Snapshot, batch: PathBatch, corridor: float) -> list[float]:
    """`pedestrian_stop` (look-ahead 3 s) on each path: arc length [m] of the nearest blocking pedestrian, or inf."""
    peds = snapshot_arrays(snapshot).peds
    if not len(peds) or not len(batch):
        return [math.inf] * len(batch)
    reach = batch.last + 3.0 * 2.0
    x0, y0 = batch.x[:, 0], batch.y[:, 0]
    close = (peds[None, :, 0] - x0[:, None]) ** 2 + (peds[None, :, 1] - y0[:, None]) ** 2 < (reach * reach)[:, None]
    ks, ps = close.nonzero()  # the (path, pedestrian) pairs within reach
    if not len(ks):
        return [math.inf] * len(batch)
    t = _PED_T
    wx = peds[:, 0:1] + t[None] * (peds[:, 3:4] * np.cos(peds[:, 2:3]))  # (P, K) predicted positions
    wy = peds[:, 1:2] + t[None] * (peds[:, 3:4] * np.sin(peds[:, 2:3]))
    d2 = (wx[ps][..., None] - batch.x[ks][:, None, :]) ** 2 + (wy[ps][..., None] - batch.y[ks][:, None, :]) ** 2
    sj = batch.q[ks[:, None], d2.argmin(axis=2)]  # (n, K) arc lengths of the nearest points
    c = np.where(peds[ps, 3:4] > 0.05, corridor, min(corridor, STANDING_CLEARANCE))  # (n, 1)
    on = (d2.min(axis=2) < c * c) & (sj > 0.0) & (sj < batch.last[ks, None] - 1.0)
    out = np.full(len(batch), np.inf)
    np.minimum.at(out, ks, np.where(on, sj, np.inf).min(axis=1))
    return out.tolist()


def curve_braking_many(batch: PathBatch, kappas: Sequence[np.ndarray], limits: Sequence[np.ndarray],
                       lat_accels: Sequence[float], speeds: Sequence[float]) -> list[float]:
    """The largest deceleration [m/s^2] b_req = (v^2 - v_ok^2) / (2 max(q, 2)) along each path (curvature kappa
    [1/m] and speed limits [m/s] at its arc lengths q) to be at v_ok = min(sqrt(lat_accel / kappa), limit) there."""
    if not len(batch):
        return []
    kap, lim = np.ones(batch.valid.shape), np.full(batch.valid.shape, np.inf)
    kap[batch.valid], lim[batch.valid] = np.concatenate(kappas), np.concatenate(limits)
    lat, v = np.array(lat_accels, float)[:, None], np.array(speeds, float)[:, None]
    v_ok = np.minimum(np.sqrt(lat / np.maximum(kap, 1e-6)), lim)
    b_req = (v * v - v_ok**2) / (2.0 * np.maximum(batch.q, 2.0))
    b_req[~batch.valid] = -np.inf  # the padding
    return b_req.max(axis=1).tolist()


def act_many(drivers: Sequence, observations: Sequence[Observation]) -> list[Command]:
    """`Autopilot.act` of many autopilots (any subclass) at once, each with its own observation.

    Each driver plans and steers, then the traffic queries of all drivers that perceive the same
    snapshot run in one batch (`controllers.traffic`), then each picks its acceleration: the same
    commands as one `act` after another.
    """
    begun = [d._begin(o) for d, o in zip(drivers, observations)]
    groups: dict[int, list[int]] = {}  # id of the perceived snapshot -> drivers (not braking hard)
    percepts = {}
    for k, (d, o, b) in enumerate(zip(drivers, observations, begun)):
        if not b[5]:
            percept = d._perceive(o.snapshot)
            percepts[id(percept)] = percept
            groups.setdefault(id(percept), []).append(k)
    ks = [k for ks in groups.values() for k in ks]  # every driver not braking hard
    batch = PathBatch([(begun[k][2], begun[k][3]) for k in ks])
    curves = curve_braking_many(batch, [drivers[k].plan.curvature(begun[k][3]) for k in ks],
                                [drivers[k]._limits_along(begun[k][3]) for k in ks],
                                [drivers[k].params.lat_accel for k in ks], [begun[k][1] for k in ks])
    traffic: dict[int, tuple] = {}
    row = {k: n for n, k in enumerate(ks)}
    for key, group in groups.items():
        percept = percepts[key]
        if len(group) == 1:  # one driver (e.g. a lagged human): the single-path queries cost less
            me, _, pts, q, _, _ = begun[group[0]]
            cars = cars_on_path(percept, me, pts, q, 1.7) + cars_converging(percept, me, pts, q, 1.7)
            traffic[group[0]] = (cars, pedestrian_stop(percept, pts, q, corridor=2.6), curves[row[group[0]]])
            continue
        sub = batch.take([row[k] for k in group])
        cars = traffic_many(percept, [begun[k][0] for k in group], sub, half_width=1.7)
        peds = pedestrian_stop_many(percept, sub, corridor=2.6)
        traffic.update({k: (c[0] + c[1], s_ped, curves[row[k]]) for k, c, s_ped in zip(group, cars, peds)})
    out = []
    for k, (d, o, (me, v, pts, q, steer, braking)) in enumerate(zip(drivers, observations, begun)):
        if braking:
            out.append(Command(steer=steer, pedal=-1.0))
        else:
            out.append(Command(steer=steer, pedal=accel_pedal(d._accel(o, me, pts, q, traffic[k]), v)))
    return out
