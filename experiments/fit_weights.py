"""`trajpred fit-weights`: learn ours' cost-term weights and driver model from training towns (inverse optimal control).

Method (prediction error through the casadi solve): training-town episodes (seeds below the evaluation
seeds) run closed loop; at every scored frame the online predictor's inputs of each observed vehicle
(tracked history, context, network probabilities) and its true future are kept. The objective is the mean
squared displacement error at 1, 2, 3 and 4 s of ours' optimized prediction on those problems; a
coordinate search over the term weights w of Eq. (7) (log steps) and the longitudinal driver model
(`predictor.longitudinal.DriverModel`) keeps a step only when it lowers the objective. Each evaluation
re-solves every problem, so the weights are judged by what they do to the optimized trajectories, not by
a surrogate. The result is written as JSON (`assets/ours_params.json`), which `predictor.registry` loads
for "ours"; "ours_handset" keeps the hand-set values for the comparison on held-out towns.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from experiments.io import atomic_write_text

ASSETS = Path(__file__).resolve().parents[1] / "assets"
TEMPERATURE_STEPS = (0.7, 1.5, 2.0, 3.0)  # multiplicative trial steps of the modes' policy temperature
ANCHOR_STEPS = (0.5, 2.0)  # multiplicative trial steps of the heading anchor's time constant
WEIGHT_STEPS = (0.25, 0.5, 2.0, 4.0)  # multiplicative trial steps of a term weight
SCENARIOS = ("random_town", "random_highway", "highway_traffic", "highway_overtaking", "highway_jam", "highway_jam_reactive")  # the seeded training scenes fit-weights can collect problems on
DRIVER_STEPS = {  # trial values relative to the current one (multiplicative), per driver-model field
    "cruise_factor": (0.9, 0.95, 1.05, 1.1),
    "limit_weight": (0.25, 0.5, 1.5, 2.0),
    "a_max": (0.6, 0.8, 1.25, 1.6),
    "b_comf": (0.7, 1.4),
    "headway_s": (0.6, 0.8, 1.25, 1.6),
    "s0": (0.5, 2.0),
    "accel_tau_s": (0.5, 2.0),
    "run_decel": (0.8, 1.25),  # the hard rule (run_prior 0)
    "run_prior": (0.5, 2.0),
    "run_sigma": (0.75, 1.33),
    "free_headway_s": (0.5, 2.0),
    "headway_min_s": (0.5, 2.0),
    "pace_accel": (0.5, 2.0),
    "gap_accept_s": (0.6, 1.5),
    "approach_evidence": (0.5, 2.0),
}


def collect_problems(seeds: list[int], seconds: float, predictor, stride: int = 10,
                     scenario: str = "random_town", others: str = "predicted") -> list[tuple]:
    """(history, probs, ctx, true future (40, 2)) of every vehicle the observer predicts at scored frames of the
    seeded `scenario` ("random_town" or "random_highway") of each seed. `others` "cv" replaces the moving obstacles
    of the vehicles predicted in the same round (the online predictor's previous-round predictions of them) by
    constant-velocity tracks of their tracked states (the comparison in the README's calibration section)."""
    from controllers.build import run_episode
    from predictor.evaluation import cv_track
    from predictor.online import OnlinePredictor
    from sim.scenario import get_scenario
    from sim.types import OBSERVER_ID

    out = []
    for seed in seeds:
        box: dict = {}

        def grab(snapshot, world, box=box):
            if "obstacles" not in box:
                box["obstacles"] = tuple(o.footprint() for o in world.spec.obstacles)

        res = run_episode(get_scenario(scenario, seed), seconds=seconds, callbacks=(grab,))
        truth: dict = {}
        for s in res.snapshots:
            for a in s.agents:
                truth.setdefault(a.agent_id, {})[s.frame] = (a.x, a.y)
        online = OnlinePredictor(res.lanemap, [predictor], obstacles=box.get("obstacles", ()), seed=seed)
        seen: list = []
        orig = predictor._low_level

        def spy(hist, probs, n, ctx, net, seen=seen, orig=orig):
            seen.append((hist, probs, ctx))
            return orig(hist, probs, n, ctx, net)

        predictor._low_level = spy
        try:
            for s in res.snapshots:
                seen.clear()
                preds = online.update(s, OBSERVER_ID)
                if s.frame % stride:
                    continue
                cv = {aid: cv_track(hist[-1, :2], hist[-1, 2], hist[-1, 3], 40)
                      for (hist, _, _), aid in zip(seen, sorted(preds))} if others == "cv" else {}
                for (hist, probs, ctx), aid in zip(seen, sorted(preds)):
                    fut = [truth[aid].get(s.frame + k) for k in range(1, 41)]
                    if cv:
                        ctx = replace(ctx, others={**ctx.others, **{o: t for o, t in cv.items() if o != aid}})
                    if all(f is not None for f in fut):
                        out.append((hist, probs, ctx, np.array(fut)))
        finally:
            del predictor._low_level
    return out


SCORED_ROWS = (9, 19, 29, 39)  # future rows scored by `objective`: 1, 2, 3 and 4 s ahead


def objective(predictor, problems: list[tuple]) -> float:
    """Mean squared displacement error [m^2] at 1, 2, 3 and 4 s of `predictor` on the problems.

    A problem's true future (H, 2) may be shorter than 4 s or have NaN rows (a recording without a position at that
    step, `experiments.real.real_problems`): the mean is then over the scored rows it has."""
    err = []
    for hist, probs, ctx, fut in problems:
        rows = [k for k in SCORED_ROWS if k < len(fut)]
        p = predictor._low_level(hist, probs, len(fut), ctx, (0.0, 0.0)).points
        err.append(np.sum((p[rows] - fut[rows]) ** 2, axis=1))
    flat = np.concatenate(err) if err else np.zeros(0)
    flat = flat[np.isfinite(flat)]
    if not len(flat):
        raise ValueError("objective: no problem has a true position 1, 2, 3 or 4 s ahead; expected at least one")
    return float(np.mean(flat))


def fit(problems: list[tuple], base, passes: int = 2, log=print) -> tuple[dict, dict, dict, float, float]:
    """Coordinate search from `base` (an OursPredictor); returns (weights, driver fields, the predictor's fitted
    fields (policy_temperature, anchor_tau_s; lane_change_scale and yield_scale carried from `base` unsearched), start J, final J)."""
    from predictor.longitudinal import DriverModel
    from predictor.optimizer import OptimizerParams

    weights, driver = dict(base.params.weights), asdict(base.driver)
    temp, anchor = base.policy_temperature, base.anchor_tau_s

    def make(w, d, t=None, anchor=None):
        return replace(base, params=replace(base.params, weights=w), driver=DriverModel(**d),
                       policy_temperature=temp if t is None else t, anchor_tau_s=anchor_of(anchor))

    def anchor_of(a):
        return anchor if a is None else a

    best = j0 = objective(make(weights, driver), problems)
    log(f"start: J = {j0:.3f} m^2")
    for _ in range(passes):
        improved = False
        for step in TEMPERATURE_STEPS:
            j = objective(make(weights, driver, temp * step), problems)
            if j < best - 1e-4:
                best, temp, improved = j, temp * step, True
                log(f"policy_temperature = {temp:.3g}: J = {j:.3f}")
        for step in ANCHOR_STEPS:
            j = objective(make(weights, driver, anchor=anchor * step), problems)
            if j < best - 1e-4:
                best, anchor, improved = j, anchor * step, True
                log(f"anchor_tau_s = {anchor:.3g}: J = {j:.3f}")
        for term in [t for t in weights if t != "v"]:  # w_v = 1 sets the scale
            for step in WEIGHT_STEPS:
                w = dict(weights, **{term: weights[term] * step})
                j = objective(make(w, driver), problems)
                if j < best - 1e-4:
                    best, weights, improved = j, w, True
                    log(f"w_{term} = {w[term]:.3g}: J = {j:.3f}")
        for name, steps in DRIVER_STEPS.items():
            for step in steps:
                d = dict(driver, **{name: driver[name] * step})
                try:
                    j = objective(make(weights, d), problems)
                except ValueError:  # outside the field's range (e.g. a share above 1)
                    continue
                if j < best - 1e-4:
                    best, driver, improved = j, d, True
                    log(f"{name} = {d[name]:.3g}: J = {j:.3f}")
        if not improved:
            break
    OptimizerParams(weights=weights)  # validates
    return (weights, driver, {"policy_temperature": temp, "anchor_tau_s": anchor,
                             "lane_change_scale": base.lane_change_scale, "yield_scale": base.yield_scale},
            j0, best)  # the scales are carried, not searched


def _run(args: argparse.Namespace) -> int:
    import torch

    from predictor.ours import OursPredictor
    from predictor.registry import build_predictors, load_fitted

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    seeds = list(range(args.seed0, args.seed0 + args.towns))
    if seeds[-1] >= 100_000:
        raise ValueError(f"--seed0 {args.seed0} with --towns {args.towns}: town seeds must stay below 100000 "
                         "(the evaluation towns)")
    net = build_predictors(["ours"], args.policy_net, None)[0].policy_net
    start = {} if args.start is None else load_fitted(args.start)
    base = OursPredictor.variant("ours_handset", policy_net=net, **start)
    problems = collect_problems(seeds, args.seconds, base, scenario=args.scenario, others=args.others)
    print(f"fit-weights: {len(problems)} prediction problems from {args.scenario} seeds {seeds[0]}..{seeds[-1]}")
    weights, driver, fields, j0, j1 = fit(problems, base, passes=args.passes)
    out = {"schema_version": 1, "method": "coordinate search on the mean squared error at 1-4 s through the solve",
           "towns": [seeds[0], seeds[-1]], "scenario": args.scenario, "seconds": args.seconds, "problems": len(problems),
           "start": "hand-set" if args.start is None else Path(args.start).name,
           "objective_handset_m2" if args.start is None else "objective_start_m2": j0,
           "objective_fitted_m2": j1, "weights": weights, "driver": driver, **fields,
           "elapsed_s": time.perf_counter() - t0}
    atomic_write_text(Path(args.out), json.dumps(out, indent=2) + "\n")
    print(f"fit-weights: J {j0:.3f} -> {j1:.3f} m^2 (RMSE-equivalent {math.sqrt(j0):.2f} -> {math.sqrt(j1):.2f} m); "
          f"wrote {args.out}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add the `fit-weights` subcommand."""
    p = sub.add_parser("fit-weights", help="learn ours' cost weights and driver model on training towns")
    p.add_argument("--out", default=str(ASSETS / "ours_params.json"), help="JSON file to write")
    p.add_argument("--towns", type=int, default=12, help="number of training towns")
    p.add_argument("--seed0", type=int, default=2000, help="first training town seed (< 100000)")
    p.add_argument("--seconds", type=float, default=30.0, help="episode length [s]")
    p.add_argument("--passes", type=int, default=2, help="coordinate-search passes (0: only the objective of --start)")
    p.add_argument("--scenario", choices=SCENARIOS, default="random_town",
                   help="the seeded training scenes: random towns, random highways (80-120 km/h; busy, with passing "
                        "drivers) or stop-and-go highway queues (with reaction times)")
    p.add_argument("--start", default=None, help="start from this fit's JSON (default: the hand-set values)")
    p.add_argument("--others", choices=("predicted", "cv"), default="predicted",
                   help="moving obstacles of the problems: the online predictor's previous-round predictions (default) "
                        "or constant-velocity tracks of the other predicted vehicles' tracked states")
    p.add_argument("--policy-net", default=str(ASSETS / "policy_net.pt"), help="policy network checkpoint")
    p.set_defaults(func=_run)
