"""Towns: the seeded town generator and the preset maps, built by `sim.town_build` (re-exported here).

See `sim.town_build` for the conventions (right-hand traffic, lane / connector / light ids, arm names).
"""

from __future__ import annotations

import math

import numpy as np

from sim.geometry import wrap_angle
from sim.roads import ARMS, BOX_MARGIN, CONNECTOR_BASE, IntersectionSpec, RoadSpec, TownSpec
from sim.segments import Segment, dubins
from sim.town_build import Town, build_map, build_town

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
    "generate_highway",
    "generate_curvy_road",
    "generate_multilane_road",
    "curved_road_town",
    "intersection_town",
    "multilane_town",
    "crossing_town",
]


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
HIGHWAY_LIMITS = (22.2, 25.0, 27.8, 30.6, 33.3)  # [m/s] 80-120 km/h


def generate_highway(seed: int, length: float = 3200.0) -> Town:
    """A seeded highway: one long divided road of 2-3 lanes each way, gentle curves, a limit of 80-120 km/h.

    Straights of 150-500 m alternate with arcs of radius 400-1500 m turning by up to 0.35 rad each way,
    until the road is at least `length` [m] long; no intersections (both ends are free ends). These are
    the highway-speed training scenes (`random_highway`); the towns stay below 17 m/s.
    """
    rng = np.random.default_rng([seed, 4242])
    segs: list[Segment] = []
    total = 0.0
    while total < length:
        straight = float(rng.uniform(150.0, 500.0))
        radius = float(rng.uniform(400.0, 1500.0))
        turn = float(rng.choice([-1, 1]) * rng.uniform(0.05, 0.35))
        segs += [Segment.straight(straight), Segment.arc(radius, turn)]
        total += straight + radius * abs(turn)
    lanes = int(rng.integers(2, 4))
    road = RoadSpec(0, (0.0, 0.0, 0.0), tuple(segs), lanes, lanes, float(rng.choice([3.5, 3.75])),
                    float(rng.choice(HIGHWAY_LIMITS)))
    return build_town(TownSpec((road,), (), f"highway_{seed}"))


def generate_curvy_road(seed: int, length: float = 600.0) -> Town:
    """A seeded two-way road of strong curves, like `curved_road_town` but drawn (validation scenes, `curvy_road`).

    Straights of 30-90 m alternate with arcs of radius 40-110 m turning 40-120 deg, left and right in turn (the side
    of the first drawn), until the road is at least `length` [m] long; 1+1 lanes of 3.5 m, a limit of 11.1-13.9 m/s.
    """
    rng = np.random.default_rng([seed, 4343])
    segs: list[Segment] = [Segment.straight(float(rng.uniform(60.0, 90.0)))]
    side, total = float(rng.choice([-1, 1])), segs[0].arc_length
    while total < length:
        radius, turn = float(rng.uniform(40.0, 110.0)), math.radians(float(rng.uniform(40.0, 120.0)))
        segs += [Segment.arc(radius, side * turn), Segment.straight(float(rng.uniform(30.0, 90.0)))]
        total += radius * turn + segs[-1].arc_length
        side = -side
    road = RoadSpec(0, (0.0, 0.0, 0.0), tuple(segs) + (Segment.straight(60.0),), 1, 1, 3.5,
                    float(rng.choice([11.1, 12.5, 13.9])))
    return build_town(TownSpec((road,), (), f"curvy_road_{seed}"))


def generate_multilane_road(seed: int, length: float = 850.0) -> Town:
    """A seeded multi-lane road, like `multilane_town` but drawn (validation scenes, `overtake_road`).

    Straights of 120-250 m alternate with gentle arcs (radius 300-700 m, up to 25 deg each way) until the road is at
    least `length` [m] long; 2-3 lanes each way, 3.5 m wide, a limit of 13.9-16.7 m/s.
    """
    rng = np.random.default_rng([seed, 4444])
    segs: list[Segment] = []
    total = 0.0
    while total < length:
        straight, radius = float(rng.uniform(120.0, 250.0)), float(rng.uniform(300.0, 700.0))
        turn = float(rng.choice([-1, 1])) * math.radians(float(rng.uniform(5.0, 25.0)))
        segs += [Segment.straight(straight), Segment.arc(radius, turn)]
        total += straight + radius * abs(turn)
    lanes = int(rng.integers(2, 4))
    road = RoadSpec(0, (0.0, 0.0, 0.0), tuple(segs) + (Segment.straight(150.0),), lanes, lanes, 3.5,
                    float(rng.choice([13.9, 15.3, 16.7])))
    return build_town(TownSpec((road,), (), f"multilane_road_{seed}"))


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
