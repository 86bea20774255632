"""`trajpred evaluate-real`: every predictor on every recorded track window of CommonRoad (NGSIM) scenarios.

Protocol. For each vehicle track and each recorded time step t with at least `obs_s` of history, the history
is the last round(obs_s / 0.1) states at 0.1 s (linearly interpolated where the file's dt is not 0.1 s; yaw
unwrapped first), oldest first. Each predictor predicts round(horizon_s / 0.1) steps; a prediction is compared
with the recording at the recorded times up to `horizon_s` ahead that fall on its 0.1 s grid (every step at
dt 0.1 s, every second at 0.2 s), so windows near a track's end have shorter horizons. Frames run in time
order, as online: the other vehicles are moving obstacles, given as this method's prediction for them from
the previous round (re-aligned to t + k * 0.1 s), or, for a vehicle not predicted then (too short a
history), a constant-velocity extrapolation of its recorded state; their current positions are
`others_pos`. Light phases come from the file's cycles. `frame` in the outputs is t in 0.1 s frames.

Metrics per method and file, and pooled ("all"): RMSE against look-ahead (sqrt of the mean squared error
over the windows reaching that step), ADE (mean over windows of the mean error over the window's compared
steps), FDE (mean over windows of the error at its last compared step), miss rate (that error > 2 m), the
same FDE and miss rate over the windows reaching the full horizon, and for methods that output policy
probabilities their mean distribution and the counts of the chosen policy.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import json
import math
import os
from collections.abc import Collection, Mapping, Sequence
from pathlib import Path

import numpy as np

from experiments.io import atomic_write_bytes, atomic_write_text
from predictor.base import PredictContext, Predictor
from sim.commonroad import VEHICLE_TYPES, CommonRoadScenario, birdseye_figure, load_commonroad
from sim.types import FRAME_DT, Policy

CSV_HEADER = ("case", "method", "frame", "agent_id", "step", "t_ahead", "x_pred", "y_pred", "x_true", "y_true")
MISS_THRESHOLD_M = 2.0  # [m] a window is a miss when its final error exceeds this
REPORT_LOOKAHEADS_S = (0.5, 1.0, 2.0, 3.0, 4.0)
FINETUNE_TEST_FRACTION = 0.5  # share of each file's vehicles held out for testing in the fine-tuned comparison
_EPS = 1e-6


def default_predictors(rnn_checkpoint: str | os.PathLike | None = None, policy_net: str | os.PathLike | None = None,
                       ours: bool = False) -> list[Predictor]:
    """cv, ctrv and poly; the RNN encoder-decoder with a checkpoint; the two-level predictor.

    Args:
        rnn_checkpoint: adds "rnn".
        policy_net: a policy-network checkpoint: adds "ours" with it (the sim-trained network as is).
        ours: without `policy_net`, adds "ours_no_policy" (the FORWARD policy only).
    """
    from predictor.baselines import BASELINES

    preds: list[Predictor] = [BASELINES[name]() for name in ("cv", "ctrv", "poly")]
    if rnn_checkpoint is not None:
        from predictor.rnn import RNNPredictor

        preds.append(RNNPredictor(rnn_checkpoint))
    if policy_net is not None or ours:
        from predictor.ours import OursPredictor

        if policy_net is not None:
            from predictor.network import load_policy_net

            preds.append(OursPredictor(policy_net=load_policy_net(policy_net)))
        else:
            preds.append(OursPredictor.variant("ours_no_policy"))
    return preds


def track_windows(sc: CommonRoadScenario, obs_s: float = 2.0, horizon_s: float = 4.0,
                  agents: Collection[int] | None = None) -> list[dict]:
    """Every evaluation window of every vehicle track (module docstring), sorted by (time step, obstacle id).

    Args:
        sc: the scenario.
        obs_s, horizon_s: [s] observation window and longest look-ahead.
        agents: only these obstacle ids (default every vehicle).

    Returns:
        Dicts with "agent_id", "time_step" (the file's step), "history" (round(obs_s/0.1), 4) rows (x, y, yaw,
        v) at 0.1 s, "steps" (K,) 0.1 s look-ahead steps with a recorded position, "truth" (K, 2) [m] those
        positions. Also the training samples for fine-tuning on real tracks.
    """
    n_obs, horizon = round(obs_s / FRAME_DT), round(horizon_s / FRAME_DT)
    if n_obs < 2 or horizon < 1:
        raise ValueError(f"obs_s = {obs_s!r}, horizon_s = {horizon_s!r}; expected obs_s >= 0.2 s, horizon_s >= 0.1 s")
    out = []
    for tr in sc.tracks:
        if tr.kind not in VEHICLE_TYPES or (agents is not None and tr.obstacle_id not in agents):
            continue
        t = tr.time_steps * sc.dt
        yaw = np.unwrap(tr.yaw)
        for k in range(len(t) - 1):
            hist_t = t[k] - FRAME_DT * np.arange(n_obs - 1, -1, -1)
            if hist_t[0] < t[0] - _EPS:
                continue
            ahead = (t[k + 1 :] - t[k]) / FRAME_DT
            steps = np.rint(ahead).astype(int)
            keep = (np.abs(ahead - steps) < _EPS) & (steps <= horizon)
            if not keep.any():
                continue
            hist = np.stack([np.interp(hist_t, t, tr.xy[:, 0]), np.interp(hist_t, t, tr.xy[:, 1]),
                             np.interp(hist_t, t, yaw), np.interp(hist_t, t, tr.v)], axis=1)
            out.append({
                "agent_id": tr.obstacle_id,
                "time_step": int(tr.time_steps[k]),
                "history": hist,
                "steps": steps[keep],
                "truth": tr.xy[k + 1 :][keep],
            })
    out.sort(key=lambda w: (w["time_step"], w["agent_id"]))
    return out


def _cv(xy: np.ndarray, yaw: float, v: float, horizon: int) -> np.ndarray:
    t = FRAME_DT * np.arange(1, horizon + 1)
    return xy + v * t[:, None] * np.array([math.cos(yaw), math.sin(yaw)])


def _realign(points: np.ndarray, shift: int, horizon: int) -> np.ndarray:
    """Rows at t_prev + (k+1) 0.1 s -> rows at t + (k+1) 0.1 s, t = t_prev + shift * 0.1 s; pad at constant velocity."""
    p = points[shift:]
    if len(p) < horizon:
        last = points[-1]
        step = points[-1] - points[-2] if len(points) > 1 else np.zeros(2)
        p = np.concatenate([p, last + step * np.arange(1, horizon - len(p) + 1)[:, None]])
    return p[:horizon]


def vehicle_split(sc: CommonRoadScenario, test_fraction: float = 0.5, seed: int = 0) -> tuple[set[int], set[int]]:
    """Split a scenario's vehicles into (train ids, test ids), seeded, for fine-tuning on real tracks."""
    if not 0 < test_fraction < 1:
        raise ValueError(f"test_fraction = {test_fraction!r}; expected a fraction in (0, 1)")
    ids = sorted(tr.obstacle_id for tr in sc.tracks if tr.kind in VEHICLE_TYPES)
    rng = np.random.default_rng([seed, sum(map(ord, sc.benchmark_id))])
    test = set(rng.permutation(ids)[: max(1, round(test_fraction * len(ids)))].tolist())
    return set(ids) - test, test


