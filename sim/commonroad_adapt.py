"""commonroad-io's `Scenario` -> our `LaneMap`, `Track`s and static footprints (conventions: `sim.commonroad`).

Each element that cannot be used is skipped or defaulted with a `LoadWarning` through `warn`.
"""

from __future__ import annotations

import math

import numpy as np

from sim.commonroad_model import Track
from sim.commonroad_read import Warn
from sim.lanemap import Lane, LaneMap, StopLine, TrafficLight, arc_length
from sim.types import BoundaryType, Policy

DEFAULT_SPEED_LIMIT = 13.9  # [m/s] lanelets without a limit (50 km/h)
HIGHWAY_SPEED_LIMIT = 29.06  # [m/s] ... in scenarios tagged highway/interstate (65 mph)
TURN_THRESHOLD_DEG = 30.0  # [deg] heading change that makes a successor a turn
SPEED_SIGN_IDS = ("R2-1", "274", "MAX_SPEED")
_SOLID = ("solid", "broad_solid", "solid_solid", "curb", "lowered_curb")
_BROKEN = ("dashed", "broad_dashed", "dashed_dashed")


def _lanelet(lid: int) -> str:
    return f'<lanelet id="{lid}">'


def _marking(value: str, has_neighbour: bool, connector: bool) -> BoundaryType:
    """solid kinds and curbs SOLID, dashed kinds BROKEN, no_marking NONE; unknown and mixed (solid_dashed)
    BROKEN towards a same-direction neighbour, NONE on an intersection connector, else SOLID (a road edge)."""
    if value in _SOLID:
        return BoundaryType.SOLID
    if value in _BROKEN:
        return BoundaryType.BROKEN
    if value == "no_marking":
        return BoundaryType.NONE
    if connector:
        return BoundaryType.NONE
    return BoundaryType.BROKEN if has_neighbour else BoundaryType.SOLID


def _heading_end(poly: np.ndarray) -> float:
    d = poly[-1] - poly[-2]
    return math.atan2(d[1], d[0])


def _arc_position(poly: np.ndarray, p: np.ndarray) -> float:
    """Arc length [m] of the point of `poly` nearest to `p`."""
    a, d = poly[:-1], np.diff(poly, axis=0)
    t = np.clip(np.einsum("mk,mk->m", p - a, d) / np.maximum(np.einsum("mk,mk->m", d, d), 1e-12), 0.0, 1.0)
    k = int(np.argmin(np.linalg.norm(a + t[:, None] * d - p, axis=1)))
    return float(arc_length(poly)[k] + t[k] * np.linalg.norm(d[k]))


def lights(net, dt: float, warn: Warn) -> tuple[list[TrafficLight], dict[int, int]]:
    """Usable lights (light_id 0.. in file order) and {CommonRoad id: light_id}; a cycle is rotated to start
    at green (yellow -> amber, red and redYellow -> red); one without green or out of order is skipped."""
    out, index = [], {}
    order = {"green": 0, "yellow": 1, "red": 2, "redYellow": 2}
    for tl in net.traffic_lights:
        tag = f'<trafficLight id="{tl.traffic_light_id}">'
        cyc = tl.traffic_light_cycle
        phases = [(int(ce.duration), ce.state.value) for ce in (cyc.cycle_elements or [])] if cyc is not None else []
        g0 = next((i for i, (_, col) in enumerate(phases) if col == "green"), None)
        if g0 is None or any(d <= 0 for d, _ in phases):
            warn("unusable traffic light", tag, f"cycle {phases}; expected green, yellow and red durations > 0; "
                 "light skipped (its stop lines stay, uncontrolled)")
            continue
        dur, stage, ok = [0, 0, 0], 0, True
        for d, col in phases[g0:] + phases[:g0]:
            if col not in order or order[col] < stage:
                ok = False
                break
            stage = order[col]
            dur[stage] += d
        if not ok:
            warn("unusable traffic light", tag, f"cycle colours {[c for _, c in phases]} out of order; expected "
                 "green, yellow, red (redYellow); light skipped (its stop lines stay, uncontrolled)")
            continue
        before = sum(d for d, _ in phases[:g0])
        pos = np.asarray(tl.position, dtype=float).reshape(-1)
        index[tl.traffic_light_id] = len(out)
        out.append(TrafficLight(
            light_id=len(out),
            position=(float(pos[0]), float(pos[1])) if len(pos) >= 2 and np.all(np.isfinite(pos[:2])) else (0.0, 0.0),
            green_s=dur[0] * dt, amber_s=dur[1] * dt, red_s=dur[2] * dt,
            offset_s=(-(int(cyc.time_offset or 0) + before) * dt) % (sum(dur) * dt),
        ))
    return out, index


