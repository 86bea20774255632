"""Predictor benchmark: per-stage run time of "ours" per vehicle and per 10-vehicle round, on one CPU core."""

from __future__ import annotations

import os
import time
from contextlib import contextmanager
from dataclasses import replace

import numpy as np

from predictor.base import PredictContext
from predictor.interpreter import interpret
from predictor.ours import OursPredictor
from sim.types import LightPhase

N_VEHICLES = 10
T_OBS = 40
HORIZON = 40


@contextmanager
def one_core():
    """Pin this process to one CPU core and torch to one thread for the duration (restored afterwards)."""
    import torch

    threads = torch.get_num_threads()
    affinity = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    try:
        torch.set_num_threads(1)
        if affinity:
            os.sched_setaffinity(0, {min(affinity)})
        yield
    finally:
        torch.set_num_threads(threads)
        if affinity:
            os.sched_setaffinity(0, affinity)


def bench_vehicles(lanemap, n: int, variants: int = 10, speed: float = 9.0):
    """`variants` rounds of `n` vehicles on the map's longest road lanes: histories (n, T, 4) and light phases.

    Each vehicle drives its lane at `speed` [m/s] (plus 0.5 m/s per vehicle index) for T_OBS frames;
    round r moves every vehicle 2 r metres further along its lane.
    """
    lanes = sorted((ln for ln in lanemap.lanes if ln.intersection_id == -1 and ln.length > 60.0),
                   key=lambda ln: (-round(ln.length), ln.lane_id))[:n]
    if len(lanes) < n:
        raise ValueError(f"bench_vehicles: the map has only {len(lanes)} road lanes longer than 60 m; need {n}")
    rounds = []
    for r in range(variants):
        hists = []
        for i, ln in enumerate(lanes):
            v = speed + 0.5 * i
            s_end = min(ln.length - 1.0, max(v * T_OBS * 0.1 + 1.0, ln.length * 0.6) + 2.0 * r)
            s = s_end - v * 0.1 * np.arange(T_OBS - 1, -1, -1)
            s = np.clip(s, 0.0, ln.length)
            xy = lanemap.frenet_to_xy(ln.lane_id, s, np.zeros_like(s))
            yaw = lanemap.lane_heading(ln.lane_id, s)
            hists.append(np.column_stack([xy, np.unwrap(yaw), np.full(T_OBS, v)]))
        rounds.append(np.stack(hists))
    phases = tuple(LightPhase.RED if k % 2 == 0 else LightPhase.GREEN for k in range(len(lanemap.lights)))
    return rounds, phases


def _others(lanemap, hists: np.ndarray) -> list[dict[int, np.ndarray]]:
    """For each vehicle, the other vehicles' lane-following guesses (stand-ins for last round's predictions)."""
    guesses = [interpret(lanemap, h, None, n=HORIZON).guess for h in hists]
    return [{j: g for j, g in enumerate(guesses) if j != i} for i in range(len(hists))]


def _policy_net():
    """An untrained policy network of the shipped size (2-layer LSTM, hidden 64): the same run time."""
    import torch

    from predictor.features import N_KIN
    from predictor.network import PolicyNet

    torch.manual_seed(0)
    return PolicyNet(N_KIN, t_obs=T_OBS).eval()


