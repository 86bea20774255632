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