def _speed_signs(net, warn: Warn) -> dict[int, float]:
    out = {}
    for s in net.traffic_signs:
        for el in s.traffic_sign_elements:
            if el.traffic_sign_element_id.value not in SPEED_SIGN_IDS and el.traffic_sign_element_id.name != "MAX_SPEED":
                continue
            try:
                val = float(el.additional_values[0])
            except (IndexError, TypeError, ValueError):
                val = math.nan
            if val > 0 and math.isfinite(val):
                out[s.traffic_sign_id] = val
            else:
                warn("bad speed limit", f'<trafficSign id="{s.traffic_sign_id}">',
                     f"speed limit {el.additional_values!r}; expected a finite value > 0 [m/s]; sign ignored")
    return out


def lanemap(sc, dt: float, name: str, warn: Warn) -> tuple[LaneMap, tuple[int, ...]]:
    """The lanelet network as a LaneMap, and the CommonRoad id of each light by light_id."""
    net = sc.lanelet_network
    tags = {t.value for t in (sc.tags or ())}
    default = HIGHWAY_SPEED_LIMIT if tags & {"highway", "interstate"} else DEFAULT_SPEED_LIMIT
    tls, light_index = lights(net, dt, warn)
    sign_speed = _speed_signs(net, warn)
    connectors, turns = {}, {}  # connector lanelet -> intersection id; (incoming, connector) -> policy
    for inter in net.intersections:
        for inc in inter.incomings:
            for attr, pol in (("outgoing_right", Policy.TURN_RIGHT), ("outgoing_straight", Policy.FORWARD),
                              ("outgoing_left", Policy.TURN_LEFT)):
                for ref in getattr(inc, attr, None) or ():
                    connectors[ref] = inter.intersection_id
                    for il in inc.incoming_lanelets or ():
                        turns[(il, ref)] = pol
    usable = {}
    for la in net.lanelets:
        try:
            Lane(la.lanelet_id, la.center_vertices, la.left_vertices, la.right_vertices)
        except ValueError as exc:
            warn("degenerate lanelet", _lanelet(la.lanelet_id), f"{exc}; lanelet skipped")
            continue
        usable[la.lanelet_id] = la
    if not usable:
        raise ValueError("has no usable <lanelet>; expected at least one lanelet with two distinct bound points")

    def ref(la, what: str, rid):
        if rid is None or rid in usable:
            return rid
        warn("dangling reference", _lanelet(la.lanelet_id), f"<{what} ref=\"{rid}\"> names no usable lanelet; dropped")
        return None

    lanes, stop_lines, lane_lights = [], [], {}
    for lid, la in usable.items():
        ln = ref(la, "adjacentLeft", la.adj_left) if la.adj_left_same_direction else None
        rn = ref(la, "adjacentRight", la.adj_right) if la.adj_right_same_direction else None
        succ, pols = [], []
        for s in la.successor or ():
            if ref(la, "successor", s) is None:
                continue
            dh = math.degrees(math.remainder(_heading_end(usable[s].center_vertices) - _heading_end(la.center_vertices),
                                             2 * math.pi))
            by_heading = Policy.TURN_LEFT if dh > TURN_THRESHOLD_DEG else Policy.TURN_RIGHT if dh < -TURN_THRESHOLD_DEG else Policy.FORWARD
            succ.append(s)
            pols.append(turns.get((lid, s), by_heading))
        limits = [sign_speed[r] for r in sorted(la.traffic_signs or ()) if r in sign_speed]
        if not limits:
            warn("missing speed limit", _lanelet(lid), f"no speed limit; {default} m/s assumed"
                 + (" (scenario tagged highway)" if default == HIGHWAY_SPEED_LIMIT else ""))
        lane = Lane(
            lane_id=lid, centerline=la.center_vertices, left=la.left_vertices, right=la.right_vertices,
            left_type=_marking(la.line_marking_left_vertices.value, ln is not None, lid in connectors),
            right_type=_marking(la.line_marking_right_vertices.value, rn is not None, lid in connectors),
            speed_limit=min(limits) if limits else default, successors=tuple(succ), successor_policies=tuple(pols),
            left_neighbor=ln, right_neighbor=rn, intersection_id=connectors.get(lid, -1),
        )
        lanes.append(lane)
        sl = la.stop_line
        refs = sorted((sl.traffic_light_ref if sl is not None else None) or la.traffic_lights or ())
        if sl is None and not refs:
            continue
        ids = [light_index[r] for r in refs if r in light_index]
        for r in refs:
            if r not in light_index and r not in {t.traffic_light_id for t in net.traffic_lights}:
                warn("dangling reference", _lanelet(lid), f"<trafficLightRef ref=\"{r}\"> names no <trafficLight>; dropped")
        if sl is not None and sl.start is not None and sl.end is not None:
            p0, p1 = np.asarray(sl.start, dtype=float), np.asarray(sl.end, dtype=float)
            s_at = _arc_position(lane.centerline, 0.5 * (p0 + p1))
        else:
            p0, p1, s_at = la.left_vertices[-1], la.right_vertices[-1], lane.length
        lane_lights[lid] = ids
        stop_lines.append(StopLine(len(stop_lines), lid, s_at, (float(p0[0]), float(p0[1])), (float(p1[0]), float(p1[1])),
                                   ids[0] if ids else -1))
    return LaneMap(lanes, stop_lines=stop_lines, lights=tls, name=name), tuple(sorted(light_index, key=light_index.get))


