"""The two-level predictor "ours": policy network -> interpreter -> cost map -> optimization, and its ablations."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from predictor.base import PredictContext, Prediction, check_horizon, stack_tracks, validate_history
from predictor.costmap import build_costmap, red_stop_lines, stop_line_distance
from predictor.features import map_contexts, project_local
from predictor.interpreter import Interpretation, Scene, interpret_modes, yield_spot
from predictor.lane_change import lane_change_probs, lateral_consistent, turn_consistent
from predictor.longitudinal import DriverModel
from predictor.modes import ModeSpec, multimodal_set
from predictor.optimizer import OptimizerParams, optimize_many
from sim.types import FRAME_DT, LightPhase, Policy

ABLATIONS = {
    "ours": {},
    "ours_no_policy": {"use_policy": False},
    "ours_no_opt": {"use_optimization": False},
    "ours_no_static": {"use_static": False},
    "ours_no_moving": {"use_moving": False},
    "ours_no_context": {"use_context": False},
    "ours_no_nonholonomic": {"use_nonholonomic": False},
    "ours_no_spat": {"use_spat": False},  # the lights' current phases only, not their timing
    "ours_handset": {"label": "ours_handset"},  # ours with the hand-set weights and driver model (not fitted)
}


# [m/s] the fastest speed of the policy network's training towns (limits up to 16.7 m/s, speed factors up to
# about 1.2); a vehicle seen faster, or on a lane whose speed limit is above it (a road faster than any training
# town street: a highway), is outside what the network has learned, and gets FORWARD as without a network (a
# checkpoint trained on faster scenes states its own "max_speed" in its config).
NET_MAX_SPEED = 20.0
OFF_MAP_M = 1.0  # [m] a car centre this far outside every mapped lane (its body mostly beyond the edge) is off the map


@dataclass(frozen=True)
class RedCrossing:
    """A predicted crossing of a RED stop line: where along the prediction, how fast, how far ahead now."""

    stop_id: int
    step: int  # index of the first predicted point past the line
    speed: float  # [m/s] predicted speed at the crossing
    distance: float  # [m] current distance before the line
    probability: float = 1.0  # the summed weight of the predicted modes that cross it (`mode_red_crossings`)


def red_crossings(lines: tuple[np.ndarray, np.ndarray, tuple[int, ...]], lanemap, light_phases, state: np.ndarray,
                  points: np.ndarray, h: float, green_in: tuple = ()) -> list[RedCrossing]:
    """Stop lines (points (S, 2), dirs (S, 2), ids) whose light is RED and that the predicted `points` (N, 2) cross
    while it is (with the signal timing `green_in` [s] per light id: before it turns GREEN)."""
    light_of = {sl.stop_id: sl.light_id for sl in lanemap.stop_lines}
    phase_of = {sid: (light_phases[li] if 0 <= li < len(light_phases) else None) for sid, li in light_of.items()}
    out = []
    pts = np.concatenate([np.asarray(state[None, :2], dtype=float), points])
    for sp, sd, sid in zip(*lines):
        if phase_of.get(sid) is None or LightPhase(int(phase_of[sid])) != LightPhase.RED:
            continue
        d, gate = stop_line_distance(pts, sp, sd, 4.0)
        past = np.nonzero((d <= 0) & gate)[0]
        if len(past) and d[0] > 0:
            k = int(past[0])
            green = green_in[light_of[sid]] if 0 <= light_of.get(sid, -1) < len(green_in) else math.inf
            if k * h >= green:  # crosses once the light is GREEN again: no offence
                continue
            out.append(RedCrossing(int(sid), k - 1, float(np.linalg.norm(pts[k] - pts[k - 1]) / h), float(d[0])))
    return out


def mode_red_crossings(lines, lanemap, light_phases, state: np.ndarray, trajs: list[np.ndarray], weights: np.ndarray,
                       h: float, green_in: tuple = ()) -> list[RedCrossing]:
    """The RED stop lines that some of the weighted modes `trajs` (each (N, 2)) cross: per line, the most probable
    crossing mode's crossing, with `probability` the summed weight of the modes that cross it and `speed` their
    weighted mean crossing speed (a warning is a decision on the modes, not on their mean: the mean of a stop and a
    run crosses the line when the run is far less likely than the stop)."""
    by_line: dict[int, list[tuple[float, RedCrossing]]] = {}
    for w, t in zip(weights, trajs):
        for rc in red_crossings(lines, lanemap, light_phases, state, t, h, green_in):
            by_line.setdefault(rc.stop_id, []).append((float(w), rc))
    out = []
    for sid, hits in by_line.items():
        p = sum(w for w, _ in hits)
        top = max(hits, key=lambda wr: wr[0])[1]
        speed = sum(w * rc.speed for w, rc in hits) / p if p > 0 else top.speed
        out.append(RedCrossing(sid, top.step, float(speed), top.distance, float(p)))
    return out


# The point forecast is projected onto the drivable area: the truth lies there, and moving a point onto a convex
# set containing the truth never takes it farther from it (the road is locally convex).
INTO_DRIVABLE = True


def forward_only(points: np.ndarray, guess: np.ndarray, state: np.ndarray) -> tuple[np.ndarray, int]:
    """The trajectory with every backward step (against the guess's direction of travel) removed; and their count.

    The guess never reverses (its speeds are >= 0); the optimization may push a point behind its
    predecessor (e.g. a car stopped close behind another). Cars in traffic do not reverse, so such a
    step keeps only its sideways part.
    """
    x0 = np.asarray(state[None, :2], dtype=float)
    t = guess - np.concatenate([x0, guess[:-1]])
    nrm = np.linalg.norm(t, axis=1)
    if np.all(nrm > 1e-6):
        t = t / nrm[:, None]
    else:
        heading = np.array([math.cos(state[2]), math.sin(state[2])])
        for i in range(len(t)):  # standing parts of the guess keep the last direction of travel
            t[i] = t[i] / nrm[i] if nrm[i] > 1e-6 else (t[i - 1] if i else heading)
    out = np.array(points, dtype=float)
    steps = np.diff(np.concatenate([x0, out]), axis=0)
    if np.all(steps[:, 0] * t[:, 0] + steps[:, 1] * t[:, 1] > 1e-9):  # no step back (clearly): nothing to remove
        return out, 0
    last, fixed = np.asarray(state[:2], dtype=float), 0
    for i in range(len(out)):
        step = out[i] - last
        along = float(step @ t[i])
        if along < 0.0:
            out[i] = last + step - along * t[i]
            fixed += 1
        last = out[i]
    return out, fixed


def no_reversal(points: np.ndarray, state: np.ndarray) -> np.ndarray:
    """The point forecast with every step against the direction of travel before it reduced to its sideways part.

    Each mode is already forward along its own guess (`forward_only`), but their mean (modes heading apart) and
    its projection onto the drivable area (a road's end at the map's edge) can still step back. The first step,
    whose direction is the tracked pose's, is left as it is.
    """
    out = np.array(points, dtype=float)
    steps = np.diff(np.concatenate([np.asarray(state[None, :2], dtype=float), out]), axis=0)
    if np.all(np.einsum("ij,ij->i", steps[1:], steps[:-1]) >= 0.0) and np.all(np.hypot(*steps.T) > 1e-6):
        return out  # every step moves, none against the one before: nothing to do (the common case, vectorized)
    last, direction = np.asarray(state[:2], dtype=float), None
    for i in range(len(out)):
        step = out[i] - last
        if direction is not None and (along := float(step @ direction)) < 0.0:
            out[i] = last + step - along * direction  # the direction of travel stays the one before the reversal
        elif (nrm := float(np.linalg.norm(step))) > 1e-6:
            direction = step / nrm
        last = out[i]
    return out


def heading_anchor(points: np.ndarray, state: np.ndarray, h: float, tau_s: float) -> np.ndarray:
    """Blend the start of a trajectory towards the current heading: p_k = (1 - w_k) p_k + w_k (x_0 + s_k u_0).

    s_k is the trajectory's own distance travelled to step k and u_0 the measured heading, w_k =
    exp(-t_k / tau_s): over the first second a car keeps the direction it is measured to have (a lane
    reference or a mode blend may start off its heading); the distance travelled is kept. tau_s <= 0: none.
    """
    if tau_s <= 0:
        return points
    x0 = np.asarray(state[:2], dtype=float)
    s = np.cumsum(np.linalg.norm(np.diff(np.concatenate([x0[None], points]), axis=0), axis=1))
    u = np.array([math.cos(state[2]), math.sin(state[2])])
    w = np.exp(-h * np.arange(1, len(points) + 1) / tau_s)[:, None]
    return (1.0 - w) * points + w * (x0 + s[:, None] * u)


def green_times(ctx: PredictContext) -> tuple[float, ...]:
    """[s] per light id, the time until the light turns GREEN at `ctx.frame` (0 while GREEN): the signal timing (SPaT)
    of the map's lights, as connected vehicles receive it (`TrafficLight.time_to_green`); () without a map. A light
    whose cycle does not give the phase observed in `ctx.light_phases` (a light held or switched by other means)
    has no usable timing: inf."""
    if ctx.lanemap is None:
        return ()
    seen = tuple(ctx.light_phases)
    return tuple(lt.time_to_green(ctx.frame, FRAME_DT)
                 if i < len(seen) and LightPhase(int(seen[i])) == lt.phase(ctx.frame, FRAME_DT) else math.inf
                 for i, lt in enumerate(ctx.lanemap.lights))


class _Clock:
    """Wall-clock and thread-CPU laps [ms] of the stages of one prediction."""

    def __init__(self) -> None:
        self.wall: dict[str, float] = {}
        self.cpu: dict[str, float] = {}
        self._t, self._c = time.perf_counter(), time.thread_time()

    def lap(self, name: str | None, add: bool = False) -> None:
        t, c = time.perf_counter(), time.thread_time()
        if name is not None:
            self.wall[name] = (t - self._t) * 1e3 + (self.wall.get(name, 0.0) if add else 0.0)
            self.cpu[name] = (c - self._c) * 1e3 + (self.cpu.get(name, 0.0) if add else 0.0)
        self._t, self._c = t, c


@dataclass
class OursPredictor:
    """Two-level predictor (Ding & Shen 2019): anticipated policy -> reference -> cost-map optimization.

    Without a network (or with `use_policy=False`) the policy is FORWARD. `Prediction.info` holds the
    stage times network_ms, interpreter_ms, cost_map_ms, optimization_ms, total_ms (wall clock; thread
    CPU time of the same stages under info["cpu"]), the optimizer's status, iterations, cost per term,
    and the predicted RED stop-line crossings ("red_crossings"). The flags switch parts off
    for the ablations in `ABLATIONS`; `name` follows them. With `use_spat` (and `use_context`) the lights' signal
    timing enters too (`green_times`: a RED line holds only until its light turns GREEN); off: the current phases
    alone, as if they held over the horizon. `ctx.others[j][k]` is taken as agent j's
    position at t + (k + 1) dt (the online predictor aligns the previous round's predictions so).

    Attributes:
        policy_net: a `PolicyNet` (anything with `predict_proba(histories, contexts)` and `config`), or None.
        params: optimizer weights, cost parameters, solver limits.
        grid_shape: cost-map cells (rows, cols).
        resolution: cell size [m], None to cover the guess.
        keep_costmap: put the CostMap into `Prediction.info["costmap"]` (for drawing).
        driver: the longitudinal driver model of the interpreter.
        policy_temperature: the network's probabilities are taken to the power 1 / T (then renormalised over
            the feasible policies) before the modes are chosen and weighted (T > 1 flattens an over-confident
            network, so a likely FORWARD stays a mode beside a confident maneuver; fitted with the weights).
        lane_change_scale: the tempered LANE_CHANGE_LEFT / RIGHT probabilities are multiplied by this (then
            renormalised) before the modes are chosen: < 1 discounts the network's lane-change belief (chosen on
            training towns, `assets/ours_params.json`; 1 leaves the network as it is).
        yield_scale: the same for the tempered YIELD probability.
        give_way_yield_scale: the YIELD scale where a yield is a give-way (`yield_spot`: on a junction-box lane or
            within 60 m of a green or unsignalised stop line ahead); None: yield_scale there too.
        red_yield_scale: the YIELD scale within 60 m of a RED or AMBER stop line ahead (where the light explains
            the stop and the run-or-stop split decides it); None: yield_scale there too.
        lateral_consistency: the network's probabilities are made consistent with the measured lateral motion
            (`lateral_consistent`: no change against a clear sideways motion; a car clearly moving off its lane's
            centre towards an open lane change is changing lanes) before they are tempered (chosen on
            training towns and validation scenes, session 31).
        turn_consistency: (sigma_d [m], sigma_psi [rad]) of `lane_change.turn_consistent`: in a junction box the
            network's straight, left and right beliefs are weighed by how well the pose fits each way out (after
            `lateral_consistent`, before tempering); None: off.
        yield_follows_light: a YIELD's stop at a signalised line is released as the light's own stop is (RED: when it
            turns GREEN, with the signal timing; GREEN: at once; `Scene.yield_release`); off: it holds all horizon.
        lane_change_leader: a lane-change mode follows the nearest vehicle ahead on its target lane
            (`Scene.lane_change_leader`), not the car it pulls out to pass; off: the leader on its blended reference.
        turn_speed: the turn beliefs are weighed by whether the car slows enough for each turn
            (`interpreter.turn_speed_likelihood`, `Scene.turn_speed`); off: the network's beliefs as they are.
        turn_run_speed: only a turn mode's branch that runs a RED / AMBER line is weighed so (`Scene.turn_run_speed`).
        anchor_tau_s: [s] time constant of the measured-heading anchor at the start (`heading_anchor`).
        label: the name, when not derived from the flags (e.g. "ours_handset").
        mode_spec: how `Prediction.modes` is formed (`predictor.modes`): the policy modes (optimized, weighted as
            in the point forecast) and their longitudinal variants, the `k` most probable; the point forecast
            does not depend on it.
        hedge: predict one optimized trajectory per likely feasible policy (up to `max_modes`, each of at
            least 0.1 of the feasible probability) and return their probability-weighted mean (the
            least-squares point forecast; the modes are in `info["modes"]`); off: the most likely policy
            above the interpreter's MIN_POLICY_PROB gate alone.
        lane_change_kinematics: a vehicle beyond the network's training range (a road faster than its towns) gets
            lane-change probabilities from its lateral motion (`predictor.lane_change`) instead of FORWARD alone;
            off by default (on the training highways it helps where drivers pass, and costs the scripted player's
            reversed lane changes more; see the README).

        off_map_hold_s: [s] a vehicle is predicted without the map (see below) only if it was already off the map this
            long ago in its history (0: from the first frame it is off).

    A vehicle whose position lies more than OFF_MAP_M outside every lane and junction polygon of the map (a real
    recording's lane that the map leaves out), now and `off_map_hold_s` earlier, is predicted without the map: the
    map would pull it onto a lane it is not on.
    """

    policy_net: object | None = None
    params: OptimizerParams = field(default_factory=OptimizerParams)
    use_policy: bool = True
    use_optimization: bool = True
    use_static: bool = True
    use_moving: bool = True
    use_context: bool = True
    use_nonholonomic: bool = True
    use_spat: bool = True
    grid_shape: tuple[int, int] = (40, 40)
    resolution: float | None = None
    keep_costmap: bool = False
    driver: DriverModel = field(default_factory=DriverModel)
    hedge: bool = True
    max_modes: int = 3
    lane_change_kinematics: bool = False
    policy_temperature: float = 1.0
    lane_change_scale: float = 1.0
    yield_scale: float = 1.0
    give_way_yield_scale: float | None = None
    red_yield_scale: float | None = None
    lateral_consistency: bool = True
    turn_consistency: tuple[float, float] | None = None
    yield_follows_light: bool = False
    lane_change_leader: bool = False
    turn_speed: bool = False
    turn_run_speed: bool = False
    anchor_tau_s: float = 0.5
    off_map_hold_s: float = 1.0
    label: str = ""
    mode_spec: ModeSpec = field(default_factory=ModeSpec)  # Prediction.modes: policy modes + longitudinal variants

    def __post_init__(self) -> None:
        for name in ("lane_change_scale", "yield_scale", "give_way_yield_scale", "red_yield_scale"):
            v = getattr(self, name)
            if not (v is None and name.endswith("_yield_scale")) and not (math.isfinite(v) and v >= 0):
                raise ValueError(f"OursPredictor {name} = {v!r}; expected a number >= 0")
        if not (math.isfinite(self.off_map_hold_s) and self.off_map_hold_s >= 0):
            raise ValueError(f"OursPredictor off_map_hold_s = {self.off_map_hold_s!r}; expected a number >= 0 [s]")
        w = dict(self.params.weights)
        if not self.use_static:
            w["g"] = w["s"] = 0.0
        if not self.use_moving:
            w["d"] = 0.0
        if not self.use_context:
            w["r"] = 0.0
        if not self.use_nonholonomic:
            w["k"] = w["a"] = 0.0
        self._params = replace(self.params, weights=w)

    @classmethod
    def variant(cls, name: str, policy_net=None, params: OptimizerParams | None = None, **kw) -> OursPredictor:
        """The predictor called `name` (one of ABLATIONS); ValueError lists the known names."""
        if name not in ABLATIONS:
            raise ValueError(f"unknown ours variant {name!r}; expected one of {sorted(ABLATIONS)}")
        return cls(policy_net=policy_net, params=params or OptimizerParams(), **ABLATIONS[name], **kw)

    @property
    def name(self) -> str:
        """"ours" or the ablation's name (`label` when set)."""
        if self.label:
            return self.label
        flags = {k: getattr(self, k) for k in ("use_policy", "use_optimization", "use_static", "use_moving",
                                               "use_context", "use_nonholonomic", "use_spat")}
        off = [k for k, v in flags.items() if not v]
        if not off:
            return "ours"
        for name, kw in ABLATIONS.items():
            if set(kw) == set(off):
                return name
        return "ours_no_" + "_".join(k.removeprefix("use_") for k in off)

    # ------------------------------------------------------------------ policy
    def policy_probs(self, histories: list[np.ndarray], ctx: PredictContext) -> list[np.ndarray | None]:
        """Network probabilities (6,) for each history (one batched call), or None without a network, and for a
        vehicle outside the network's training range (seen faster than its max_speed, or on a lane whose limit is
        above it)."""
        if not (self.use_policy and self.policy_net is not None) or not histories:
            return [None] * len(histories)
        t_obs = int(getattr(self.policy_net, "config", {}).get("t_obs", len(histories[0])))
        batch = np.stack([h[-t_obs:] for h in histories]) if len({min(len(h), t_obs) for h in histories}) == 1 else None
        contexts = None
        if getattr(self.policy_net, "config", {}).get("use_context"):
            if ctx.lanemap is None:  # a map-context net cannot run without a map: FORWARD, as with no net
                return [None] * len(histories)
            contexts = map_contexts(ctx.lanemap, np.stack([h[-1, :3] for h in histories]))
        if batch is None:  # unequal lengths: one call each
            out = [self.policy_net.predict_proba(h[None, -t_obs:], None if contexts is None else contexts[i:i + 1])[0]
                   for i, h in enumerate(histories)]
        else:
            out = list(self.policy_net.predict_proba(batch, contexts))
        return [None if beyond else p for p, beyond in zip(out, self._beyond_network(histories, ctx))]

    def _beyond_network(self, histories: list[np.ndarray], ctx: PredictContext) -> list[bool]:
        """Per history: outside the network's training range, i.e. seen faster than its max_speed within its t_obs
        frames, or on a lane whose limit is above it (a town-trained network read a car behind a leader on a highway
        as YIELD). Lanes are projected only on maps with a lane that fast."""
        config = getattr(self.policy_net, "config", {})
        v_max = float(config.get("max_speed", NET_MAX_SPEED))
        t_obs = int(config.get("t_obs", len(histories[0])))
        fast_road = [False] * len(histories)
        lm = ctx.lanemap
        if lm is not None and lm.derived(("ours", "max_speed_limit"), lambda m: max(ln.speed_limit for ln in m.lanes)) > v_max:
            lanes, _, _ = project_local(lm, np.stack([h[-1, :3] for h in histories]))
            fast_road = [lm.lane(int(k)).speed_limit > v_max for k in lanes]
        return [float(np.max(h[-t_obs:, 3])) > v_max or fast for h, fast in zip(histories, fast_road)]

    def _tempered(self, probs: np.ndarray, spot: str = "") -> np.ndarray:
        """The network's probabilities as the interpreter weighs them: to the power 1 / policy_temperature, the lane
        changes times lane_change_scale and YIELD times yield_scale (give_way_yield_scale / red_yield_scale, when set,
        at such a `yield_spot`), renormalised (unchanged if that would leave nothing)."""
        t = np.asarray(probs, dtype=float) ** (1.0 / self.policy_temperature)
        y = {"give_way": self.give_way_yield_scale, "red": self.red_yield_scale}.get(spot)
        y = self.yield_scale if y is None else y
        if self.lane_change_scale == 1.0 and y == 1.0:
            return t
        scaled = t.copy()
        scaled[[Policy.LANE_CHANGE_LEFT, Policy.LANE_CHANGE_RIGHT]] *= self.lane_change_scale
        scaled[Policy.YIELD] *= y
        total = scaled.sum()
        return scaled / total if total > 0 else t

    def _kinematic(self, hist: np.ndarray, ctx: PredictContext) -> bool:
        """Whether a vehicle without network probabilities gets `lane_change_probs` instead of FORWARD alone: with a
        network (not the no-policy ablation) and `lane_change_kinematics`, beyond the network's range (where
        `policy_probs` leaves it to FORWARD)."""
        if not (self.lane_change_kinematics and self.use_policy and self.policy_net is not None and ctx.lanemap is not None):
            return False
        return self._beyond_network([hist], ctx)[0]

    # ------------------------------------------------------------------ predict
    def predict(self, history: np.ndarray, horizon: int, ctx: PredictContext) -> Prediction:
        """Predict `horizon` points from a (T_obs, 4) history (the Predictor protocol)."""
        return self.predict_many([history], horizon, [ctx])[0]

    def predict_many(self, histories: list[np.ndarray], horizon: int, ctxs: list[PredictContext]) -> list[Prediction]:
        """Predict the vehicles of one frame as one batched round; `ctxs[i]` belongs to `histories[i]`.

        One network call for all vehicles, then each vehicle's interpreter and cost maps, then one solve of
        every mode of every vehicle (`optimize_many`, equal to one at a time), then each vehicle's forecast.
        """
        n = check_horizon(horizon)
        hists = [validate_history(h) for h in histories]
        t0, c0 = time.perf_counter(), time.thread_time()
        probs = self.policy_probs(hists, ctxs[0]) if hists else []
        k = max(len(hists), 1)
        net = ((time.perf_counter() - t0) * 1e3 / k, (time.thread_time() - c0) * 1e3 / k)
        ctxs, probs = off_map(hists, list(ctxs), probs, self.off_map_hold_s)
        if "_low_level" in vars(self):  # an instance override (fit-weights records the problems): one at a time
            return [self._low_level(h, p, n, c, net) for h, p, c in zip(hists, probs, ctxs)]
        return self._round([self._stages(h, p, n, c, net) for h, p, c in zip(hists, probs, ctxs)])

    def _low_level(self, hist: np.ndarray, probs, n: int, ctx: PredictContext, net: tuple[float, float]) -> Prediction:
        """Interpreter, cost map and optimization of one vehicle; `net` is its share of the network time (wall, CPU)."""
        return self._round([self._stages(hist, probs, n, ctx, net)])[0]

    def _round(self, runs: list) -> list[Prediction]:
        """Run the vehicles' `_stages` together: every optimization problem they ask for in one `optimize_many` per
        frame period; each vehicle's optimization_ms (wall, CPU) is its share of that solve."""
        out: list[Prediction | None] = [None] * len(runs)
        asks: dict[int, tuple[float, list]] = {}
        for i, run in enumerate(runs):
            try:
                asks[i] = next(run)
            except StopIteration as stop:
                out[i] = stop.value
        for h in sorted({dt for dt, _ in asks.values()}):
            ids = [i for i, (dt, _) in asks.items() if dt == h]
            t0, c0 = time.perf_counter(), time.thread_time()
            results = iter(optimize_many([q for i in ids for q in asks[i][1]], self._params, h=h))
            share = ((time.perf_counter() - t0) * 1e3 / len(ids), (time.thread_time() - c0) * 1e3 / len(ids))
            for i in ids:
                try:
                    runs[i].send(([next(results) for _ in asks[i][1]], share))
                except StopIteration as stop:
                    out[i] = stop.value
        return out

    def _stages(self, hist: np.ndarray, probs, n: int, ctx: PredictContext, net: tuple[float, float]):
        """One vehicle's stages (a generator returning its Prediction): interpreter and cost maps, then it yields
        (dt, its optimization problems) and is sent (their results, its share of the solve time), then the forecast."""
        clock = _Clock()
        scene = Scene(light_phases=tuple(ctx.light_phases) if self.use_context else (),
                      vehicles=ctx.others if self.use_moving else {},
                      pedestrians=ctx.pedestrians if self.use_moving else {}, model=self.driver,
                      light_ages=tuple(ctx.light_ages), pedestrian_ages=ctx.pedestrian_ages,
                      green_in=green_times(ctx) if self.use_context and self.use_spat else (),
                      yield_release=self.yield_follows_light, lane_change_leader=self.lane_change_leader,
                      turn_speed=self.turn_speed, turn_run_speed=self.turn_run_speed)
        situational = self.give_way_yield_scale is not None or self.red_yield_scale is not None
        spot = yield_spot(ctx.lanemap, hist[-1, :3], ctx.light_phases) if situational and ctx.lanemap is not None else ""
        if probs is not None and self.lateral_consistency and ctx.lanemap is not None:
            probs = lateral_consistent(ctx.lanemap, hist, ctx.dt, probs)
        if probs is not None and self.turn_consistency is not None and ctx.lanemap is not None:
            probs = turn_consistent(ctx.lanemap, hist[-1, :3], probs, self.turn_consistency)
        tempered = None if probs is None else self._tempered(probs, spot)
        if probs is None and self._kinematic(hist, ctx):  # beyond the network: lane changes from the lateral motion
            probs = tempered = lane_change_probs(ctx.lanemap, hist, ctx.dt)
        modes = interpret_modes(ctx.lanemap, hist, tempered, n=n, h=ctx.dt, speed_limit=self.use_context, scene=scene,
                                gate=not self.hedge, max_modes=self.max_modes if self.hedge else 1)
        it: Interpretation = modes[0]
        clock.lap("interpreter_ms")
        info = {"candidates": [(c.policy.name, c.probability) for c in it.candidates]}
        trajs, status = [m.guess for m in modes], "guess (no optimization)"
        if ctx.lanemap is not None and self.use_optimization:
            others = stack_tracks(ctx.others, len(modes[0].guess), min_rows=1) if self.use_moving else None
            cms = [build_costmap(ctx.lanemap, hist[-1, :3], mode.guess, mode.reference, mode.v_des,
                                 light_phases=ctx.light_phases, obstacles=ctx.obstacles,
                                 others=others, params=self._params.cost,
                                 shape=self.grid_shape, resolution=self.resolution,
                                 max_agents=self._params.max_agents, stop_ids=mode.stop_ids,
                                 stop_release=dict(zip(mode.stop_ids, mode.stop_release))) for mode in modes]
            clock.lap("cost_map_ms")
            results, share = yield ctx.dt, [(cm, mode.guess, hist[-1]) for cm, mode in zip(cms, modes)]
            clock.lap(None)  # the round's solve ran meanwhile: this vehicle's share of it is `share`
            clock.wall["optimization_ms"], clock.cpu["optimization_ms"] = share
            fixed = 0
            for k, (mode, res) in enumerate(zip(modes, results)):
                trajs[k], nfix = forward_only(res.trajectory, mode.guess, hist[-1])
                fixed += nfix
            if self.keep_costmap:
                info["costmap"] = cms[0]
            res = results[0]
            status = res.status
            info.update(iterations=res.iterations, success=res.success, cost_per_term=res.cost_per_term,
                        initial_cost=res.initial_cost, reverse_steps_removed=fixed)
        elif ctx.lanemap is None:
            status = "guess (no map)"
        w = np.array([m.weight for m in modes], dtype=float)
        w = w / w.sum() if w.sum() > 0 else np.full(len(modes), 1.0 / len(modes))
        points = np.tensordot(w, np.stack(trajs), axes=1)  # the mean of the modes: the least-squares point forecast
        points = heading_anchor(points, hist[-1], ctx.dt, self.anchor_tau_s)
        if ctx.lanemap is not None and INTO_DRIVABLE:  # the mean of a turning and a straight mode may cut a corner
            points = ctx.lanemap.into_drivable(points)
        points = no_reversal(points, hist[-1])
        info["modes"] = [(m.policy.name, float(wk), t) for m, wk, t in zip(modes, w, trajs)]
        multi = multimodal_set([heading_anchor(t, hist[-1], ctx.dt, self.anchor_tau_s) for t in trajs], w,
                               tuple(m.policy.name for m in modes), hist[-1], ctx.dt, self.mode_spec)
        if ctx.lanemap is not None and self.use_optimization:
            lines = red_stop_lines(ctx.lanemap, it.reference, ctx.light_phases, self._params.cost, hist[-1, :2])
            info["red_crossings"] = mode_red_crossings(lines, ctx.lanemap, ctx.light_phases, hist[-1], trajs, w, ctx.dt,
                                                       scene.green_in)
        info["status"] = status
        clock.wall["network_ms"], clock.cpu["network_ms"] = net
        clock.lap("forecast_ms")  # the modes' mean, its anchor and projections, the multimodal set, red crossings
        for d in (clock.wall, clock.cpu):
            d["total_ms"] = sum(d.values())
        info.update(clock.wall)
        info["cpu"] = dict(clock.cpu)
        return Prediction(method=self.name, points=points, policy=Policy(it.policy),
                          policy_probs=None if probs is None else np.asarray(probs, dtype=float), info=info,
                          modes=multi)


STAGE_KEYS = ("network_ms", "interpreter_ms", "cost_map_ms", "optimization_ms", "forecast_ms", "total_ms")  # info[...]


def off_map(hists: list[np.ndarray], ctxs: list[PredictContext], probs: list, hold_s: float = 0.0
            ) -> tuple[list[PredictContext], list]:
    """The round's contexts and network probabilities with the map (and the probabilities) taken away from each
    vehicle whose position lies more than OFF_MAP_M outside every lane and junction polygon of its map, now and
    `hold_s` [s] earlier in its history (its oldest row if the history is shorter): the map does not cover where it
    drives (a recording's lane that the map leaves out), and would pull it onto a lane it is not on. A car just over
    its lane's edge (hugging the curb, or a noisy track), or one that has just left the mapped area (a wide turn), keeps
    the map. One polygon query for the vehicles sharing a map (and a nearest-point search for those outside)."""
    by_map: dict[int, list[int]] = {}
    for i, c in enumerate(ctxs):
        if c.lanemap is not None:
            by_map.setdefault(id(c.lanemap), []).append(i)
    for ids in by_map.values():
        lm = ctxs[ids[0]].lanemap
        far = list(ids)
        for back in (0.0, hold_s) if hold_s > 0 else (0.0,):
            if not far:
                break
            rows = [min(round(back / ctxs[i].dt), len(hists[i]) - 1) for i in far]
            pts = np.stack([hists[i][-1 - r, :2] for i, r in zip(far, rows)])
            out = np.flatnonzero(~lm.inside_drivable(pts))
            gap = np.hypot(*(lm.into_drivable(pts[out], margin=0.0) - pts[out]).T) if len(out) else np.zeros(0)
            far = [far[k] for k in out[(gap > OFF_MAP_M) | (gap == 0.0)].tolist()]  # 0: no polygon within the radius
        for i in far:
            ctxs[i], probs[i] = replace(ctxs[i], lanemap=None), None
    return ctxs, probs


def stage_times(pred: Prediction) -> dict[str, float]:
    """The per-stage timings [ms] recorded in a prediction's info (missing stages read 0)."""
    return {k: float(pred.info.get(k, 0.0)) for k in STAGE_KEYS}


__all__ = ["ABLATIONS", "STAGE_KEYS", "OursPredictor", "RedCrossing", "mode_red_crossings", "no_reversal", "red_crossings", "stage_times"]
