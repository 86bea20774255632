"""Lane-graph queries shared by scenario building and the drivers."""

from __future__ import annotations

from sim.lanemap import LaneMap


def _dead_ends(lanemap: LaneMap) -> frozenset[int]:
    dead: set[int] = {ln.lane_id for ln in lanemap.lanes if not ln.successors}
    changed = True
    while changed:  # fixed point: a lane is dead when all its successors are
        changed = False
        for ln in lanemap.lanes:
            if ln.lane_id not in dead and ln.successors and all(s in dead for s in ln.successors):
                dead.add(ln.lane_id)
                changed = True
    return frozenset(dead)


def dead_ends(lanemap: LaneMap) -> frozenset[int]:
    """Lanes from which every forward continuation ends at a dead end (map border); kept by the map."""
    return lanemap.derived("lane_graph.dead_ends", _dead_ends)


def _end_reach(lanemap: LaneMap) -> dict[int, float]:
    dead = dead_ends(lanemap)
    reach: dict[int, float] = {}

    def ahead(lane_id: int) -> float:  # dead lanes form a DAG: every continuation of them ends
        if lane_id not in reach:
            ln = lanemap.lane(lane_id)
            reach[lane_id] = ln.length + max((ahead(s) for s in ln.successors), default=0.0)
        return reach[lane_id]

    for lid in sorted(dead):
        ahead(lid)
    return reach


def end_reach(lanemap: LaneMap) -> dict[int, float]:
    """{dead-end lane: [m] the longest drive from its start to the map border along its successors}; kept by the map."""
    return lanemap.derived("lane_graph.end_reach", _end_reach)