def evaluate_scenario(sc: CommonRoadScenario, predictors: Sequence[Predictor], obs_s: float = 2.0,
                      horizon_s: float = 4.0, progress=None, agents: Collection[int] | None = None) -> dict:
    """Run every predictor on every window of one scenario (of the vehicles `agents`, default all).

    Returns:
        {"rows": CSV rows, "errors": {method: [per-window (K,) errors]}, "steps": {method: [(K,) steps]},
         "probs": {method: [(6,) arrays]}, "chosen": {method: [Policy]}, "first": {method: [(H, 2)]}
         (each track's first window, for the figure), "n_windows": int}.
    """
    horizon = round(horizon_s / FRAME_DT)
    windows = track_windows(sc, obs_s, horizon_s, agents)
    lm, ratio = sc.lanemap, sc.dt / FRAME_DT
    obstacles = tuple(p if p.shape == (4, 2) else np.array([p.min(0), [p[:, 0].max(), p[:, 1].min()], p.max(0),
                      [p[:, 0].min(), p[:, 1].max()]]) for p in sc.static_obstacles)
    names = [p.name for p in predictors]
    res = {k: {m: [] for m in names} for k in ("errors", "steps", "probs", "chosen", "first")}
    res["rows"], res["n_windows"] = [], len(windows)
    prev: dict[str, dict[int, tuple[np.ndarray, int]]] = {m: {} for m in names}
    seen: dict[str, set] = {m: set() for m in names}
    by_step: dict[int, list[dict]] = {}
    for w in windows:
        by_step.setdefault(w["time_step"], []).append(w)
    for ts in sorted(by_step):
        frame = round(ts * ratio)
        present = {}
        for tr in sc.tracks:
            k = tr.index_of(ts)
            if k is not None:
                present[tr.obstacle_id] = (tr.xy[k], float(tr.yaw[k]), float(tr.v[k]))
        phases = tuple(lt.phase(frame, FRAME_DT) for lt in lm.lights)
        for pred in predictors:
            m, new = pred.name, {}
            for w in by_step[ts]:
                aid = w["agent_id"]
                others = {}
                for oid, (xy, yaw, v) in present.items():
                    if oid == aid:
                        continue
                    if oid in prev[m]:
                        pts, f_prev = prev[m][oid]
                        others[oid] = _realign(pts, frame - f_prev, horizon)
                    else:
                        others[oid] = _cv(xy, yaw, v, horizon)
                ctx = PredictContext(lanemap=lm, frame=frame, light_phases=phases, obstacles=obstacles, others=others,
                                     others_pos={o: s[0].copy() for o, s in present.items() if o != aid}, dt=FRAME_DT)
                p = pred.predict(w["history"], horizon, ctx)
                pts = np.asarray(p.points, dtype=float)
                if pts.shape != (horizon, 2):
                    raise ValueError(f"predictor {m!r} returned points of shape {pts.shape}; expected ({horizon}, 2)")
                new[aid] = (pts, frame)
                est = pts[w["steps"] - 1]
                res["errors"][m].append(np.linalg.norm(est - w["truth"], axis=1))
                res["steps"][m].append(w["steps"])
                if p.policy_probs is not None:
                    res["probs"][m].append(np.asarray(p.policy_probs, dtype=float))
                if p.policy is not None:
                    res["chosen"][m].append(Policy(p.policy))
                if aid not in seen[m]:
                    seen[m].add(aid)
                    res["first"][m].append(pts)
                for s, (xp, yp), (xt, yt) in zip(w["steps"], est, w["truth"]):
                    res["rows"].append((sc.benchmark_id, m, frame, aid, int(s), round(s * FRAME_DT, 6),
                                        float(xp), float(yp), float(xt), float(yt)))
                if progress is not None:
                    progress.update(1)
            prev[m] = new
    return res


