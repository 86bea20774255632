"""`trajpred bench soak`: a long closed-loop drive with the predictor live, sampling the process's memory.

The drive is `random_town` with 20 cars (player, observer and autopilot traffic), stepped frame by frame
through `sim.episode.Episode` (which keeps no per-frame records), with the observer's `OnlinePredictor`
running the two-level predictor ("ours", shipped policy network when present) every frame. The resident
set size (RSS) is sampled every few wall seconds; the result says how much it grew after the first
simulated minute (the goal: flat within 10 %).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import time
from dataclasses import replace

SHIPPED_POLICY_NET = "assets/policy_net.pt"
OBSERVER_ID = 1  # the observer car (ARCHITECTURE.md agent ids)
WARMUP_S = 60.0  # [s] simulated: growth is measured from the first sample after this (or a fifth of the run)


def rss_mb() -> float:
    """The resident set size of this process [MB] (/proc on Linux, else the peak from getrusage)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6
    except (OSError, ValueError, IndexError):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3


def soak(minutes: float, cars: int = 20, town_seed: int = 0, sample_s: float = 2.0, predictor: bool = True) -> dict:
    """Drive `minutes` simulated minutes closed loop and return the memory samples and their growth.

    Args:
        minutes: simulated duration [min], at most 60.
        cars: cars in the world (player + observer + autopilot traffic; fewer when the town is full).
        town_seed: the random town.
        sample_s: wall seconds between RSS samples.
        predictor: run the observer's online predictor every frame.

    Returns:
        dict: frames, sim_s, wall_s, cars, reason, vehicle_predictions (vehicle-rounds predicted), rss_mb (start, baseline, end, max after the baseline),
        growth_mb and growth_pct (end minus baseline), and the samples [(sim_s, wall_s, rss_mb), ...].
    """
    from pathlib import Path

    import torch

    from controllers.build import scenario_episode
    from predictor.online import OnlinePredictor
    from sim.scenario import get_scenario
    from sim.world import Divergence

    if not (0 < minutes <= 60):
        raise ValueError(f"soak: minutes = {minutes!r}; expected a duration in (0, 60] [min]")
    if not (isinstance(cars, int) and 2 <= cars <= 42):
        raise ValueError(f"soak: cars = {cars!r}; expected an int in [2, 42]")
    torch.set_num_threads(1)
    base = get_scenario("random_town", seed=town_seed)
    scenario = replace(base, traffic=cars - 2, cars=(), duration_s=round(60.0 * minutes, 1))
    t0 = time.perf_counter()
    samples = [(0.0, 0.0, round(rss_mb(), 2))]
    ep = scenario_episode(scenario)
    online = None
    if predictor:
        from predictor.network import load_policy_net
        from predictor.ours import OursPredictor

        net_path = Path(__file__).resolve().parent.parent / SHIPPED_POLICY_NET
        net = load_policy_net(net_path) if net_path.exists() else None
        obstacles = tuple(o.footprint() for o in ep.world.spec.obstacles)
        online = OnlinePredictor(ep.lanemap, [OursPredictor.variant("ours", policy_net=net)], obstacles=obstacles)
        online.update(ep.snapshot, OBSERVER_ID)
    n_cars = sum(1 for a in ep.snapshot.agents if a.kind != "pedestrian")
    reason, frames, next_sample, predicted = "duration", 0, sample_s, 0
    for _ in range(scenario.frames):
        try:
            snap, _cmds = ep.step()
        except Divergence as exc:
            reason = f"divergence: {exc.reason}"
            break
        frames += 1
        if online is not None:
            predicted += len(online.update(snap, OBSERVER_ID))
        wall = time.perf_counter() - t0
        if wall >= next_sample:
            samples.append((round(snap.time_s, 1), round(wall, 1), round(rss_mb(), 2)))
            next_sample = wall + sample_s
    wall = time.perf_counter() - t0
    sim_s = round(frames * 0.1, 1)
    samples.append((sim_s, round(wall, 1), round(rss_mb(), 2)))
    warm = min(WARMUP_S, 0.2 * sim_s)
    after = [s for s in samples if s[0] >= warm]
    baseline, end = after[0][2], samples[-1][2]
    return {
        "frames": frames,
        "sim_s": sim_s,
        "wall_s": round(wall, 1),
        "sim_s_per_wall_s": round(sim_s / wall, 3) if wall > 0 else None,
        "cars": n_cars,
        "predictor": "ours" + (" (shipped network)" if online is not None and online.predictors[0].policy_net is not None
                               else " (no network)") if online is not None else "off",
        "reason": reason,
        "vehicle_predictions": predicted,
        "baseline_at_sim_s": after[0][0],
        "rss_mb": {"start": samples[0][2], "baseline": baseline, "end": end,
                   "max_after_baseline": max(s[2] for s in after)},
        "growth_mb": round(end - baseline, 2),
        "growth_pct": round(100.0 * (end - baseline) / baseline, 2),
        "samples": samples,
    }


def _cmd(args: argparse.Namespace, fallback) -> int:
    if args.target != "soak":
        return fallback(args)
    result = soak(args.minutes, cars=args.cars, town_seed=args.town_seed if args.town_seed is not None else 0,
                  predictor=not args.no_predictor)
    print(json.dumps(result, sort_keys=True))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add `soak` to the `bench` subcommand (registered before this module) and its options."""
    bench = sub.choices["bench"]
    target = next(a for a in bench._actions if a.dest == "target")
    target.choices = [*target.choices, "soak"]
    bench.add_argument("--minutes", type=float, default=5.0, help="soak: simulated minutes (default 5)")
    bench.add_argument("--cars", type=int, default=20, help="soak: cars in the town (default 20)")
    bench.add_argument("--town-seed", type=int, default=None, help="soak: random town (default 0)")
    bench.add_argument("--no-predictor", action="store_true", help="soak: without the online predictor")
    fallback = bench.get_default("func")
    bench.set_defaults(func=lambda args: _cmd(args, fallback))
