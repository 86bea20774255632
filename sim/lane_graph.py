"""Lane-graph queries shared by scenario building and the drivers."""

from __future__ import annotations

from sim.lanemap import LaneMap

_DEAD_CACHE: dict[int, tuple[LaneMap, frozenset[int]]] = {}


def dead_ends(lanemap: LaneMap) -> frozenset[int]:
    """Lanes from which every forward continuation ends at a dead end (map border); cached per map."""
    entry = _DEAD_CACHE.get(id(lanemap))
    if entry is not None and entry[0] is lanemap:
        return entry[1]
    dead: set[int] = {ln.lane_id for ln in lanemap.lanes if not ln.successors}
    changed = True
    while changed:  # fixed point: a lane is dead when all its successors are
        changed = False
        for ln in lanemap.lanes:
            if ln.lane_id not in dead and ln.successors and all(s in dead for s in ln.successors):
                dead.add(ln.lane_id)
                changed = True
    out = frozenset(dead)
    _DEAD_CACHE[id(lanemap)] = (lanemap, out)
    for k in list(_DEAD_CACHE)[:-16]:
        del _DEAD_CACHE[k]
    return out
