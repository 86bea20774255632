"""The town builder: a TownSpec in, its lane map and id lookups (`Town`) out.

Conventions (right-hand traffic):
- A road's reference line is its centre line between the two directions. Forward lanes (travelling with
  the reference line) lie to its right, backward lanes to its left.
- Lane ids: road lanes are ``10 * road_id + j`` for forward lanes and ``10 * road_id + 5 + j`` for backward
  lanes, with ``j = 0`` the rightmost lane in its direction of travel (so ``Town.road_lanes`` is ordered
  right-to-left). Connector lanes are ``CONNECTOR_BASE + 100 * node_id + k``, k counting the node's
  connectors in arm order (approach arm, then exit arm, then approach lane right-to-left).
- Intersection arms are named "E", "N", "W", "S": directions ``yaw + k * pi / 2`` from the centre. Each arm's
  mouth lies `half_size` from the centre; approach lanes end there at their stop line, connector lanes run
  from it across the crosswalk (between the stop line and the box) and the box to the exit arm's mouth.
- Light ids count approaches with lanes in intersection order, then arm order; stop lines and crosswalks
  likewise (then mid-block crosswalks in road order). Default light offsets give the E/W arms green while
  N/S are red: offset 0 for E/W, `red_s` for N/S (needs red_s >= green_s + amber_s).
- Connector lane choice: straight from every approach lane, right turns from the rightmost lane, left
  turns from the leftmost (where an arm has no straight exit, the right half turns right, the rest left).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sim.geometry import arc_length, polyline_headings
from sim.lanemap import Crosswalk, Lane, LaneMap, StopLine, TrafficLight
from sim.roads import (
    ARMS,
    CONNECTOR_BASE,
    CROSSWALK_GAP,
    CROSSWALK_WIDTH,
    RoadSpec,
    TownSpec,
    attach_roads,
    junction_curbs,
    junction_polygon,
    road_widths_at,
)
from sim.segments import connector_polyline, offset
from sim.types import BoundaryType, Policy


@dataclass(frozen=True, eq=False)
class Town:
    """A built town: its spec, its lane map, and id lookups for placing and routing cars.

    Directions: +1 travels with the road's reference line, -1 against it. Lane tuples run right-to-left
    in their direction of travel.
    """

    spec: TownSpec
    lanemap: LaneMap
    _road_lanes: dict = field(repr=False)
    _approach: dict = field(repr=False)
    _exit: dict = field(repr=False)
    _connectors: dict = field(repr=False)
    _lights: dict = field(repr=False)
    _crosswalks: dict = field(repr=False)
    _arm_roads: dict = field(repr=False)

    @property
    def name(self) -> str:
        """The town's name (also the lane map's)."""
        return self.spec.name

    def road(self, road_id: int) -> RoadSpec:
        """Road spec by id."""
        for r in self.spec.roads:
            if r.road_id == road_id:
                return r
        raise KeyError(f"road_id {road_id} not in town {self.name!r}")

    def road_lanes(self, road_id: int, direction: int) -> tuple[int, ...]:
        """Lane ids of a road in `direction` (+1 / -1), right-to-left; () for an empty direction."""
        if direction not in (1, -1):
            raise ValueError(f"direction = {direction!r}; expected +1 (with the reference line) or -1")
        self.road(road_id)
        return self._road_lanes[(road_id, direction)]

    def approach(self, node_id: int, arm: str) -> tuple[int, ...]:
        """Lanes entering intersection `node_id` from `arm`, right-to-left (each ends at a stop line)."""
        return self._lookup(self._approach, (node_id, arm))

    def exit(self, node_id: int, arm: str) -> tuple[int, ...]:
        """Lanes leaving intersection `node_id` along `arm`, right-to-left."""
        return self._lookup(self._exit, (node_id, arm))

    def connectors(self, node_id: int, from_arm: str, to_arm: str) -> tuple[int, ...]:
        """Connector lanes from approach `from_arm` to exit `to_arm`, ordered by approach lane right-to-left."""
        return self._connectors.get((node_id, from_arm, to_arm), ())

    def road_at(self, node_id: int, arm: str) -> int:
        """Id of the road at an arm."""
        return self._lookup(self._arm_roads, (node_id, arm))

    def light_id(self, node_id: int, arm: str) -> int:
        """Traffic light id of the approach on `arm` (-1 when unsignalised)."""
        self._lookup(self._arm_roads, (node_id, arm))
        return self._lights.get((node_id, arm), -1)

    def crosswalk_id(self, node_id: int, arm: str) -> int:
        """Crosswalk id across `arm` of an intersection."""
        return self._lookup(self._crosswalks, (node_id, arm))

    def road_crosswalks(self, road_id: int) -> tuple[int, ...]:
        """Ids of a road's mid-block crosswalks, in the order of `RoadSpec.crosswalks`."""
        self.road(road_id)
        return self._crosswalks.get(road_id, ())

    def _lookup(self, table: dict, key):
        try:
            return table[key]
        except KeyError:
            raise KeyError(f"{key} not in town {self.name!r}: node/arm unknown (have {sorted(self._arm_roads)})") from None