def summarize(errors: list[np.ndarray], steps: list[np.ndarray], horizon: int, probs=(), chosen=()) -> dict:
    """The metrics of the module docstring for one method over a set of windows."""
    if not errors:
        return {"n_windows": 0}
    sq = np.zeros(horizon + 1)
    cnt = np.zeros(horizon + 1, dtype=int)
    for e, s in zip(errors, steps):
        np.add.at(sq, s, e**2)
        np.add.at(cnt, s, 1)
    fde = np.array([e[-1] for e in errors])
    full = np.array([s[-1] == horizon for s in steps])
    out = {
        "n_windows": len(errors),
        "n_full_horizon": int(full.sum()),
        "ade": float(np.mean([e.mean() for e in errors])),
        "fde": float(fde.mean()),
        "miss_rate": float(np.mean(fde > MISS_THRESHOLD_M)),
        "fde_full_horizon": float(fde[full].mean()) if full.any() else None,
        "miss_rate_full_horizon": float(np.mean(fde[full] > MISS_THRESHOLD_M)) if full.any() else None,
        "rmse_by_t": {f"{k * FRAME_DT:.1f}": float(math.sqrt(sq[k] / cnt[k])) for k in range(1, horizon + 1) if cnt[k]},
        "count_by_t": {f"{k * FRAME_DT:.1f}": int(cnt[k]) for k in range(1, horizon + 1) if cnt[k]},
    }
    if len(probs):
        mean = np.mean(np.stack(probs), axis=0)
        out["policy_mean_probs"] = {p.name: float(mean[p]) for p in Policy}
    if len(chosen):
        out["policy_counts"] = {p.name: int(sum(c == p for c in chosen)) for p in Policy}
    return out