def bench_predictor(rounds: int = 500, town_seed: int = 3, policy_net=None) -> dict:
    """Median run times [ms] of the two-level predictor on one core (torch 1 thread, process pinned).

    Ten vehicles on the longest road lanes of `generate_town(town_seed)`, every second light red, the
    others' lane-following guesses as their previous-round predictions (moving obstacles). Each round predicts every vehicle alone
    (batch-1 network: the per-vehicle stages) and then all ten in one batched `predict_many` call.

    Args:
        rounds: measured rounds (after 3 warm-up rounds).
        town_seed: the town.
        policy_net: the network to time (e.g. the shipped checkpoint); default an untrained one of
            the same size, whose arbitrary policies also exercise lane changes and turns.

    Returns:
        network_ms, cost_map_ms, optimization_ms, interpreter_ms, total_ms_per_vehicle (wall-clock
        medians over rounds x vehicles), round_10_vehicles_ms (median over rounds), the same as thread
        CPU time under "cpu_*" keys (robust when other processes share the core), mean_iterations,
        the share of solves won by the second (stop-line) start, and the set-up.
    """
    from sim.town import generate_town

    if int(rounds) != rounds or rounds < 1:
        raise ValueError(f"bench_predictor: rounds = {rounds!r}; expected a positive integer")
    lanemap = generate_town(town_seed).lanemap
    variants, phases = bench_vehicles(lanemap, N_VEHICLES)
    ours = OursPredictor(policy_net=policy_net if policy_net is not None else _policy_net())
    ctxs = [[PredictContext(lanemap=lanemap, frame=r, light_phases=phases, others=o)
             for o in _others(lanemap, h)] for r, h in enumerate(variants)]
    keys = ("network_ms", "interpreter_ms", "cost_map_ms", "optimization_ms", "total_ms")
    stages = {k: [] for k in keys}
    cpu = {k: [] for k in keys}
    iters, second, round_ms, round_cpu = [], [], [], []
    with one_core():
        for r in range(3):  # warm-up: build the solver sizes, the static raster, torch kernels
            ours.predict_many(list(variants[r % len(variants)]), HORIZON, ctxs[r % len(variants)])
        for r in range(rounds):
            hists, cs = variants[r % len(variants)], ctxs[r % len(variants)]
            for i in range(N_VEHICLES):
                p = ours.predict(hists[i], HORIZON, cs[i])
                for k in keys:
                    stages[k].append(p.info.get(k, 0.0))
                    cpu[k].append(p.info["cpu"].get(k, 0.0))
                iters.append(p.info.get("iterations", 0))
                second.append(p.info.get("start") == "stop")
            t0, c0 = time.perf_counter(), time.thread_time()
            ours.predict_many(list(hists), HORIZON, cs)
            round_ms.append((time.perf_counter() - t0) * 1e3)
            round_cpu.append((time.thread_time() - c0) * 1e3)
        single = replace(ours, hedge=False)  # one policy mode, one optimization: the single-mode time
        one = [single.predict(variants[r % len(variants)][i], HORIZON, ctxs[r % len(variants)][i]).info
               for r in range(min(rounds, 50)) for i in range(N_VEHICLES)]
    single_ms, single_cpu = [i["total_ms"] for i in one], [i["cpu"]["total_ms"] for i in one]
    med = {k: float(np.median(v)) for k, v in stages.items()}
    out = {f"cpu_{k.removesuffix('_ms')}_ms": float(np.median(v)) for k, v in cpu.items()}
    out["cpu_total_ms"] = out.pop("cpu_total_ms")
    out["cpu_round_10_vehicles_ms"] = float(np.median(round_cpu))
    return out | {
        "network_ms": med["network_ms"],
        "interpreter_ms": med["interpreter_ms"],
        "cost_map_ms": med["cost_map_ms"],
        "optimization_ms": med["optimization_ms"],
        "total_ms_per_vehicle": med["total_ms"],
        "round_10_vehicles_ms": float(np.median(round_ms)),
        "p90_total_ms_per_vehicle": float(np.percentile(stages["total_ms"], 90)),
        "single_mode_total_ms_per_vehicle": float(np.median(single_ms)),  # all modes (above) vs one mode
        "cpu_single_mode_total_ms": float(np.median(single_cpu)),
        "all_modes_over_single_mode_cpu": out["cpu_total_ms"] / max(float(np.median(single_cpu)), 1e-9),
        "mean_iterations": float(np.mean(iters)),
        "second_start_share": float(np.mean(second)),
        "rounds": int(rounds),
        "vehicles": N_VEHICLES,
        "map": lanemap.name,
        "grid": "40x40",
        "horizon": HORIZON,
    }
