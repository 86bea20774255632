"""The two-level predictor "ours": policy network -> interpreter -> cost map -> optimization, and its ablations."""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from predictor.base import PredictContext, Prediction, check_horizon, validate_history
from predictor.costmap import CostMap, build_costmap, stop_line_distance
from predictor.features import map_contexts
from predictor.interpreter import Interpretation, interpret, trajectory_along, yield_profile
from predictor.optimizer import OptimizerParams, optimize
from sim.types import LightPhase, Policy

ABLATIONS = {
    "ours": {},
    "ours_no_policy": {"use_policy": False},
    "ours_no_opt": {"use_optimization": False},
    "ours_no_static": {"use_static": False},
    "ours_no_moving": {"use_moving": False},
    "ours_no_context": {"use_context": False},
    "ours_no_nonholonomic": {"use_nonholonomic": False},
}


@dataclass(frozen=True)
class RedCrossing:
    """A predicted crossing of a RED stop line: where along the prediction, how fast, how far ahead now."""

    stop_id: int
    step: int  # index of the first predicted point past the line
    speed: float  # [m/s] predicted speed at the crossing
    distance: float  # [m] current distance before the line


def red_crossings(costmap: CostMap, lanemap, light_phases, state: np.ndarray, points: np.ndarray,
                  h: float) -> list[RedCrossing]:
    """Stop lines of the cost map whose light is RED and that the predicted `points` (N, 2) cross."""
    phase_of = {sl.stop_id: (light_phases[sl.light_id] if 0 <= sl.light_id < len(light_phases) else None)
                for sl in lanemap.stop_lines}
    out = []
    pts = np.concatenate([np.asarray(state[None, :2], dtype=float), points])
    for sid, sp, sd in zip(costmap.stop_ids, costmap.stop_points, costmap.stop_dirs):
        if phase_of.get(sid) is None or LightPhase(int(phase_of[sid])) != LightPhase.RED:
            continue
        d, gate = stop_line_distance(pts, sp, sd, 4.0)
        past = np.nonzero((d <= 0) & gate)[0]
        if len(past) and d[0] > 0:
            k = int(past[0])
            out.append(RedCrossing(int(sid), k - 1, float(np.linalg.norm(pts[k] - pts[k - 1]) / h), float(d[0])))
    return out


class _Clock:
    """Wall-clock and thread-CPU laps [ms] of the stages of one prediction."""

    def __init__(self) -> None:
        self.wall: dict[str, float] = {}
        self.cpu: dict[str, float] = {}
        self._t, self._c = time.perf_counter(), time.thread_time()

    def lap(self, name: str | None) -> None:
        t, c = time.perf_counter(), time.thread_time()
        if name is not None:
            self.wall[name] = (t - self._t) * 1e3
            self.cpu[name] = (c - self._c) * 1e3
        self._t, self._c = t, c


