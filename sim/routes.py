"""Reference lines of the lane map: following the lane graph for each policy, turns, lane changes, stop lines ahead.

`RouteQueries` is a mixin of `sim.lanemap.LaneMap`: its methods use the map's `lane`, `project`,
`frenet_to_xy` and `stop_lines_on` queries and its `_entry_policy` table.
"""

from __future__ import annotations

import numpy as np

from sim.geometry import arc_length, drop_duplicates, heading_gap, resample
from sim.lanes import Lane, Reference, StopLine
from sim.types import BoundaryType, Policy

_LANE_CHANGE_MIN_M = 20.0  # [m] shortest lane-change reference
_MERGE_MIN_M = 10.0  # [m] a neighbour that goes on at least this far beyond a lane's end takes its merging traffic
LANE_CHANGE_S = 3.5  # [s] typical lane-change duration
_TURN_SEARCH_M = 80.0  # [m] how far ahead a turn/lane option is looked for
SIBLING_OFFSET_M = 1.5  # [m] a pose this close to a sibling connector (and heading along it) may be on it
SIBLING_HEADING = 0.5  # [rad]


class RouteQueries:
    """Reference-line queries over the lane graph (mixed into `LaneMap`)."""

    def _follow(self, lane_id: int, s0: float, length: float, choose) -> tuple[np.ndarray, list[int]]:
        """Walk the lane graph from (lane_id, s0) for `length` m; `choose(lane)` picks the next lane id or None."""
        pts, ids = [], [lane_id]
        ln = self.lane(lane_id)
        c = ln.centerline
        cs = self._arc[lane_id]
        start = self.frenet_to_xy(lane_id, np.array([min(s0, cs[-1])]), np.array([0.0]))[0]
        pts.append(start[None])
        pts.append(c[cs > s0])
        remaining = length - (cs[-1] - s0)
        while remaining > 0:
            nxt = choose(ln)
            if nxt is None:
                break
            ln = self.lane(nxt)
            ids.append(nxt)
            pts.append(ln.centerline[1:])
            remaining -= ln.length
        poly = drop_duplicates(np.concatenate(pts))
        if len(poly) < 2:
            poly = np.stack([start, start + 0.1 * (c[-1] - c[-2]) / np.linalg.norm(c[-1] - c[-2])])
        s = arc_length(poly)
        if s[-1] > length:
            keep = s <= length
            end = np.array([np.interp(length, s, poly[:, 0]), np.interp(length, s, poly[:, 1])])
            poly = np.concatenate([poly[keep], end[None]])
        return drop_duplicates(poly), ids

    def _turn_path(self, lane_id: int, policy: Policy, search_m: float, s0: float = 0.0) -> list[int] | None:
        """Lane ids from `lane_id` to the first successor realising `policy` that starts within `search_m` m of s0.

        A lane entered by that turn (a turn connector in progress) realises it itself: returns [lane_id].
        Turns are searched along FORWARD successors, never past a straight intersection connector.
        """
        if self._entry_policy.get(lane_id) == policy:
            return [lane_id]
        path = [lane_id]
        ln = self.lane(lane_id)
        to_end = ln.length - s0
        while to_end <= search_m:
            for sid, pol in zip(ln.successors, ln.successor_policies):
                if pol == policy:
                    return path + [sid]
            fwd = self.forward_successor(ln.lane_id, straight_only=True)
            if fwd is None:
                return None
            ln = self.lane(fwd)
            path.append(ln.lane_id)
            if ln.intersection_id != -1:  # a straight connector: turns are only offered before it
                return None
            to_end += ln.length
        return None

    def straight_on(self, lane: Lane) -> int | None:
        """`forward_successor` of a lane record: the choice of a walk along straight successors (`_follow`, `LanePlan`)."""
        return self.forward_successor(lane.lane_id)

    def _merge_target(self, lane_id: int, end: np.ndarray) -> int | None:
        """For a lane without successors: the neighbour lane (left or right, same direction) that goes on at least
        _MERGE_MIN_M beyond the lane's end point `end` (the farthest, a BROKEN boundary first), or None (the end of
        every lane there: the map's border)."""
        ln = self.lane(lane_id)
        if ln.successors:
            return None
        best, best_key = None, None
        for nb, btype in ((ln.left_neighbor, ln.left_type), (ln.right_neighbor, ln.right_type)):
            if nb is None:
                continue
            _, s_end, _ = self.project(end[None], lane_id=nb)
            ahead, _ = self._follow(nb, float(s_end[0]), 2.0 * _MERGE_MIN_M, self.straight_on)
            key = (btype == BoundaryType.BROKEN, float(arc_length(ahead)[-1]))
            if key[1] >= _MERGE_MIN_M and (best_key is None or key > best_key):
                best, best_key = nb, key
        return best

    def sibling_connector(self, lane_id: int, x: float, y: float, yaw: float, policy: Policy) -> tuple[int, float] | None:
        """On a junction connector: the connector from the same approach lane that is entered by `policy` (FORWARD
        and YIELD: the straight one) and that the pose also lies on (within SIBLING_OFFSET_M, heading within
        SIBLING_HEADING), with the pose's arc length on it; None when `lane_id` is no connector, is that connector
        already, or no such sibling exists. Where connectors overlap (at a junction entry) the pose alone cannot
        tell them apart; the policy can."""
        ln = self.lane(lane_id)
        want = Policy.FORWARD if policy == Policy.YIELD else policy
        if ln.intersection_id == -1 or want not in (Policy.FORWARD, Policy.TURN_LEFT, Policy.TURN_RIGHT) or \
                self._entry_policy.get(lane_id) == want:
            return None
        for pred in sorted(self.predecessors(lane_id)):
            p = self.lane(pred)
            for sid, pol in zip(p.successors, p.successor_policies):
                if pol != want or sid == lane_id or self.lane(sid).intersection_id == -1:
                    continue
                _, s_on, d_on = self.project(np.array([[x, y]]), lane_id=sid)
                head = float(self.lane_heading(sid, s_on)[0])
                if abs(d_on[0]) < SIBLING_OFFSET_M and heading_gap(yaw, head) < SIBLING_HEADING:
                    return sid, float(s_on[0])
        return None

    def reference_line(
        self, x: float, y: float, yaw: float, policy: Policy, length: float, step: float = 0.5,
        speed: float = 0.0, siblings: bool = False,
    ) -> Reference | None:
        """Reference polyline of `policy` from a pose, resampled every `step` m, or None when infeasible.

        FORWARD and YIELD follow the current lane and its straight successors; TURN_LEFT / TURN_RIGHT
        follow the lane to the next successor with that policy whose start lies within 80 m ahead of the
        pose, then its exit lane (a turn connector in progress continues itself); lane changes blend into
        the neighbour lane over max(20 m, length / 3, LANE_CHANGE_S * speed) (`speed` [m/s]: a lane change
        takes about LANE_CHANGE_S seconds, so a fast one is long). With `siblings`, a pose on a junction connector
        follows the overlapping sibling connector that realises `policy` (`sibling_connector`), if any.
        """
        key = ("reference_line", np.array([x, y, yaw, length, step, speed], dtype=float).tobytes(), Policy(policy),
               bool(siblings))
        return self._memo_reference(key, lambda: self._reference_line(x, y, yaw, policy, length, step, speed, siblings))

    def _memo_reference(self, key: tuple, build) -> Reference | None:
        """`build()` memoised under `key` in the query memo; its points read-only (shared by every caller)."""
        memo = self.query_memo()
        if key not in memo:
            ref = memo[key] = build()
            if ref is not None:
                ref.points.flags.writeable = False
        return memo[key]

    def target_lane_line(self, x: float, y: float, yaw: float, policy: Policy, length: float,
                         step: float = 0.5) -> Reference | None:
        """The line of a lane change's target lane from abreast of the pose (LANE_CHANGE_LEFT / RIGHT), resampled
        every `step` m: where the changing car drives once across (its leader is ahead on it); None when
        infeasible or for other policies."""
        if policy not in (Policy.LANE_CHANGE_LEFT, Policy.LANE_CHANGE_RIGHT):
            return None
        key = ("target_lane_line", np.array([x, y, yaw, length, step], dtype=float).tobytes(), Policy(policy))
        return self._memo_reference(key, lambda: self._reference_line(x, y, yaw, policy, length, step, 0.0, False,
                                                                      target_only=True))

    def _target_lane(self, lane_id: int, s0: float, policy: Policy, length: float):
        """For a lane change from (lane_id, s0): (own lane's line, the target lane's line from abreast of its start,
        the target's lane ids), each `length` m; None without a neighbour across a BROKEN boundary that way."""
        ln = self.lane(lane_id)
        nb = ln.left_neighbor if policy == Policy.LANE_CHANGE_LEFT else ln.right_neighbor
        btype = ln.left_type if policy == Policy.LANE_CHANGE_LEFT else ln.right_type
        if nb is None or btype != BoundaryType.BROKEN:
            return None
        own, _ = self._follow(lane_id, s0, length, self.straight_on)
        _, s_nb, _ = self.project(own[:1], lane_id=nb)
        other, ids_nb = self._follow(nb, float(s_nb[0]), length, self.straight_on)
        return own, other, ids_nb

    def _reference_line(self, x: float, y: float, yaw: float, policy: Policy, length: float, step: float,
                        speed: float, siblings: bool, target_only: bool = False) -> Reference | None:
        lid, s, d = self.project(np.array([[x, y]]), np.array([yaw]))
        lane_id, s0 = int(lid[0]), float(s[0])
        sib = self.sibling_connector(lane_id, x, y, yaw, policy) if siblings else None
        if sib is not None:
            lane_id, s0 = sib
        forward = self.straight_on

        if policy in (Policy.FORWARD, Policy.YIELD):
            poly, ids = self._follow(lane_id, s0, length, forward)
            blend = max(_LANE_CHANGE_MIN_M, LANE_CHANGE_S * speed)  # a merge starts this far before the lane's end
            own, own_ids = self._follow(lane_id, s0, length + blend, forward)
            merge = self._merge_target(own_ids[-1], own[-1]) if arc_length(own)[-1] < length + blend - step else None
            if merge is not None:  # the lane ends beside one that goes on (a lane drop): merge into it
                other, ids_nb = self._follow(merge, float(self.project(own[:1], lane_id=merge)[1][0]), length, forward)
                poly = _merge(resample(own, step), resample(other, step), blend)
                poly = poly[arc_length(poly) <= length]
                ids = own_ids + ids_nb
        elif policy in (Policy.TURN_LEFT, Policy.TURN_RIGHT):
            path = self._turn_path(lane_id, policy, _TURN_SEARCH_M, s0)
            if path is None:
                return None
            queue = list(path[1:])

            def along(lane: Lane):
                return queue.pop(0) if queue else forward(lane)

            poly, ids = self._follow(lane_id, s0, length, along)
        else:
            target = self._target_lane(lane_id, s0, policy, length)
            if target is None:
                return None
            own, other, ids_nb = target
            if target_only:
                line = resample(other, step) if arc_length(other)[-1] > step else other
                return Reference(policy=policy, points=line, lane_ids=tuple(ids_nb),
                                 speed_limit=min(self.lane(i).speed_limit for i in ids_nb))
            own = resample(own, step)
            other = resample(other, step)
            n = min(len(own), len(other))
            sarc = arc_length(own[:n])
            blend_len = min(max(_LANE_CHANGE_MIN_M, length / 3, LANE_CHANGE_S * speed), 0.9 * sarc[-1])
            w = np.clip(sarc / blend_len, 0, 1)
            w = w * w * (3 - 2 * w)  # smoothstep
            poly = (1 - w)[:, None] * own[:n] + w[:, None] * other[:n]
            ids = [lane_id] + ids_nb
        poly = resample(poly, step) if arc_length(poly)[-1] > step else poly
        limit = min(self.lane(i).speed_limit for i in ids)
        return Reference(policy=policy, points=poly, lane_ids=tuple(ids), speed_limit=limit)

    def feasible_policies(self, x: float, y: float, yaw: float, siblings: bool = False) -> list[Policy]:
        """Policies with a reference line from this pose (FORWARD and YIELD always); with `siblings` also the turns
        of overlapping sibling connectors (see `reference_line`)."""
        lid, s, _ = self.project(np.array([[x, y]]), np.array([yaw]))
        ln = self.lane(int(lid[0]))
        out = [Policy.FORWARD, Policy.YIELD]
        for pol in (Policy.TURN_LEFT, Policy.TURN_RIGHT):
            if self._turn_path(ln.lane_id, pol, _TURN_SEARCH_M, float(s[0])) is not None or (
                    siblings and self.sibling_connector(ln.lane_id, x, y, yaw, pol) is not None):
                out.append(pol)
        if ln.left_neighbor is not None and ln.left_type == BoundaryType.BROKEN:
            out.append(Policy.LANE_CHANGE_LEFT)
        if ln.right_neighbor is not None and ln.right_type == BoundaryType.BROKEN:
            out.append(Policy.LANE_CHANGE_RIGHT)
        return out

    def next_stop_line(self, lane_id: int, s: float, search_m: float = 80.0) -> tuple[StopLine, float] | None:
        """First stop line ahead of (lane_id, s) along forward successors, and the distance to it [m]."""
        dist, cur, s_on = 0.0, lane_id, s
        while dist < search_m:
            ahead = [sl for sl in self.stop_lines_on(cur) if sl.s >= s_on - 1e-6]
            if ahead:
                sl = min(ahead, key=lambda q: q.s)
                return sl, dist + sl.s - s_on
            ln = self.lane(cur)
            dist += ln.length - s_on
            if not ln.successors:
                return None
            cur, s_on = self.forward_successor(cur), 0.0
        return None


def _merge(own: np.ndarray, other: np.ndarray, blend_m: float) -> np.ndarray:
    """A path along `own` (a lane that ends) that moves over to the parallel `other` (both resampled at one step from
    abreast starting points) over the last `blend_m` [m] before own's end (its whole length when shorter), then
    follows `other`: a smoothstep of the arc length, point by point as the lane-change reference."""
    end = float(arc_length(own)[-1])
    blend = max(min(blend_m, end), 1e-6)
    w = np.clip((arc_length(other) - (end - blend)) / blend, 0.0, 1.0)
    w = w * w * (3 - 2 * w)
    pad = np.concatenate([own, np.repeat(own[-1:], max(len(other) - len(own), 0), axis=0)])[: len(other)]
    w[len(own):] = 1.0
    return (1 - w)[:, None] * pad + w[:, None] * other