def _size(shape) -> tuple[float, float]:
    if hasattr(shape, "length"):
        return float(shape.length), float(shape.width)
    if hasattr(shape, "radius"):
        return 2.0 * float(shape.radius), 2.0 * float(shape.radius)
    ext = np.ptp(np.asarray(shape.vertices, dtype=float), axis=0)
    return float(ext[0]), float(ext[1])


def _num(v) -> float:
    """A float from a value or an interval (its middle)."""
    if v is None:
        return math.nan
    if hasattr(v, "start") and hasattr(v, "end"):
        return 0.5 * (float(v.start) + float(v.end))
    return float(v)


def _position(p) -> tuple[float, float]:
    if hasattr(p, "center"):
        p = p.center
    if hasattr(p, "x") and hasattr(p, "y") and not isinstance(p, np.ndarray):
        return float(p.x), float(p.y)
    arr = np.asarray(p, dtype=float).reshape(-1)
    return (float(arr[0]), float(arr[1])) if len(arr) >= 2 else (math.nan, math.nan)


def track(obs, dt: float, warn: Warn, initial_speed: bool = True) -> Track | None:
    """One obstacle's longest run of consecutive finite states as a Track (None, with a warning, when empty).

    Speeds not recorded (`initial_speed` False: the initial state's) come from the positions."""
    tag = f'<dynamicObstacle id="{obs.obstacle_id}">'
    traj = getattr(obs.prediction, "trajectory", None)
    states = [obs.initial_state] + (list(traj.state_list) if traj is not None else [])
    rows, dropped = {}, 0
    for i, s in enumerate(states):
        try:
            t = _num(s.time_step)
            x, y = _position(s.position)
            row = (x, y, _num(s.orientation), _num(getattr(s, "velocity", None)) if i or initial_speed else math.nan)
        except (AttributeError, TypeError, ValueError):
            dropped += 1
            continue
        if not (math.isfinite(t) and t == int(t)) or not all(map(math.isfinite, row[:3])) or int(t) in rows:
            dropped += 1
            continue
        rows[int(t)] = row
    if dropped:
        warn("bad state", tag, f"{dropped} of {len(states)} states non-finite, without an integer time step or "
             "repeating one; dropped")
    if not rows:
        warn("empty track", tag, "no usable state; obstacle skipped")
        return None
    ts = np.array(sorted(rows), dtype=np.int64)
    runs = np.split(ts, np.flatnonzero(np.diff(ts) != 1) + 1)
    if len(runs) > 1:
        best = max(runs, key=len)
        warn("track gap", tag, f"time steps jump ({len(runs)} consecutive runs); the longest, steps {best[0]}-"
             f"{best[-1]}, kept")
        ts = best
    arr = np.array([rows[int(t)] for t in ts], dtype=float)
    xy, v = arr[:, :2], arr[:, 3]
    if not np.isfinite(v).all():  # speed not recorded (or not finite): finite differences of the positions
        if not np.isnan(v).all():
            warn("bad state", tag, f"{int(np.sum(~np.isfinite(v)))} speed(s) not finite; from the positions instead")
        sp = np.linalg.norm(np.gradient(xy, dt, axis=0), axis=1) if len(xy) > 1 else np.zeros(1)
        v = np.where(np.isfinite(v), v, sp)
    length, width = _size(obs.obstacle_shape)
    if not (length > 0 and width > 0):
        warn("bad shape", tag, f"footprint {length} x {width} m; expected > 0; 4.5 x 1.8 m assumed")
        length, width = 4.5, 1.8
    return Track(int(obs.obstacle_id), ts, xy, arr[:, 2], v, length, width, obs.obstacle_type.value)


def static_polygon(obs) -> np.ndarray:
    """(K, 2) [m] world footprint of a static obstacle."""
    occ = obs.obstacle_shape.compute_occupancy_for_state(obs.initial_state)
    return np.asarray(occ.shapely_object.exterior.coords, dtype=float)[:-1]
