"""Small map factories for tests: known-geometry roads and intersections built through sim.town."""

from __future__ import annotations

import math

from sim.town import (
    IntersectionSpec,
    RoadSpec,
    Segment,
    Town,
    TownSpec,
    build_town,
    intersection_town,
)


def straight_road(lanes_per_dir: int = 2, length: float = 200.0, lane_width: float = 3.5, speed_limit: float = 13.9) -> Town:
    """Road 0 from the origin heading east (+x), `lanes_per_dir` lanes each way.

    Forward lanes (eastbound) lie at y < 0, backward (westbound) at y > 0; the centre line is y = 0 and
    the road edges y = +-lanes_per_dir * lane_width.
    """
    road = RoadSpec(0, (0.0, 0.0, 0.0), (Segment.straight(length),), lanes_per_dir, lanes_per_dir, lane_width, speed_limit)
    return build_town(TownSpec((road,), (), "straight"))


def arc_road(radius: float = 60.0, angle: float = math.pi / 2, lanes_per_dir: int = 1, lane_width: float = 3.5) -> Town:
    """Road 0: one circular arc from the origin heading east, turning left by `angle` [rad].

    The centre of curvature is (0, radius); the centre line is the circle of `radius`, the road edges
    the circles radius +- lanes_per_dir * lane_width.
    """
    road = RoadSpec(0, (0.0, 0.0, 0.0), (Segment.arc(radius, angle),), lanes_per_dir, lanes_per_dir, lane_width)
    return build_town(TownSpec((road,), (), "arc"))


def four_way(lanes: int = 1) -> Town:
    """The preset one-intersection town: node 0 at the origin, roads 0-3 out along arms E, N, W, S."""
    return intersection_town(lanes)


def t_junction(lanes: int = 1, length: float = 120.0) -> Town:
    """A signalised T at the origin with arms E, W, S (no north arm); roads 0, 1, 2 run outward."""
    node = IntersectionSpec(0, (0.0, 0.0), ("E", "W", "S"), half_size=math.ceil(2 * (lanes * 3.5 + 4.5)) / 2)
    roads = tuple(
        RoadSpec(k, node.mouth(a), (Segment.straight(length),), lanes, lanes, 3.5, 13.9, start_node=0)
        for k, a in enumerate(node.arms)
    )
    return build_town(TownSpec(roads, (node,), "t_junction"))