@dataclass
class OursPredictor:
    """Two-level predictor (Ding & Shen 2019): anticipated policy -> reference -> cost-map optimization.

    Without a network (or with `use_policy=False`) the policy is FORWARD. `Prediction.info` holds the
    stage times network_ms, interpreter_ms, cost_map_ms, optimization_ms, total_ms (wall clock; thread
    CPU time of the same stages under info["cpu"]), the optimizer's status, iterations, cost per term,
    and the predicted RED stop-line crossings ("red_crossings"). The flags switch parts off
    for the ablations in `ABLATIONS`; `name` follows them. `ctx.others[j][k]` is taken as agent j's
    position at t + (k + 1) dt (the online predictor aligns the previous round's predictions so).

    Attributes:
        policy_net: a `PolicyNet` (anything with `predict_proba(histories, contexts)` and `config`), or None.
        params: optimizer weights, cost parameters, solver limits.
        grid_shape: cost-map cells (rows, cols).
        resolution: cell size [m], None to cover the guess.
        keep_costmap: put the CostMap into `Prediction.info["costmap"]` (for drawing).
    """

    policy_net: object | None = None
    params: OptimizerParams = field(default_factory=OptimizerParams)
    use_policy: bool = True
    use_optimization: bool = True
    use_static: bool = True
    use_moving: bool = True
    use_context: bool = True
    use_nonholonomic: bool = True
    grid_shape: tuple[int, int] = (40, 40)
    resolution: float | None = None
    keep_costmap: bool = False

    def __post_init__(self) -> None:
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
        """"ours" or the ablation's name."""
        flags = {k: getattr(self, k) for k in ("use_policy", "use_optimization", "use_static", "use_moving",
                                               "use_context", "use_nonholonomic")}
        off = [k for k, v in flags.items() if not v]
        if not off:
            return "ours"
        for name, kw in ABLATIONS.items():
            if set(kw) == set(off):
                return name
        return "ours_no_" + "_".join(k.removeprefix("use_") for k in off)

    # ------------------------------------------------------------------ policy
    def policy_probs(self, histories: list[np.ndarray], ctx: PredictContext) -> list[np.ndarray | None]:
        """Network probabilities (6,) for each history (one batched call), or None without a network."""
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
            return [self.policy_net.predict_proba(h[None, -t_obs:], None if contexts is None else contexts[i:i + 1])[0]
                    for i, h in enumerate(histories)]
        return list(self.policy_net.predict_proba(batch, contexts))

    # ------------------------------------------------------------------ predict
    def predict(self, history: np.ndarray, horizon: int, ctx: PredictContext) -> Prediction:
        """Predict `horizon` points from a (T_obs, 4) history (the Predictor protocol)."""
        return self.predict_many([history], horizon, [ctx])[0]

    def predict_many(self, histories: list[np.ndarray], horizon: int, ctxs: list[PredictContext]) -> list[Prediction]:
        """Predict several vehicles of one frame, batching the network; `ctxs[i]` belongs to `histories[i]`."""
        n = check_horizon(horizon)
        hists = [validate_history(h) for h in histories]
        t0, c0 = time.perf_counter(), time.thread_time()
        probs = self.policy_probs(hists, ctxs[0]) if hists else []
        k = max(len(hists), 1)
        net = ((time.perf_counter() - t0) * 1e3 / k, (time.thread_time() - c0) * 1e3 / k)
        return [self._low_level(h, p, n, c, net) for h, p, c in zip(hists, probs, ctxs)]

    def _alternative_starts(self, cm: CostMap, it: Interpretation, state: np.ndarray, n: int, h: float):
        """Other homotopy classes worth a solve: stopping before a repelling stop line the guess runs.

        The local optimization cannot move a trajectory from one side of a stop line to the other; the
        cost of the two optima decides whether the vehicle stops (slow, far) or runs the light (fast, near).
        """
        if not self.use_context or self._params.weights["r"] == 0:
            return []
        out = []
        for sp, sd in zip(cm.stop_points, cm.stop_dirs):
            d_now = float(stop_line_distance(state[:2], sp, sd, np.inf)[0])
            d_end, gate = stop_line_distance(it.guess, sp, sd, self._params.cost.stop_half_width)
            if d_now > 0 and np.any((d_end <= 0) & gate):
                speeds = yield_profile(max(float(state[3]), 0.0), n, h, d_now, decel_range=(0.1, 50.0))
                out.append(("stop", trajectory_along(it.reference, state[:3], speeds, max(float(state[3]), 0.0), h)[0]))
                break
        return out

    def _low_level(self, hist: np.ndarray, probs, n: int, ctx: PredictContext, net: tuple[float, float]) -> Prediction:
        """Interpreter, cost map and optimization of one vehicle; `net` is its share of the network time (wall, CPU)."""
        clock = _Clock()
        it: Interpretation = interpret(ctx.lanemap, hist, probs, n=n, h=ctx.dt, speed_limit=self.use_context)
        clock.lap("interpreter_ms")
        info = {"candidates": [(c.policy.name, c.probability) for c in it.candidates]}
        points, status = it.guess, "guess (no optimization)"
        if ctx.lanemap is not None and self.use_optimization:
            cm = build_costmap(ctx.lanemap, hist[-1, :3], it.guess, it.reference, it.v_des,
                               light_phases=ctx.light_phases, obstacles=ctx.obstacles,
                               others=ctx.others if self.use_moving else None, params=self._params.cost,
                               shape=self.grid_shape, resolution=self.resolution,
                               max_agents=self._params.max_agents)
            clock.lap("cost_map_ms")
            res, start = optimize(cm, it.guess, hist[-1], self._params, h=ctx.dt), "policy"
            for name, guess in self._alternative_starts(cm, it, hist[-1], n, ctx.dt):
                alt = optimize(cm, guess, hist[-1], self._params, h=ctx.dt)
                if alt.success and alt.cost < res.cost:
                    res, start = alt, name
            clock.lap("optimization_ms")
            info["start"] = start
            points, status = res.trajectory, res.status
            info.update(iterations=res.iterations,
                        success=res.success, cost_per_term=res.cost_per_term, initial_cost=res.initial_cost,
                        red_crossings=red_crossings(cm, ctx.lanemap, ctx.light_phases, hist[-1], points, ctx.dt))
            if self.keep_costmap:
                info["costmap"] = cm
        elif ctx.lanemap is None:
            status = "guess (no map)"
        info["status"] = status
        clock.wall["network_ms"], clock.cpu["network_ms"] = net
        clock.lap(None)
        for d in (clock.wall, clock.cpu):
            d["total_ms"] = sum(d.values())
        info.update(clock.wall)
        info["cpu"] = dict(clock.cpu)
        return Prediction(method=self.name, points=points, policy=Policy(it.policy),
                          policy_probs=None if probs is None else np.asarray(probs, dtype=float), info=info)


def stage_times(pred: Prediction) -> dict[str, float]:
    """The per-stage timings [ms] recorded in a prediction's info (missing stages read 0)."""
    return {k: float(pred.info.get(k, 0.0)) for k in ("network_ms", "interpreter_ms", "cost_map_ms",
                                                       "optimization_ms", "total_ms")}


__all__ = ["ABLATIONS", "OursPredictor", "RedCrossing", "red_crossings", "stage_times"]