def _lane(lid: int, centre: np.ndarray, left: np.ndarray, right: np.ndarray, **kw) -> dict:
    return dict(lane_id=lid, centerline=centre, left=left, right=right, **kw)


def _road_lanes(road: RoadSpec, lanes: dict[int, dict]) -> dict[tuple[int, int], tuple[int, ...]]:
    """Add a road's lanes (as Lane kwargs) to `lanes`; return {(road_id, direction): ids right-to-left}."""
    pts, yaws = road.sample()
    w, out = road.lane_width, {}
    for direction, n in ((1, road.lanes_forward), (-1, road.lanes_backward)):
        base = 10 * road.road_id + (0 if direction > 0 else 5)
        side = -direction  # forward lanes lie right of the reference line
        for j in range(n):
            k = n - 1 - j  # 0 = next to the centre line
            c, inner, outer = (offset(pts, yaws, side * q * w) for q in (k + 0.5, k, k + 1))
            if direction < 0:
                c, inner, outer = c[::-1], inner[::-1], outer[::-1]
            lanes[base + j] = _lane(
                base + j,
                c,
                inner,
                outer,
                left_type=BoundaryType.SOLID if k == 0 else BoundaryType.BROKEN,
                right_type=BoundaryType.SOLID if k == n - 1 else BoundaryType.BROKEN,
                speed_limit=road.speed_limit,
                successors=[],
                successor_policies=[],
                left_neighbor=base + j + 1 if k > 0 else None,
                right_neighbor=base + j - 1 if j > 0 else None,
                road_id=road.road_id,
            )
        out[(road.road_id, direction)] = tuple(base + j for j in range(n))
    return out


def _movement(from_arm: str, to_arm: str) -> Policy | None:
    rel = (ARMS.index(to_arm) - ARMS.index(from_arm)) % 4
    return {1: Policy.TURN_RIGHT, 2: Policy.FORWARD, 3: Policy.TURN_LEFT}.get(rel)


def _lane_pairs(policy: Policy, n: int, m: int, has_straight: bool) -> list[tuple[int, int]]:
    """(approach index, exit index) pairs, both right-to-left, of one movement with n approach and m exit lanes."""
    if policy == Policy.FORWARD:
        return [(i, min(i, m - 1)) for i in range(n)]
    split = 1 if has_straight else (n - 1) // 2 + 1  # lanes [0, split) may turn right
    if policy == Policy.TURN_RIGHT:
        return [(i, min(i, m - 1)) for i in range(split)]
    first_left = n - 1 if has_straight or n == 1 else split
    return [(i, m - 1 - min(n - 1 - i, m - 1)) for i in range(first_left, n)]


def _crossing(p: np.ndarray, yaw: float, half_left: float, half_right: float) -> tuple[tuple, tuple]:
    """Segment across a road at point p with heading yaw, 1 m past both edges (left end first)."""
    n = np.array([-math.sin(yaw), math.cos(yaw)])
    return tuple(map(float, p + (half_left + 1.0) * n)), tuple(map(float, p - (half_right + 1.0) * n))