def _markdown(results: dict) -> str:
    lines = [
        "# Real-traffic evaluation (CommonRoad / NGSIM)", "",
        f"Observation window {results['obs_s']} s, horizon up to {results['horizon_s']} s, miss: final error > "
        f"{MISS_THRESHOLD_M} m. Files: {', '.join(results['files'])}.", "",
    ]
    ft = results.get("finetune")
    if ft is not None:
        lines += [
            f"Rows: `ours` = the simulation-trained policy network as is (sim-to-real); `ours_finetuned` = that "
            f"network fine-tuned on the tracks of the other vehicles (split by vehicle, seed {ft['seed']}, "
            f"{ft['test_fraction']:.0%} of each file's vehicles held out for testing; {ft['n_windows']} labelled "
            f"fine-tune windows, label counts {ft['label_counts']} in Policy order, {ft['epochs']} epochs at lr "
            f"{ft['lr']:g}; accuracy on them {ft['accuracy_before']:.2f} -> {ft['accuracy_after']:.2f}). "
            "Every row is evaluated on the held-out test vehicles only.", "",
        ]
    for case, block in list(results["files"].items()) + [("all", results["all"])]:
        lines += [f"## {case}", ""]
        if case != "all":
            lines += [f"dt {block['dt']} s, {block['n_tracks']} tracks, {block['n_windows']} windows.", ""]
        ts = [t for t in REPORT_LOOKAHEADS_S if any(f"{t:.1f}" in s.get("rmse_by_t", {}) for s in block["methods"].values())]
        lines.append("| method | windows | ADE [m] | FDE [m] | miss rate | " + " | ".join(f"RMSE {t:g} s [m]" for t in ts) + " |")
        lines.append("|---" * (5 + len(ts)) + "|")
        for m, s in block["methods"].items():
            if not s["n_windows"]:
                continue
            r = [s["rmse_by_t"].get(f"{t:.1f}") for t in ts]
            lines.append(f"| {m} | {s['n_windows']} | {s['ade']:.2f} | {s['fde']:.2f} | {s['miss_rate']:.2f} | "
                         + " | ".join("-" if v is None else f"{v:.2f}" for v in r) + " |")
        counts = next((s["count_by_t"] for s in block["methods"].values() if s["n_windows"]), {})
        lines += ["", "Windows reaching each look-ahead: " + ", ".join(f"{t:g} s: {counts.get(f'{t:.1f}', 0)}" for t in ts) + "."]
        pol = {m: s for m, s in block["methods"].items() if "policy_mean_probs" in s}
        if pol:
            lines += ["", "Predicted policy distribution (mean probability):", "",
                      "| method | " + " | ".join(p.name for p in Policy) + " |", "|---" * (1 + len(Policy)) + "|"]
            for m, s in pol.items():
                lines.append(f"| {m} | " + " | ".join(f"{s['policy_mean_probs'][p.name]:.2f}" for p in Policy) + " |")
        if case != "all":
            lines += ["", f"![{case}]({block['figure']})"]
        lines.append("")
    return "\n".join(lines)


