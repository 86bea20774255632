"""The traffic queries of many drivers at once: cars on or converging onto each driver's path, and the
nearest pedestrian stop, for all drivers that perceive the same snapshot in one array pass.

Each driver's answer equals `controllers.base.cars_on_path`, `cars_converging` and `pedestrian_stop` on its
own path (the same elementwise arithmetic; the paths are padded to a common length with far points).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from controllers.base import _PED_T, STANDING_CLEARANCE, snapshot_arrays
from sim.types import AgentState, Snapshot

Path = tuple[np.ndarray, np.ndarray]  # points (M, 2) [m] and their arc lengths (M,) [m], as `LanePlan.path`
Hits = list[tuple[float, float, AgentState]]  # (arc length [m], speed along the path [m/s], state) per car


def _padded(paths: Sequence[Path]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Path x, y (D, M) padded with +inf (never nearest), arc lengths (D, M) padded with the last, lengths (D,)."""
    m = max(len(q) for _, q in paths)
    px, py, pq = np.full((len(paths), m), np.inf), np.full((len(paths), m), np.inf), np.empty((len(paths), m))
    for k, (pts, q) in enumerate(paths):
        px[k, : len(q)], py[k, : len(q)], pq[k, : len(q)], pq[k, len(q) :] = pts[:, 0], pts[:, 1], q, q[-1]
    return px, py, pq


def _along(speed: float, yaw: float, pts: np.ndarray, q: np.ndarray, s: float) -> float:
    """Speed [m/s] along the path at arc length `s` of a car driving at `speed` with heading `yaw`."""
    j = min(int(round(s / max(q[1] - q[0], 1e-6))), len(pts) - 2)
    hx, hy = pts[j + 1] - pts[j]
    return speed * (math.cos(yaw) * hx + math.sin(yaw) * hy) / max(math.hypot(hx, hy), 1e-9)


def traffic_many(snapshot: Snapshot, mes: Sequence[AgentState], paths: Sequence[Path], half_width: float,
                 horizon: tuple[float, ...] = (1.0, 2.0)) -> list[tuple[Hits, Hits]]:
    """(`cars_on_path`, `cars_converging`) of each driver `mes[k]` on its path `paths[k]`."""
    arr = snapshot_arrays(snapshot)
    out: list[tuple[Hits, Hits]] = [([], []) for _ in mes]
    if not len(mes) or not len(arr.cars):
        return out
    px, py, pq = _padded(paths)
    d2 = (px[:, None, :] - arr.car_x[None, :, None]) ** 2 + (py[:, None, :] - arr.car_y[None, :, None]) ** 2
    j = np.argmin(d2, axis=2)  # (D, N) nearest path point of every car on every path
    lat = np.sqrt(np.take_along_axis(d2, j[..., None], axis=2)[..., 0])
    s_all = np.take_along_axis(pq, j, axis=1)
    me_x, me_y = np.array([m.x for m in mes]), np.array([m.y for m in mes])
    near2 = (arr.car_x[None, :] - me_x[:, None]) ** 2 + (arr.car_y[None, :] - me_y[:, None]) ** 2
    other = arr.car_id[None, :] != np.array([m.agent_id for m in mes])[:, None]
    reach = np.array([q[-1] for _, q in paths])
    reach_on = reach + 5.0
    on = other & (near2 <= (reach_on * reach_on)[:, None]) & (s_all > 0.5) & (lat <= half_width)
    for k, i in zip(*np.nonzero(on)):
        a, s = arr.cars[i], float(s_all[k, i])
        pts, q = paths[k]
        out[k][0].append((s, _along(a.speed, a.yaw, pts, q, s), a))
    cand = other & (arr.car_speed >= 0.5)[None, :] & (near2 <= (reach * reach)[:, None]) & (lat > half_width)
    ks, cs = np.nonzero(cand)
    if not len(ks) or not horizon:
        return out
    # Constant-turn-rate predictions of the candidate cars (each car's own, whichever path it is tested on).
    pred: dict[int, tuple[list[float], list[float], list[float]]] = {}
    for i in sorted(set(cs.tolist())):
        a = arr.cars[i]
        yaws = [a.yaw + a.yaw_rate * t for t in horizon]
        pred[i] = ([a.x + a.speed * t * math.cos(0.5 * (a.yaw + y)) for t, y in zip(horizon, yaws)],
                   [a.y + a.speed * t * math.sin(0.5 * (a.yaw + y)) for t, y in zip(horizon, yaws)], yaws)
    qx = np.array([pred[i][0] for i in cs.tolist()])  # (P, H) for the (driver, car) pairs
    qy = np.array([pred[i][1] for i in cs.tolist()])
    e2 = (px[ks][:, None, :] - qx[..., None]) ** 2 + (py[ks][:, None, :] - qy[..., None]) ** 2  # (P, H, M)
    jp = np.argmin(e2, axis=2)
    latp = np.sqrt(np.take_along_axis(e2, jp[..., None], axis=2)[..., 0])
    sp = np.take_along_axis(pq[ks], jp, axis=1)
    fits = ~((latp > half_width) | (sp <= 0.5) | (sp >= (reach[ks] - 0.5)[:, None]))
    for n in np.flatnonzero(fits.any(axis=1)).tolist():
        k, i = int(ks[n]), int(cs[n])
        h = int(np.argmax(fits[n]))  # the first horizon at which the car is on the path decides
        me, a, t, s = mes[k], arr.cars[i], horizon[h], float(sp[n, h])
        v = max(me.speed, 0.0)
        margin = -1.0 if a.agent_id < me.agent_id else 1.0
        if s - v * t > margin:
            pts, q = paths[k]
            along = _along(a.speed, pred[i][2][h], pts, q, s)
            out[k][1].append((s - v * t, max(along, 0.0), a))
    return out


