"""`trajpred evaluate-real`: every predictor on every recorded track window of CommonRoad (NGSIM) scenarios.

Protocol (`predictor.evaluation.track_windows` / `run_windows`). For each vehicle track and each recorded
time step t with at least `obs_s` of history, the history is the last round(obs_s / 0.1) states at 0.1 s
(linearly interpolated where the file's dt is not 0.1 s; yaw unwrapped first), oldest first. Each predictor
predicts round(horizon_s / 0.1) steps; a prediction is compared with the recording at the recorded times up
to `horizon_s` ahead that fall on its 0.1 s grid (every step at dt 0.1 s, every second at 0.2 s), so windows
near a track's end have shorter horizons. Frames run in time order, as online: the other vehicles are moving
obstacles, given as this method's prediction for them from the previous round (re-aligned to t + k * 0.1 s),
or, for a vehicle not predicted then (too short a history), a constant-velocity extrapolation of its recorded
state; their current positions are `others_pos`. Light phases come from the file's cycles. `frame` in the
outputs is t in 0.1 s frames.

Metrics per method and file, and pooled ("all"): `predictor.evaluation.summarize_windows`.
"""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Collection, Mapping, Sequence
from pathlib import Path

import numpy as np

from experiments.figures import save_png, scene_figure
from experiments.io import atomic_write_text
from experiments.real_report import real_markdown
from predictor.base import Predictor
from predictor.evaluation import csv_text, run_windows, summarize_windows, track_windows, vehicle_split
from predictor.registry import Renamed, available_methods, build_predictors
from sim.commonroad import load_commonroad
from sim.types import FRAME_DT

FINETUNE_TEST_FRACTION = 0.5  # share of each file's vehicles held out for testing in the fine-tuned comparison


def default_predictors(rnn_checkpoint: str | os.PathLike | None = None, policy_net: str | os.PathLike | None = None,
                       ours: bool = False) -> list[Predictor]:
    """The predictors of `predictor.registry.available_methods(rnn_checkpoint, policy_net, ours)`."""
    return build_predictors(available_methods(rnn_checkpoint, policy_net, ours), policy_net, rnn_checkpoint)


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
    parts = [csv_text((), header=True)]
    for sc in scenarios:
        sel = None if agents is None else agents.get(sc.benchmark_id, ())
        if bar is not None:
            bar.total += len(track_windows(sc, obs_s, horizon_s, sel)) * len(predictors)
            bar.refresh()
        res = run_windows(sc, predictors, obs_s, horizon_s, progress=bar, agents=sel)
        parts.append(csv_text(res["rows"]))
        fig_name = f"birdseye_{sc.benchmark_id}.png"
        save_png(scene_figure(sc, res["first"], title=f"{sc.benchmark_id}: each track's first prediction"), out / fig_name)
        results["files"][sc.benchmark_id] = {
            "source": sc.source, "dt": sc.dt, "n_tracks": len(sc.tracks), "n_windows": res["n_windows"],
            "figure": fig_name, "agents": "all" if sel is None else sorted(int(i) for i in sel),
            "methods": {m: summarize_windows(res["errors"][m], res["steps"][m], horizon, res["probs"][m], res["chosen"][m])
                        for m in names},
        }
        for k in pooled:
            for m in names:
                pooled[k][m] += res[k][m]
    if bar is not None:
        bar.close()
    results["all"]["methods"] = {m: summarize_windows(pooled["errors"][m], pooled["steps"][m], horizon,
                                                      pooled["probs"][m], pooled["chosen"][m]) for m in names}
    atomic_write_text(out / "predictions.csv", "".join(parts))
    atomic_write_text(out / "results.json", json.dumps(results, indent=2) + "\n")
    atomic_write_text(out / "results.md", real_markdown(results))
    return results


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
    from experiments.checkpoints import save_checkpoint
    from predictor.finetune import FinetuneConfig, finetune_policy, network_inputs, real_policy_windows
    from predictor.network import load_policy_net
    from predictor.ours import OursPredictor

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
    save_checkpoint(tuned.checkpoint({"finetune": {k: v for k, v in report.items() if k != "history"}}),
                    out / "policy_net_finetuned.pt")
    preds = default_predictors(rnn_checkpoint, policy_net)
    preds.append(Renamed(OursPredictor(policy_net=tuned), "ours_finetuned"))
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