def evaluate_real(files: Sequence[str | os.PathLike], out_dir: str | os.PathLike, obs_s: float = 2.0,
                  horizon_s: float = 4.0, predictors: Sequence[Predictor] | None = None, progress: bool = False,
                  agents: Mapping[str, Collection[int]] | None = None, finetune: Mapping | None = None) -> dict:
    """Evaluate predictors on CommonRoad files and write predictions.csv, results.json, results.md, figures.

    Args:
        files: CommonRoad XML files.
        out_dir: output folder (created).
        obs_s: [s] observation window (history length).
        horizon_s: [s] longest look-ahead.
        predictors: objects following `predictor.base.Predictor`; default `default_predictors()`.
        progress: show a tqdm bar.
        agents: {benchmark_id: obstacle ids} to evaluate only those vehicles (e.g. the test side of
            `vehicle_split`); the others stay in the scene as moving obstacles. Default: every vehicle.
        finetune: facts of a fine-tuned row (see `evaluate_real_finetuned`), stored as results["finetune"].

    Returns:
        The results dictionary written to results.json.
    """
    if not files:
        raise ValueError("evaluate_real: no files given; expected at least one CommonRoad XML file")
    predictors = list(predictors) if predictors is not None else default_predictors()
    names = [p.name for p in predictors]
    if len(set(names)) != len(names) or not names:
        raise ValueError(f"evaluate_real: predictor names {names} must be unique and non-empty")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    horizon = round(horizon_s / FRAME_DT)
    scenarios = [load_commonroad(f) for f in files]
    ids = [sc.benchmark_id for sc in scenarios]
    if len(set(ids)) != len(ids):
        raise ValueError(f"evaluate_real: benchmark ids {ids} repeat; expected each scenario once")
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=0, desc="evaluate-real", unit="pred")
    results = {"obs_s": obs_s, "horizon_s": horizon_s, "methods": names, "files": {}, "all": {"methods": {}}}
    if finetune is not None:
        results["finetune"] = dict(finetune)
    pooled = {k: {m: [] for m in names} for k in ("errors", "steps", "probs", "chosen")}
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(CSV_HEADER)
    for sc in scenarios:
        sel = None if agents is None else agents.get(sc.benchmark_id, ())
        if bar is not None:
            bar.total += len(track_windows(sc, obs_s, horizon_s, sel)) * len(predictors)
            bar.refresh()
        res = evaluate_scenario(sc, predictors, obs_s, horizon_s, progress=bar, agents=sel)
        writer.writerows(res["rows"])
        fig_name = f"birdseye_{sc.benchmark_id}.png"
        fig = birdseye_figure(sc, res["first"], title=f"{sc.benchmark_id}: each track's first prediction")
        png = io.BytesIO()
        fig.savefig(png, format="png")
        atomic_write_bytes(out / fig_name, png.getvalue())
        results["files"][sc.benchmark_id] = {
            "source": sc.source, "dt": sc.dt, "n_tracks": len(sc.tracks), "n_windows": res["n_windows"],
            "figure": fig_name, "agents": "all" if sel is None else sorted(int(i) for i in sel),
            "methods": {m: summarize(res["errors"][m], res["steps"][m], horizon, res["probs"][m], res["chosen"][m])
                        for m in names},
        }
        for k in pooled:
            for m in names:
                pooled[k][m] += res[k][m]
    if bar is not None:
        bar.close()
    results["all"]["methods"] = {m: summarize(pooled["errors"][m], pooled["steps"][m], horizon, pooled["probs"][m],
                                              pooled["chosen"][m]) for m in names}
    atomic_write_text(out / "predictions.csv", buf.getvalue())
    atomic_write_text(out / "results.json", json.dumps(results, indent=2) + "\n")
    atomic_write_text(out / "results.md", _markdown(results))
    return results


