"""Road networks as data: road and intersection specs, the lane-map builder, the seeded town generator, presets.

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

from sim.geometry import arc_length, polyline_headings, wrap_angle
from sim.lanemap import Crosswalk, Lane, LaneMap, StopLine, TrafficLight
from sim.roads import (
    ARMS,
    BOX_MARGIN,
    CONNECTOR_BASE,
    CROSSWALK_GAP,
    CROSSWALK_WIDTH,
    IntersectionSpec,
    RoadSpec,
    Segment,
    TownSpec,
    attach_roads,
    connector_polyline,
    dubins,
    junction_curbs,
    junction_polygon,
    offset,
    road_widths_at,
)
from sim.types import BoundaryType, Policy

__all__ = [
    "ARMS",
    "CONNECTOR_BASE",
    "IntersectionSpec",
    "RoadSpec",
    "Segment",
    "Town",
    "TownSpec",
    "build_map",
    "build_town",
    "generate_town",
    "curved_road_town",
    "intersection_town",
    "multilane_town",
    "crossing_town",
]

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


# ---------------------------------------------------------------------------------------------- generator
def _half_size(half_width: float) -> float:
    return math.ceil(2 * (half_width + BOX_MARGIN)) / 2


def _link(poses: list[tuple[float, float, float]], radius: float) -> tuple[Segment, ...] | None:
    """Dubins chain through consecutive poses; None when one piece would loop (an arc over 0.6 pi)."""
    segs: list[Segment] = []
    for a, b in zip(poses[:-1], poses[1:]):
        try:
            piece = dubins(a, b, radius)
        except ValueError:
            return None
        if any(abs(s.angle) > 0.6 * math.pi for s in piece):
            return None
        segs += piece
    return tuple(segs)


def _inward(pose: tuple[float, float, float]) -> tuple[float, float, float]:
    return pose[0], pose[1], wrap_angle(pose[2] + math.pi)


def _draw_spec(rng: np.random.Generator, seed: int, nx: int, ny: int, block: float, jitter: float, p_stub: float) -> TownSpec:
    pos = {(i, j): (i * block + rng.uniform(-jitter, jitter), j * block + rng.uniform(-jitter, jitter))
           for j in range(ny + 1) for i in range(nx + 1)}
    corner = {k for k in pos if k[0] in (0, nx) and k[1] in (0, ny)}
    border = [k for k in pos if k[0] in (0, nx) or k[1] in (0, ny)]
    node_id = {k: n for n, k in enumerate(sorted((k for k in pos if k not in corner), key=lambda q: (q[1], q[0])))}
    step = {"E": (1, 0), "N": (0, 1), "W": (-1, 0), "S": (0, -1)}
    arms = {k: [a for a, (di, dj) in step.items() if (k[0] + di, k[1] + dj) in pos] for k in node_id}
    edge_nodes = [k for k in node_id if k in border]
    stubs = {k for k in edge_nodes if rng.uniform() < p_stub}
    if not any(len(arms[k]) == 4 for k in node_id) and not stubs:
        stubs.add(edge_nodes[0])
    if edge_nodes and stubs >= set(edge_nodes) and (len(stubs) > 1 or any(len(arms[k]) == 4 for k in node_id)):
        stubs.discard(edge_nodes[-1])
    outward = {k: [a for a in ARMS if a not in arms[k]][0] for k in stubs}
    for k in stubs:
        arms[k] = [a for a in ARMS if a in arms[k] or a == outward[k]]
    # Roads as node-arm chains: interior grid edges, ring pieces between intersections (through corners), stubs.
    ring = ([(i, 0) for i in range(nx)] + [(nx, j) for j in range(ny)]
            + [(i, ny) for i in range(nx, 0, -1)] + [(0, j) for j in range(ny, 0, -1)])
    start = next(n for n, k in enumerate(ring) if k in node_id)
    ring = ring[start:] + ring[:start] + [ring[start]]
    chains, cur = [], [ring[0]]
    for k in ring[1:]:
        cur.append(k)
        if k in node_id:
            chains.append(cur)
            cur = [k]
    for k in sorted(node_id, key=node_id.get):
        for a in ("E", "N"):
            nb = (k[0] + step[a][0], k[1] + step[a][1])
            if nb in node_id and not (k in border and nb in border and (k[0] == nb[0] in (0, nx) or k[1] == nb[1] in (0, ny))):
                chains.append([k, nb])
    lane_counts = [int(rng.choice([1, 2, 3], p=[0.4, 0.4, 0.2])) for _ in chains] + [int(rng.integers(1, 3)) for _ in stubs]
    widths = [float(rng.choice([3.25, 3.5, 3.75])) for _ in lane_counts]
    limits = [float(rng.choice([11.1, 13.9, 16.7])) for _ in lane_counts]

    def arm_to(a, b):
        return next(x for x, d in step.items() if d == (b[0] - a[0], b[1] - a[1]))

    widest = {k: 0.0 for k in node_id}
    ends = []
    for c, n, w in zip(chains, lane_counts, widths):
        ends.append(((c[0], arm_to(c[0], c[1])), (c[-1], arm_to(c[-1], c[-2]))))
        for k in (c[0], c[-1]):
            widest[k] = max(widest[k], n * w)
    for k, n, w in zip(sorted(stubs), lane_counts[len(chains):], widths[len(chains):]):
        widest[k] = max(widest[k], n * w)
    nodes = {}
    for k, nid in node_id.items():
        green = float(rng.integers(10, 16))
        shift = round(float(rng.uniform(0, 2 * green + 8)), 1)
        spec = IntersectionSpec(nid, pos[k], tuple(a for a in ARMS if a in arms[k]), half_size=_half_size(widest[k]),
                                green_s=green, amber_s=3.0, red_s=green + 5.0)
        nodes[k] = IntersectionSpec(nid, spec.centre, spec.arms, half_size=spec.half_size, green_s=green, amber_s=3.0,
                                    red_s=green + 5.0, offsets=tuple(spec.light_offset(a) + shift for a in spec.arms))
    roads = []
    for rid, (c, n, w, lim) in enumerate(zip(chains, lane_counts, widths, limits)):
        (ka, aa), (kb, ab) = ends[rid]
        p0, p1 = nodes[ka].mouth(aa), _inward(nodes[kb].mouth(ab))
        vias = []
        for prev, k, nxt in zip(c[:-2], c[1:-1], c[2:]):
            h_in = math.atan2(k[1] - prev[1], k[0] - prev[0])
            h_out = math.atan2(nxt[1] - k[1], nxt[0] - k[0])
            vias.append((*pos[k], wrap_angle(h_in + wrap_angle(h_out - h_in) / 2)))
        if not vias and rng.uniform() < 0.5:
            h = math.atan2(p1[1] - p0[1], p1[0] - p0[0])
            lat = rng.choice([-1, 1]) * rng.uniform(6.0, 18.0)
            vias.append(((p0[0] + p1[0]) / 2 - lat * math.sin(h), (p0[1] + p1[1]) / 2 + lat * math.cos(h), h))
        radius = float(rng.uniform(40.0, 80.0))
        segs = None
        for r in (radius, 30.0, 20.0):
            segs = _link([p0, *vias, p1], r) or (_link([p0, p1], r) if vias else None)
            if segs:
                break
        if segs is None:
            raise ValueError(f"generate_town(seed={seed}): no road joins nodes {ka} and {kb}")
        roads.append(RoadSpec(rid, p0, segs, n, n, w, lim, node_id[ka], node_id[kb]))
    for k, n, w, lim in zip(sorted(stubs), lane_counts[len(chains):], widths[len(chains):], limits[len(chains):]):
        turn = float(rng.uniform(-0.4, 0.4))
        segs = (Segment.straight(float(rng.uniform(20, 40))), Segment.arc(float(rng.uniform(60, 120)), turn),
                Segment.straight(float(rng.uniform(20, 40))))
        roads.append(RoadSpec(len(roads), nodes[k].mouth(outward[k]), segs, n, n, w, lim, node_id[k], None))
    return TownSpec(tuple(roads), tuple(sorted(nodes.values(), key=lambda q: q.node_id)), f"town_{seed}")


def generate_town(
    seed: int, n_blocks: tuple[int, int] = (2, 2), block_size: float = 150.0, jitter: float = 10.0, p_stub: float = 0.4
) -> Town:
    """A seeded town: `n_blocks` blocks on a jittered grid, curved roads, 4-way and T intersections.

    Grid nodes off the corners are signalised intersections (4-way inside, T on the border, 4-way where
    a dead-end stub leaves the border); the border ring bends through the corners; roads between nodes
    are Dubins arc-straight-arc chains (S-bends, sometimes a bulge), 1-3 lanes per direction.

    Args:
        seed: seeds `numpy.random.default_rng`; same seed, same town.
        n_blocks: (blocks along x, blocks along y), each >= 1, at least one of them >= 2.
        block_size: nominal grid spacing [m], >= 100.
        jitter: largest node displacement [m], in [0, block_size / 10].
        p_stub: chance that a border intersection gets a dead-end stub out of the map, in [0, 1].

    Returns:
        The built Town, named ``town_<seed>``.
    """
    nx, ny = n_blocks
    if not (isinstance(nx, int) and isinstance(ny, int) and nx >= 1 and ny >= 1 and max(nx, ny) >= 2):
        raise ValueError(f"generate_town: n_blocks = {n_blocks!r}; expected two integers >= 1, one of them >= 2")
    if not block_size >= 100:
        raise ValueError(f"generate_town: block_size = {block_size!r}; expected >= 100 m")
    if not 0 <= jitter <= block_size / 10:
        raise ValueError(f"generate_town: jitter = {jitter!r}; expected in [0, {block_size / 10}] m")
    if not 0 <= p_stub <= 1:
        raise ValueError(f"generate_town: p_stub = {p_stub!r}; expected a probability in [0, 1]")
    rng = np.random.default_rng(seed)
    for _ in range(20):
        try:
            return build_town(_draw_spec(rng, seed, nx, ny, block_size, jitter, p_stub))
        except ValueError as err:  # an overlapping draw: draw again from the same generator
            if "overlap" not in str(err):
                raise
    raise ValueError(f"generate_town: seed = {seed!r} drew overlapping roads 20 times; try other parameters")


# ------------------------------------------------------------------------------------------------ presets
def intersection_town(lanes: int = 1, approach_length: float = 150.0) -> Town:
    """One signalised 4-way intersection at the origin with straight approach roads.

    Roads 0, 1, 2, 3 start at the mouths of arms E, N, W, S and run outward `approach_length` [m]
    (>= 120 m so a full history fits before the stop line); `lanes` per direction, 3.5 m wide, 13.9 m/s.
    Approach lanes of arm A are ``town.approach(0, A)``; light timings green 12 s, amber 3 s, red 17 s.
    """
    node = IntersectionSpec(0, (0.0, 0.0), half_size=_half_size(lanes * 3.5))
    roads = tuple(
        RoadSpec(k, node.mouth(a), (Segment.straight(approach_length),), lanes, lanes, 3.5, 13.9, start_node=0)
        for k, a in enumerate(ARMS)
    )
    return build_town(TownSpec(roads, (node,), f"intersection_{lanes}lane"))


def curved_road_town() -> Town:
    """Road 0: a 1+1-lane two-way road of about 600 m from the origin heading east, with strong curves.

    Curves left R 60 m 90 deg, right R 45 m 120 deg, left R 80 m 75 deg, right R 50 m 45 deg, with
    straights between; 3.5 m lanes, 13.9 m/s.
    """
    d = math.radians
    segs = (Segment.straight(80.0), Segment.arc(60.0, d(90)), Segment.straight(40.0), Segment.arc(45.0, -d(120)),
            Segment.straight(50.0), Segment.arc(80.0, d(75)), Segment.straight(40.0), Segment.arc(50.0, -d(45)),
            Segment.straight(80.0))
    return build_town(TownSpec((RoadSpec(0, (0.0, 0.0, 0.0), segs, 1, 1, 3.5, 13.9),), (), "curved_road"))


def multilane_town() -> Town:
    """Road 0: a 3+3-lane road of about 850 m from the origin heading east with gentle R 400 m curves (20 deg).

    3.5 m lanes, 16.7 m/s; for lane changes (lanes ``town.road_lanes(0, +1)`` right-to-left).
    """
    a = math.radians(20)
    segs = (Segment.straight(200.0), Segment.arc(400.0, a), Segment.straight(160.0), Segment.arc(400.0, -a),
            Segment.straight(200.0))
    return build_town(TownSpec((RoadSpec(0, (0.0, 0.0, 0.0), segs, 3, 3, 3.5, 16.7),), (), "multilane"))


def crossing_town() -> Town:
    """Road 0: a straight 1+1-lane road, 300 m east from the origin, with a mid-block crosswalk at x = 150 m.

    3.5 m lanes, 16.7 m/s; the crosswalk is ``town.road_crosswalks(0)[0]`` (its p0 on the north side).
    """
    road = RoadSpec(0, (0.0, 0.0, 0.0), (Segment.straight(300.0),), 1, 1, 3.5, 16.7, crosswalks=(150.0,))
    return build_town(TownSpec((road,), (), "crossing"))
