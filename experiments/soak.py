"""`trajpred bench soak`: a long closed-loop drive with the predictor live, sampling the process's memory.

The drive is `random_town` with 20 cars (player, observer and autopilot traffic), run by the episode runner
without per-frame records (`keep_records=False`), with the observer's `OnlinePredictor`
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
from pathlib import Path

from sim.types import OBSERVER_ID

SHIPPED_POLICY_NET = Path(__file__).resolve().parent.parent / "assets" / "policy_net.pt"
WARMUP_S = 60.0  # [s] simulated: growth is measured from the first sample after this (or a fifth of the run)


def rss_mb() -> float:
    """The resident set size of this process [MB] (/proc on Linux, else the peak from getrusage)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6
    except (OSError, ValueError, IndexError):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3


class _Probe:
    """Episode callback: the observer's online predictor every frame, and an RSS sample every `sample_s` wall s."""

    def __init__(self, predictor: bool, sample_s: float) -> None:
        self.predictor, self.sample_s = predictor, sample_s
        self.t0 = time.perf_counter()
        self.samples = [(0.0, 0.0, round(rss_mb(), 2))]
        self.online, self.predicted, self.cars, self.next_sample = None, 0, 0, sample_s

    def on_start(self, snapshot, world) -> None:
        """Build the online predictor on the live world (its obstacles) and run its first round."""
        self.cars = sum(1 for a in snapshot.agents if a.kind != "pedestrian")
        if self.predictor:
            from predictor.network import load_policy_net
            from predictor.online import OnlinePredictor
            from predictor.ours import OursPredictor

            net = load_policy_net(SHIPPED_POLICY_NET) if SHIPPED_POLICY_NET.exists() else None
            obstacles = tuple(o.footprint() for o in world.spec.obstacles)
            self.online = OnlinePredictor(world.lanemap, [OursPredictor.variant("ours", policy_net=net)],
                                          obstacles=obstacles)
        self.on_step(snapshot, world)

    def on_step(self, snapshot, world) -> None:
        """One predictor round; a memory sample when `sample_s` wall seconds have passed."""
        if self.online is not None:
            self.predicted += len(self.online.update(snapshot, OBSERVER_ID))
        wall = time.perf_counter() - self.t0
        if wall >= self.next_sample:
            self.samples.append((round(snapshot.time_s, 1), round(wall, 1), round(rss_mb(), 2)))
            self.next_sample = wall + self.sample_s

    def on_end(self, result) -> None:
        """The last sample, inside the run (the episode's objects still alive)."""
        self.samples.append((round(result.n_frames * 0.1, 1), round(time.perf_counter() - self.t0, 1), round(rss_mb(), 2)))


def soak(minutes: float, cars: int = 20, town_seed: int = 0, sample_s: float = 2.0, predictor: bool = True) -> dict:
    """Drive `minutes` simulated minutes closed loop and return the memory samples and their growth.

    The episode runs through `controllers.build.run_episode` with `keep_records=False` (the runner keeps
    no per-frame record), the predictor and the sampling hanging off it as one callback.

    Args:
        minutes: simulated duration [min], at most 60.
        cars: cars in the world (player + observer + autopilot traffic; fewer when the town is full).
        town_seed: the random town.
        sample_s: wall seconds between RSS samples.
        predictor: run the observer's online predictor ("ours") every frame.

    Returns:
        dict: frames, sim_s, wall_s, cars, reason, vehicle_predictions (vehicles predicted, summed over the
        frames), rss_mb (start, baseline, end, max after the baseline), growth_mb and growth_pct (end minus
        baseline), max_growth_pct (the largest sample after the baseline), and the samples
        [(sim_s, wall_s, rss_mb), ...], the last taken at the episode's end, inside the run.
    """
    import torch

    from controllers.build import run_episode
    from sim.scenario import get_scenario

    if not (0 < minutes <= 60):
        raise ValueError(f"soak: minutes = {minutes!r}; expected a duration in (0, 60] [min]")
    if not (isinstance(cars, int) and 2 <= cars <= 42):
        raise ValueError(f"soak: cars = {cars!r}; expected an int in [2, 42]")
    torch.set_num_threads(1)
    base = get_scenario("random_town", seed=town_seed)
    scenario = replace(base, traffic=cars - 2, cars=(), duration_s=round(60.0 * minutes, 1))
    probe = _Probe(predictor, sample_s)
    res = run_episode(scenario, callbacks=(probe,), keep_records=False)
    wall = time.perf_counter() - probe.t0
    sim_s, samples = round(res.n_frames * 0.1, 1), probe.samples
    warm = min(WARMUP_S, 0.2 * sim_s)
    after = [s for s in samples if s[0] >= warm]
    baseline, end, top = after[0][2], samples[-1][2], max(s[2] for s in after)
    net = probe.online is not None and probe.online.predictors[0].policy_net is not None
    return {
        "frames": res.n_frames,
        "sim_s": sim_s,
        "wall_s": round(wall, 1),
        "sim_s_per_wall_s": round(sim_s / wall, 3) if wall > 0 else None,
        "cars": probe.cars,
        "predictor": ("ours (shipped network)" if net else "ours (no network)") if probe.online is not None else "off",
        "reason": res.reason,
        "vehicle_predictions": probe.predicted,
        "baseline_at_sim_s": after[0][0],
        "rss_mb": {"start": samples[0][2], "baseline": baseline, "end": end, "max_after_baseline": top},
        "growth_mb": round(end - baseline, 2),
        "growth_pct": round(100.0 * (end - baseline) / baseline, 2),
        "max_growth_pct": round(100.0 * (top - baseline) / baseline, 2),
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
