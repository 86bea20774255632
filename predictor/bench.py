"""Predictor benchmark: per-stage run time of "ours" per vehicle and per 10-vehicle round, on one CPU core."""

from __future__ import annotations

import os
import time
from contextlib import contextmanager
from dataclasses import replace

import numpy as np

from predictor.base import PredictContext
from predictor.interpreter import interpret
from predictor.ours import STAGE_KEYS, OursPredictor
from sim.types import LightPhase

N_VEHICLES = 10
BUSY_VEHICLES = 100  # vehicles of the busy-intersection round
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


def intersection_vehicles(lanemap, n: int = BUSY_VEHICLES, spacing: float = 8.0):
    """A busy synthetic intersection: `n` vehicles queued on the lanes nearest the map's largest intersection.

    Slots every `spacing` [m] along each non-connector lane, the `n` nearest the intersection's centre
    taken; vehicle i drives its lane at 4 + (i mod 7) m/s for T_OBS frames (standing at the lane's start
    where its history would begin before it). Every second light is red.

    Returns:
        histories (n, T_OBS, 4) and the light phases.
    """
    counts: dict[int, list] = {}
    for ln in lanemap.lanes:
        if ln.intersection_id != -1:
            counts.setdefault(ln.intersection_id, []).append(ln.centerline)
    if not counts:
        raise ValueError(f"intersection_vehicles: map {lanemap.name!r} has no intersection")
    node = max(sorted(counts), key=lambda k: len(counts[k]))
    centre = np.concatenate(counts[node]).mean(axis=0)
    slots = []
    for ln in lanemap.lanes:
        if ln.intersection_id == -1:
            s = np.arange(spacing / 2, ln.length - 1.0, spacing)
            xy = lanemap.frenet_to_xy(ln.lane_id, s, np.zeros_like(s))
            slots += [(float(np.linalg.norm(p - centre)), ln.lane_id, float(q)) for p, q in zip(xy, s)]
    slots.sort()
    if len(slots) < n:
        raise ValueError(f"intersection_vehicles: map {lanemap.name!r} has {len(slots)} slots; need {n}")
    hists = []
    for i, (_, lane_id, s_end) in enumerate(slots[:n]):
        v = 4.0 + (i % 7)
        s = np.clip(s_end - v * 0.1 * np.arange(T_OBS - 1, -1, -1), 0.0, None)
        xy = lanemap.frenet_to_xy(lane_id, s, np.zeros_like(s))
        speed = np.concatenate([[0.0], np.diff(s) / 0.1])
        speed[0] = speed[1]
        hists.append(np.column_stack([xy, np.unwrap(lanemap.lane_heading(lane_id, s)), speed]))
    phases = tuple(LightPhase.RED if k % 2 == 0 else LightPhase.GREEN for k in range(len(lanemap.lights)))
    return np.stack(hists), phases


def _round_times(ours, hists: np.ndarray, ctxs: list, rounds: int) -> tuple[list[float], list[float], list]:
    """Wall and thread-CPU times [ms] of `rounds` batched rounds (`predict_many` of every vehicle) and the last
    round's predictions."""
    wall, cpu, preds = [], [], []
    for _ in range(rounds):
        ctxs[0].lanemap.clear_query_memo()  # every round's poses are new to the map, as on the road
        t0, c0 = time.perf_counter(), time.thread_time()
        preds = ours.predict_many(list(hists), HORIZON, ctxs)
        wall.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.thread_time() - c0) * 1e3)
    return wall, cpu, preds


def bench_busy_intersection(ours, lanemap, rounds: int = 5) -> dict:
    """round_100_vehicles_ms (median of `rounds` batched rounds of the `intersection_vehicles` scene), the single
    vehicle's median time in that scene (each vehicle predicted alone) and their ratio, wall and CPU."""
    hists, phases = intersection_vehicles(lanemap)
    ctxs = [PredictContext(lanemap=lanemap, light_phases=phases, others=o) for o in _others(lanemap, hists)]
    ours.predict_many(list(hists), HORIZON, ctxs)  # warm-up
    wall, cpu, _ = _round_times(ours, hists, ctxs, rounds)
    alone = [_fresh(ours, h, c).info for h, c in zip(hists, ctxs)]
    single, single_cpu = float(np.median([i["total_ms"] for i in alone])), float(np.median([i["cpu"]["total_ms"]
                                                                                          for i in alone]))
    return {"round_100_vehicles_ms": float(np.median(wall)), "cpu_round_100_vehicles_ms": float(np.median(cpu)),
            "single_ms_busy_intersection": single, "round_100_over_single": float(np.median(wall)) / single,
            "cpu_round_100_over_single": float(np.median(cpu)) / single_cpu, "busy_vehicles": len(hists)}