class NamedPredictor:
    """A predictor under another name (e.g. the fine-tuned network's "ours_finetuned" row)."""

    def __init__(self, inner: Predictor, name: str):
        self.inner, self.name = inner, name

    def predict(self, history, horizon, ctx):
        """The inner prediction, its method renamed."""
        p = self.inner.predict(history, horizon, ctx)
        return dataclasses.replace(p, method=self.name)


def evaluate_real_finetuned(files: Sequence[str | os.PathLike], out_dir: str | os.PathLike,
                            policy_net: str | os.PathLike, rnn_checkpoint: str | os.PathLike | None = None,
                            test_fraction: float = FINETUNE_TEST_FRACTION, seed: int = 0, cfg=None,
                            obs_s: float = 2.0, horizon_s: float = 4.0, progress: bool = False,
                            methods: Collection[str] | None = None) -> dict:
    """Sim-to-real and fine-tuned rows side by side, on held-out vehicles.

    Each file's vehicles are split with `vehicle_split(sc, test_fraction, seed)`. The fine-tune vehicles' tracks
    are labelled by `sim.labels.label_agent` (`predictor.finetune.real_policy_windows`, windows of the
    evaluation's observation window, round(obs_s / 0.1) rows: the network runs on histories shorter than its
    trained t_obs as given, so fine-tuning sees exactly what evaluation feeds it). A copy of the network is
    fine-tuned on the windows of all files pooled (`predictor.finetune.finetune_policy`) and written to
    `out_dir/policy_net_finetuned.pt`. Then cv, ctrv, poly, rnn (with a checkpoint), "ours" (the network as is)
    and "ours_finetuned" run on the test vehicles only (the fine-tune vehicles stay in the scene as obstacles).

    Args:
        methods: keep only these rows (default all).
        cfg: a `predictor.finetune.FinetuneConfig` (default its defaults with `seed`).

    Returns:
        The results dictionary, with results["finetune"] describing the split and the fine-tuning.
    """
    from predictor.finetune import FinetuneConfig, finetune_policy, network_inputs, real_policy_windows
    from predictor.network import load_policy_net
    from predictor.ours import OursPredictor
    from predictor.train import atomic_torch_save

    if not files:
        raise ValueError("evaluate_real_finetuned: no files given; expected at least one CommonRoad XML file")
    cfg = cfg if cfg is not None else FinetuneConfig(seed=seed)
    net = load_policy_net(policy_net)
    hists, labels, maps, test, train_ids = [], [], [], {}, {}
    for f in files:
        sc = load_commonroad(f)
        tr, te = vehicle_split(sc, test_fraction, seed)
        test[sc.benchmark_id], train_ids[sc.benchmark_id] = te, sorted(tr)
        h, lab, _ = real_policy_windows(sc, tr, round(obs_s / FRAME_DT))
        hists.append(h)
        labels.append(lab)
        maps += [sc.lanemap] * len(lab)
    y = np.concatenate(labels)
    if len(y) == 0:
        raise ValueError(f"evaluate_real_finetuned: no labelled window on the fine-tune vehicles of {list(test)}; "
                         f"expected tracks of at least {round(obs_s / FRAME_DT)} + 40 frames at 0.1 s")
    tuned, report = finetune_policy(net, network_inputs(net, np.concatenate(hists), maps), y, cfg)
    out = Path(out_dir)
    atomic_torch_save(tuned.checkpoint({"finetune": {k: v for k, v in report.items() if k != "history"}}),
                      out / "policy_net_finetuned.pt")
    preds = default_predictors(rnn_checkpoint, policy_net)
    preds.append(NamedPredictor(OursPredictor(policy_net=tuned), "ours_finetuned"))
    if methods:
        unknown = sorted(set(methods) - {p.name for p in preds})
        if unknown:
            raise ValueError(f"methods: unknown {unknown}; available {[p.name for p in preds]}")
        preds = [p for p in preds if p.name in methods]
    facts = {**report, "test_fraction": test_fraction, "split_seed": seed, "checkpoint": "policy_net_finetuned.pt",
             "source_checkpoint": str(policy_net), "finetune_vehicles": train_ids}
    return evaluate_real(files, out, obs_s, horizon_s, preds, progress, agents=test, finetune=facts)