def build_town(spec: TownSpec) -> Town:
    """Build the lane map of a town spec and its id lookups (pure; see the module docstring for ids)."""
    lanes: dict[int, dict] = {}
    road_lanes: dict = {}
    for road in spec.roads:
        road_lanes.update(_road_lanes(road, lanes))
    attach = attach_roads(spec)
    approach, exits, connectors, light_ids, cw_ids, arm_roads = {}, {}, {}, {}, {}, {}
    lights, stops, crosswalks, junctions, curbs = [], [], [], [], []
    for node in spec.intersections:
        nid = node.node_id
        for arm in node.arms:
            road, ends = attach[(nid, arm)]
            arm_roads[(nid, arm)] = road.road_id
            approach[(nid, arm)] = road_lanes[(road.road_id, 1 if ends else -1)]
            exits[(nid, arm)] = road_lanes[(road.road_id, -1 if ends else 1)]
        k = 0
        for a in node.arms:
            app = approach[(nid, a)]
            has_straight = any(_movement(a, b) == Policy.FORWARD and exits[(nid, b)] for b in node.arms)
            for b in node.arms:
                pol, ex = _movement(a, b), exits[(nid, b)]
                if pol is None or not app or not ex:
                    continue
                ids = []
                for i, j in _lane_pairs(pol, len(app), len(ex), has_straight):
                    src, dst = lanes[app[i]], lanes[ex[j]]
                    h0, h1 = node.arm_yaw(a) + math.pi, node.arm_yaw(b)
                    c = connector_polyline(src["centerline"][-1], h0, dst["centerline"][0], h1)
                    hd = polyline_headings(c)
                    half = 0.5 * float(np.linalg.norm(src["left"][-1] - src["right"][-1]))
                    cid = CONNECTOR_BASE + 100 * nid + k
                    k += 1
                    lanes[cid] = _lane(
                        cid, c, offset(c, hd, half), offset(c, hd, -half),
                        left_type=BoundaryType.NONE, right_type=BoundaryType.NONE,
                        speed_limit=min(src["speed_limit"], dst["speed_limit"]),
                        successors=[ex[j]], successor_policies=[Policy.FORWARD], intersection_id=nid,
                    )
                    src["successors"].append(cid)
                    src["successor_policies"].append(pol)
                    ids.append(cid)
                connectors[(nid, a, b)] = tuple(ids)
        widths = road_widths_at(spec, node)
        for arm in node.arms:
            x, y, yaw = node.mouth(arm)
            hl, hr = widths[arm]
            app = approach[(nid, arm)]
            light = -1
            if node.signalised and app:
                light = len(lights)
                inward = yaw + math.pi  # the approach's direction of travel; its right edge is the arm's left
                pole = np.array([x, y]) + (hl + 1.0) * np.array([math.sin(inward), -math.cos(inward)])
                lights.append(TrafficLight(light, (float(pole[0]), float(pole[1])), node.green_s, node.amber_s,
                                           node.red_s, node.light_offset(arm)))
                light_ids[(nid, arm)] = light
            for lid in app:
                ln = lanes[lid]
                s = float(np.sum(np.linalg.norm(np.diff(ln["centerline"], axis=0), axis=1)))
                stops.append(StopLine(len(stops), lid, s, tuple(map(float, ln["left"][-1])),
                                      tuple(map(float, ln["right"][-1])), light))
            mid = node.half_size - CROSSWALK_GAP - CROSSWALK_WIDTH / 2
            p = np.asarray(node.centre) + mid * np.array([math.cos(yaw), math.sin(yaw)])
            cw_ids[(nid, arm)] = len(crosswalks)
            crosswalks.append(Crosswalk(len(crosswalks), *_crossing(p, yaw, hl, hr), CROSSWALK_WIDTH))
        junctions.append(junction_polygon(node, widths))
        curbs += junction_curbs(node, widths)
    for road in spec.roads:
        if not road.crosswalks:
            continue
        pts, yaws = road.sample()
        s = arc_length(pts)
        ids = []
        for c in road.crosswalks:
            i = int(np.clip(np.searchsorted(s, c), 1, len(s) - 1))
            t = (c - s[i - 1]) / (s[i] - s[i - 1])
            p = pts[i - 1] + t * (pts[i] - pts[i - 1])
            ids.append(len(crosswalks))
            crosswalks.append(Crosswalk(len(crosswalks), *_crossing(p, float(yaws[i]), *road.half_widths), CROSSWALK_WIDTH))
        cw_ids[road.road_id] = tuple(ids)
    lane_objs = []
    for lid in sorted(lanes):
        kw = lanes[lid]
        kw["successors"], kw["successor_policies"] = tuple(kw.get("successors", ())), tuple(kw.get("successor_policies", ()))
        lane_objs.append(Lane(**kw))
    lm = LaneMap(lanes=lane_objs, stop_lines=stops, lights=lights, crosswalks=crosswalks, junctions=junctions, name=spec.name,
                 curbs=curbs)
    return Town(spec, lm, road_lanes, approach, exits, connectors, light_ids, cw_ids, arm_roads)


def build_map(town: TownSpec) -> LaneMap:
    """The lane map of a town spec (pure)."""
    return build_town(town).lanemap
