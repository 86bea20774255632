"""Whether a light's known phases agree with the traffic seen at it: a sequential test on stop-line crossings.

A recording's (or a map's) signal timing may not be the real one: a converted dataset whose cycles were drawn
by hand, an actuated signal read as fixed. `LightCheck` watches every observed vehicle cross the stop lines of
each light. A crossing while the light has shown RED for longer than `grace_s` contradicts its phases; a
crossing at GREEN or AMBER agrees. Each crossing adds its log-likelihood ratio of "the phases are not this
light's" (a crossing then sees RED about `p_red_unrelated` of the time) against "they are" (where a car
crosses deep into RED with probability `p_late_run`) to the light's score; once the score reaches
`threshold` the light's phases are no longer used, and once the sum over all lights does (a map's signal plan is
usually right or wrong as a whole: a converted dataset's cycles), no light's are: the light is passed on as GREEN (no stop is predicted for
it, as at an uncontrolled line) for the rest of the run. Each vehicle counts once per line, a noisy position
near the line keeps the side it came from, and a crossing of a line whose lane may turn right is scored only
once the vehicle is 10 m on and did not turn right (a right turn on RED is legal in many places). The decision is sticky: a timing once contradicted
is not trusted again. One red runner (a scripted offence) scores log(0.5 / 0.02) = 3.2 < 5 and changes
nothing; two late red crossings do, unless several agreeing crossings came first.

The same check runs in the simulator's online predictor and in `evaluate-real`, on the vehicles' observed
positions; it changes what ours (the only method that reads the lights) is given, never the baselines.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from sim.types import LightPhase, Policy

GRACE_S = 2.0  # [s] of RED after which a crossing contradicts the phases (an amber runner is later than this rarely)
P_LATE_RUN = 0.02  # a crossing of a correctly timed light more than GRACE_S into RED
P_RED_UNRELATED = 0.5  # a crossing of a light whose phases are unrelated to the traffic: RED about half the time
THRESHOLD = 5.0  # log-likelihood ratio at which a light's phases are dropped (about two late red crossings)
MAX_STEP_M = 20.0  # [m] a vehicle further than this from the line at either observation does not cross it
SIDE_MARGIN_M = 0.5  # [m] beyond the stop line's ends that still counts as crossing it
BAND_M = 0.5  # [m] either side of the line where a noisy position keeps the side it came from
RESOLVE_M = 10.0  # [m] past the crossing point at which the way a vehicle went is judged
RIGHT_TURN_DEG = 20.0  # [deg] to the right of the lane's direction: a right turn (on RED: often legal), not scored


@dataclass
class LightCheck:
    """Per-run check of the lights of `lanemap` against the crossings of observed vehicles (see module doc)."""

    lanemap: object
    grace_s: float = GRACE_S
    threshold: float = THRESHOLD
    p_late_run: float = P_LATE_RUN
    p_red_unrelated: float = P_RED_UNRELATED
    score: dict = field(default_factory=dict)  # light id -> log-likelihood ratio so far
    crossings: dict = field(default_factory=dict)  # light id -> [agreeing, contradicting] crossings
    dropped: dict = field(default_factory=dict)  # light id -> frame its phases were dropped
    total: float = 0.0  # the log-likelihood ratio summed over every light (the map's signal plan)

    def __post_init__(self) -> None:
        lines = [sl for sl in getattr(self.lanemap, "stop_lines", ()) if sl.light_id >= 0]
        self._light = np.array([sl.light_id for sl in lines], dtype=int)
        pts, dirs, half = [], [], []
        for sl in lines:
            p = self.lanemap.frenet_to_xy(sl.lane_id, np.array([sl.s]), np.array([0.0]))[0]
            yaw = float(self.lanemap.lane_heading(sl.lane_id, np.array([sl.s]))[0])
            pts.append(p)
            dirs.append([math.cos(yaw), math.sin(yaw)])
            half.append(0.5 * math.dist(sl.p0, sl.p1) + SIDE_MARGIN_M)
        self._p = np.array(pts, dtype=float).reshape(-1, 2)
        self._u = np.array(dirs, dtype=float).reshape(-1, 2)
        self._half = np.array(half, dtype=float)
        pols = [self.lanemap.lane(sl.lane_id).successor_policies for sl in lines]
        self._right = [not ps or Policy.TURN_RIGHT in ps for ps in pols]  # a right turn may leave this line
        self._side: dict[int, np.ndarray] = {}  # vehicle id -> per line +1 before it, -1 past it, 0 away from it
        self._crossed: set[tuple[int, int]] = set()  # (vehicle, line) pairs already crossed: each counts once
        self._pending: list[tuple] = []  # crossings waiting for the way the vehicle went
        self._red_since: dict[int, int] = {}  # light id -> frame its RED was first seen (a lower bound if unseen)
        self._agree = math.log((1.0 - self.p_red_unrelated) / (1.0 - self.p_late_run))
        self._contradict = math.log(self.p_red_unrelated / self.p_late_run)

    def update(self, frame: int, dt: float, positions: Mapping[int, np.ndarray], phases) -> tuple:
        """Score the crossings since the last update; return `phases` with every dropped light as GREEN."""
        phases = tuple(LightPhase(int(p)) for p in phases)
        for i, ph in enumerate(phases):
            if ph != LightPhase.RED:
                self._red_since.pop(i, None)
            else:
                self._red_since.setdefault(i, frame)
        if len(self._p) and positions:
            ids = sorted(positions)
            xy = np.array([positions[k] for k in ids], dtype=float).reshape(-1, 2)
            rel = xy[:, None, :] - self._p[None]
            d = -np.einsum("nsk,sk->ns", rel, self._u)  # > 0 before the line (upstream), < 0 past it
            lat = np.abs(rel[..., 0] * self._u[None, :, 1] - rel[..., 1] * self._u[None, :, 0])
            near = (np.abs(d) <= MAX_STEP_M) & (lat <= self._half)  # else: far from the line or beside it, no side
            side = np.where(near, np.sign(d), 0).astype(int)
            band = near & (np.abs(d) <= BAND_M)  # a noisy position at the line keeps the side it came from
            for row, aid in enumerate(ids):
                prev = self._side.get(aid)
                now = side[row]
                if prev is not None:
                    now[band[row]] = prev[band[row]]
                    for s_ix in np.nonzero((prev == 1) & (now == -1))[0]:
                        if (aid, int(s_ix)) not in self._crossed and self._light[s_ix] < len(phases):
                            self._crossed.add((aid, int(s_ix)))
                            self._pending.append((aid, int(s_ix), phases[self._light[s_ix]],
                                                  self._red_s(int(self._light[s_ix]), frame, dt), xy[row].copy()))
                self._side[aid] = now
            self._resolve(positions, frame)
        return tuple(LightPhase.GREEN if i in self.dropped else ph for i, ph in enumerate(phases))

    def _red_s(self, light: int, frame: int, dt: float) -> float:
        """[s] the light has shown RED (since first seen RED, a lower bound where its start was not seen)."""
        return (frame - self._red_since[light]) * dt if light in self._red_since else -math.inf

    def _resolve(self, positions: Mapping[int, np.ndarray], now: int) -> None:
        """Score the pending crossings: at once where the line's lane has no right-turn successor, else once the
        vehicle is RESOLVE_M past the crossing point, unless it turned right (the way it went leaves the lane's
        direction by more than RIGHT_TURN_DEG to the right; a right turn on RED is legal in many places). A
        vehicle no longer observed drops its pending crossings."""
        keep = []
        for item in self._pending:
            aid, s_ix, phase, red_s, at = item
            if aid not in positions:
                continue
            way = np.asarray(positions[aid], dtype=float) - at
            if self._right[s_ix] and float(np.hypot(*way)) < RESOLVE_M:
                keep.append(item)
                continue
            u = self._u[s_ix]
            angle = math.degrees(math.atan2(u[0] * way[1] - u[1] * way[0], float(u @ way))) if way.any() else 0.0
            if not self._right[s_ix] or angle > -RIGHT_TURN_DEG:
                self._score(int(self._light[s_ix]), now, phase, red_s)
        self._pending = keep

    def _score(self, light: int, frame: int, phase: LightPhase, red_s: float) -> None:
        """Add one crossing (at `phase`, `red_s` into RED) of `light`'s lines, scored at `frame`."""
        if light in self.dropped:
            return
        late = phase == LightPhase.RED and red_s > self.grace_s
        counts = self.crossings.setdefault(light, [0, 0])
        counts[int(late)] += 1
        step = self._contradict if late else self._agree
        self.score[light] = self.score.get(light, 0.0) + step
        self.total += step
        if self.score[light] >= self.threshold:
            self.dropped[light] = frame
        if self.total >= self.threshold:  # the map's signal plan as a whole: every light's phases go
            for li in sorted(set(self._light.tolist()) - set(self.dropped)):
                self.dropped[li] = frame

    def report(self) -> dict:
        """{"checked_lights", "score" (the sum over all lights), "dropped": {light id: frame}, "crossings": {light
        id: [agreeing, contradicting]}}."""
        return {"checked_lights": int(len(set(self._light.tolist()))), "score": round(float(self.total), 3),
                "dropped": {int(k): int(v) for k, v in sorted(self.dropped.items())},
                "crossings": {int(k): list(v) for k, v in sorted(self.crossings.items())}}