def _run(args: argparse.Namespace) -> int:
    torch_threads(args.threads)
    if args.finetune:
        if args.policy_net is None:
            raise ValueError("--finetune needs --policy-net (the network to fine-tune)")
        from predictor.finetune import FinetuneConfig

        keep = [m.strip() for m in args.methods.split(",") if m.strip()] or None
        res = evaluate_real_finetuned(args.files, args.out, args.policy_net, args.rnn, args.finetune_test_fraction,
                                      args.seed, FinetuneConfig(args.finetune_epochs, args.finetune_lr, args.seed,
                                                                threads=args.threads),
                                      args.obs_s, args.horizon_s, not args.quiet, keep)
        _print(res, args.out)
        return 0
    preds = default_predictors(args.rnn, args.policy_net, args.ours)
    if args.methods:
        keep = [m.strip() for m in args.methods.split(",") if m.strip()]
        unknown = sorted(set(keep) - {p.name for p in preds})
        if unknown:
            raise ValueError(f"--methods: unknown {unknown}; available {[p.name for p in preds]}")
        preds = [p for p in preds if p.name in keep]
    res = evaluate_real(args.files, args.out, args.obs_s, args.horizon_s, preds, progress=not args.quiet)
    _print(res, args.out)
    return 0


def torch_threads(n: int) -> None:
    """Set torch's intra-op threads (the machine is shared: 1 by default)."""
    if n < 1:
        raise ValueError(f"--threads = {n!r}; expected >= 1")
    import torch

    torch.set_num_threads(n)


def _print(res: dict, out_dir) -> None:
    for m, s in res["all"]["methods"].items():
        if s["n_windows"]:
            last = list(s["rmse_by_t"])[-1]
            print(f"{m:>14}: {s['n_windows']} windows, ADE {s['ade']:.2f} m, FDE {s['fde']:.2f} m, "
                  f"miss {s['miss_rate']:.2f}, RMSE@{last}s {s['rmse_by_t'][last]:.2f} m")
    print(f"wrote {Path(out_dir) / 'results.md'}")


def register(subparsers) -> None:
    """Add the `evaluate-real` subcommand."""
    p = subparsers.add_parser("evaluate-real", help="evaluate predictors on recorded CommonRoad (NGSIM) tracks",
                              description=__doc__.split("\n")[0])
    p.add_argument("files", nargs="+", help="CommonRoad XML files")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--obs-s", type=float, default=2.0, help="observation window [s] (default 2)")
    p.add_argument("--horizon-s", type=float, default=4.0, help="longest look-ahead [s] (default 4)")
    p.add_argument("--methods", default="", help="comma-separated subset of the methods (default all)")
    p.add_argument("--rnn", default=None, help="RNN encoder-decoder checkpoint (adds method rnn)")
    p.add_argument("--policy-net", default=None, help="policy-network checkpoint (adds method ours)")
    p.add_argument("--ours", action="store_true", help="without --policy-net: add ours_no_policy (FORWARD only)")
    p.add_argument("--finetune", action="store_true",
                   help="split each file's vehicles; add ours_finetuned (the --policy-net fine-tuned on one side) and "
                        "evaluate every row on the other side only")
    p.add_argument("--finetune-test-fraction", type=float, default=FINETUNE_TEST_FRACTION,
                   help=f"share of each file's vehicles held out for testing (default {FINETUNE_TEST_FRACTION})")
    p.add_argument("--finetune-epochs", type=int, default=5, help="fine-tuning epochs (default 5)")
    p.add_argument("--finetune-lr", type=float, default=1e-4, help="fine-tuning learning rate (default 1e-4)")
    p.add_argument("--seed", type=int, default=0, help="seed of the vehicle split and the fine-tuning (default 0)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_run)