def bench_residual(ours, variants: list, ctxs: list, frames: int = 60) -> float:
    """[ms] per vehicle, median over the last 20 of `frames` consecutive rounds: the online along-path residual correction's
    own time (`predictor.residual.ResidualCorrected`: scoring the earlier predictions, the per-step solve, the shift
    of the point forecast and of every mode) once a horizon of predictions per vehicle is pending."""
    from predictor.residual import ResidualCorrected

    cal, times = ResidualCorrected(ours), []
    for f in range(frames):
        hists, cs = variants[f % len(variants)], ctxs[f % len(variants)]
        preds = cal.predict_many(list(hists), HORIZON, [replace(c, frame=f, agent_id=i) for i, c in enumerate(cs)])
        if f >= frames - 20:
            times += [p.info["residual_ms"] for p in preds]
    return float(np.median(times))


def _fresh(ours, hist: np.ndarray, ctx: PredictContext):
    """`ours.predict` of a vehicle whose pose the map has not been queried at (`LaneMap.clear_query_memo` first)."""
    ctx.lanemap.clear_query_memo()
    return ours.predict(hist, HORIZON, ctx)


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
    (batch-1 network: the per-vehicle stages) and then all ten in one batched `predict_many` call; then
    the busy intersection (`bench_busy_intersection`: 100 vehicles in one round against one alone).

    Args:
        rounds: measured rounds (after 3 warm-up rounds).
        town_seed: the town.
        policy_net: the network to time (e.g. the shipped checkpoint); default an untrained one of
            the same size, whose arbitrary policies also exercise lane changes and turns.

    Returns:
        network_ms, cost_map_ms, optimization_ms, interpreter_ms, total_ms_per_vehicle (wall-clock
        medians over rounds x vehicles), round_10_vehicles_ms (median over rounds) and round_10_over_single
        (over total_ms_per_vehicle), network_ms_in_round_10, the busy-intersection keys, the same as thread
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
    keys = STAGE_KEYS
    stages = {k: [] for k in keys}
    cpu = {k: [] for k in keys}
    iters, second, round_ms, round_cpu, round_net = [], [], [], [], []
    with one_core():
        for r in range(3):  # warm-up: build the solver sizes, the static raster, torch kernels
            ours.predict_many(list(variants[r % len(variants)]), HORIZON, ctxs[r % len(variants)])
        for r in range(rounds):
            hists, cs = variants[r % len(variants)], ctxs[r % len(variants)]
            for i in range(N_VEHICLES):
                p = _fresh(ours, hists[i], cs[i])
                for k in keys:
                    stages[k].append(p.info.get(k, 0.0))
                    cpu[k].append(p.info["cpu"].get(k, 0.0))
                iters.append(p.info.get("iterations", 0))
                second.append(p.info.get("start") == "stop")
            wall, c, preds = _round_times(ours, hists, cs, 1)
            round_ms += wall
            round_cpu += c
            round_net += [p.info["network_ms"] for p in preds]
        single = replace(ours, hedge=False)  # one policy mode, one optimization: the single-mode time
        one = [_fresh(single, variants[r % len(variants)][i], ctxs[r % len(variants)][i]).info
               for r in range(min(rounds, 50)) for i in range(N_VEHICLES)]
        busy = bench_busy_intersection(ours, lanemap, rounds=max(1, min(rounds, 5)))
        residual = bench_residual(ours, variants, ctxs)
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
        "forecast_ms": med["forecast_ms"],
        "total_ms_per_vehicle": med["total_ms"],
        "round_10_vehicles_ms": float(np.median(round_ms)),
        "round_10_over_single": float(np.median(round_ms)) / med["total_ms"],
        "cpu_round_10_over_single": out["cpu_round_10_vehicles_ms"] / out["cpu_total_ms"],
        "network_ms_in_round_10": float(np.median(round_net)),  # a vehicle's share of the round's one network call
        "p90_total_ms_per_vehicle": float(np.percentile(stages["total_ms"], 90)),
        "single_mode_total_ms_per_vehicle": float(np.median(single_ms)),  # all modes (above) vs one mode
        "cpu_single_mode_total_ms": float(np.median(single_cpu)),
        "all_modes_over_single_mode_cpu": out["cpu_total_ms"] / max(float(np.median(single_cpu)), 1e-9),
        "residual_ms": residual,  # the online along-path residual correction, per vehicle (on top of total_ms)
        "mean_iterations": float(np.mean(iters)),
        "second_start_share": float(np.mean(second)),
        "rounds": int(rounds),
        "vehicles": N_VEHICLES,
        "map": lanemap.name,
        "grid": "40x40",
        "horizon": HORIZON,
    } | busy