def pedestrian_stop_many(snapshot: Snapshot, paths: Sequence[Path], corridor: float) -> list[float]:
    """`pedestrian_stop` (look-ahead 3 s) on each path: arc length [m] of the nearest blocking pedestrian, or inf."""
    peds = snapshot_arrays(snapshot).peds
    if not len(peds) or not len(paths):
        return [math.inf] * len(paths)
    reach = np.array([q[-1] for _, q in paths]) + 3.0 * 2.0
    x0, y0 = np.array([pts[0, 0] for pts, _ in paths]), np.array([pts[0, 1] for pts, _ in paths])
    close = (peds[None, :, 0] - x0[:, None]) ** 2 + (peds[None, :, 1] - y0[:, None]) ** 2 < (reach * reach)[:, None]
    if not close.any():
        return [math.inf] * len(paths)
    ks, ps = np.nonzero(close)  # the (path, pedestrian) pairs within reach
    t = _PED_T
    wx = peds[:, 0:1] + t[None] * (peds[:, 3:4] * np.cos(peds[:, 2:3]))  # (P, K) predicted positions
    wy = peds[:, 1:2] + t[None] * (peds[:, 3:4] * np.sin(peds[:, 2:3]))
    px, py, pq = _padded(paths)
    d2 = (wx[ps][..., None] - px[ks][:, None, :]) ** 2 + (wy[ps][..., None] - py[ks][:, None, :]) ** 2  # (n, K, M)
    j = np.argmin(d2, axis=2)  # (n, K)
    c = np.where(peds[ps, 3:4] > 0.05, corridor, min(corridor, STANDING_CLEARANCE))  # (n, 1)
    sj = np.take_along_axis(pq[ks], j, axis=1)  # arc lengths there
    last = np.array([q[-1] for _, q in paths])[ks, None]
    on = (np.take_along_axis(d2, j[..., None], axis=2)[..., 0] < c * c) & (sj > 0.0) & (sj < last - 1.0)
    best = np.where(on, sj, np.inf).min(axis=1)  # per pair
    out = np.full(len(paths), np.inf)
    np.minimum.at(out, ks, best)
    return out.tolist()


def curve_braking_many(qs: Sequence[np.ndarray], kappas: Sequence[np.ndarray], limits: Sequence[np.ndarray],
                       lat_accels: Sequence[float], speeds: Sequence[float]) -> list[float]:
    """The largest deceleration [m/s^2] b_req = (v^2 - v_ok^2) / (2 max(q, 2)) along each path (arc lengths q,
    curvature kappa [1/m], speed limits [m/s]) to be at v_ok = min(sqrt(lat_accel / kappa), limit) there."""
    if not len(qs):
        return []
    m = max(len(q) for q in qs)
    q2, kap, lim = np.full((len(qs), m), 2.0), np.ones((len(qs), m)), np.full((len(qs), m), np.inf)
    for k, (q, ka, li) in enumerate(zip(qs, kappas, limits)):
        q2[k, : len(q)], kap[k, : len(q)], lim[k, : len(q)] = q, ka, li
    lat, v = np.array(lat_accels, float)[:, None], np.array(speeds, float)[:, None]
    v_ok = np.minimum(np.sqrt(lat / np.maximum(kap, 1e-6)), lim)
    b_req = (v * v - v_ok**2) / (2.0 * np.maximum(q2, 2.0))
    b_req[np.arange(m)[None, :] >= np.array([len(q) for q in qs])[:, None]] = -np.inf  # the padding
    return b_req.max(axis=1).tolist()
