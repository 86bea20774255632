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

With the tracker ("kalman", the default) every method's history is instead the smoothed track of the
vehicle's recorded positions in the same window (`experiments.real_tracking`); "none" gives
the interpolated recording as is. Files are read through commonroad-io (`sim.commonroad`): what a file holds
that cannot be used is skipped or defaulted, counted per file in results.json/md; a file that cannot be read
at all is listed as skipped with its reason and the others are evaluated; only when no file can be evaluated
is it an error. Without FILES the three NGSIM files shipped in assets/data/commonroad are used; ours and rnn
run from the shipped checkpoints assets/policy_net.pt and assets/rnn.pt.

With `--finetune` each file's vehicles are split in two (`vehicle_split`); the fine-tuned and calibrated rows
(`evaluate_real_finetuned`, `calibrate_ours`) are fitted on one side and every row is evaluated on the other;
`--finetune-fold 1` swaps the sides (`python -m experiments.real_report pool` joins the two folds).

Metrics per method and file, and pooled ("all"): `predictor.evaluation.summarize_windows`.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Collection, Mapping, Sequence
from pathlib import Path

import numpy as np

from experiments.figures import save_png, scene_figure
from experiments.io import atomic_write_text
from experiments.pool import add_backend_args, check_backend, run_jobs
from experiments.real_report import real_markdown
from experiments.real_tracking import TRACKERS, file_pos_sigma, tracked
from experiments.report import real_multimodal_markdown
from predictor.base import Predictor
from predictor.evaluation import (
    OTHERS,
    csv_text,
    multi_csv_text,
    run_windows,
    summarize_windows,
    track_windows,
    vehicle_split,
)
from predictor.registry import NO_RESIDUAL, Renamed, available_methods, build_predictors
from sim.commonroad import CommonRoadScenario, load_commonroad, warning_lines
from sim.types import FRAME_DT

FINETUNE_TEST_FRACTION = 0.5  # share of each file's vehicles held out for testing in the fine-tuned comparison
ROOT = Path(__file__).resolve().parents[1]
SHIPPED_DATA = ROOT / "assets" / "data" / "commonroad"  # the three NGSIM files (BSD-3, see its README.md)
SHIPPED_POLICY_NET = ROOT / "assets" / "policy_net.pt"
SHIPPED_RNN = ROOT / "assets" / "rnn.pt"
MAX_WINDOW_S = 60.0  # [s] longest --obs-s / --horizon-s


def shipped_files() -> list[Path]:
    """The CommonRoad files shipped with the project (the default FILES)."""
    return sorted(SHIPPED_DATA.glob("*.xml"))


def check_window(obs_s: float, horizon_s: float) -> None:
    """ValueError naming the flag unless both lengths are finite multiples of 0.1 s in range."""
    for flag, v, lo in (("--obs-s", obs_s, 0.2), ("--horizon-s", horizon_s, 0.1)):
        steps = v / FRAME_DT if isinstance(v, (int, float)) and math.isfinite(v) else math.nan
        if not (lo <= v <= MAX_WINDOW_S and abs(steps - round(steps)) < 1e-6):
            raise ValueError(f"{flag} = {v!r}; expected a finite multiple of {FRAME_DT} s in [{lo}, {MAX_WINDOW_S}] s")


def load_files(files: Sequence[str | os.PathLike]) -> tuple[list[CommonRoadScenario], dict[str, str]]:
    """Every file that can be read, and {file: one-line reason} for those that cannot (or repeat a scenario)."""
    scenarios, skipped, seen = [], {}, {}
    for f in files:
        p = Path(f)
        try:
            if p.is_dir():
                raise ValueError(f"FILES {p}: is a folder; expected a CommonRoad file (.xml, or a 2024 .pb dynamic file)")
            if not p.exists():
                raise ValueError(f"FILES {p}: no such file; expected a CommonRoad file (.xml, or a 2024 .pb dynamic file)")
            sc = load_commonroad(p)
        except (ValueError, OSError) as exc:
            skipped[str(p)] = (str(exc).splitlines() or [type(exc).__name__])[0]
            continue
        if sc.benchmark_id in seen:
            skipped[str(p)] = f"FILES {p}: benchmark id {sc.benchmark_id!r} repeats that of {seen[sc.benchmark_id]}; read once"
            continue
        seen[sc.benchmark_id] = str(p)
        scenarios.append(sc)
    return scenarios, skipped


def default_predictors(rnn_checkpoint: str | os.PathLike | None = None, policy_net: str | os.PathLike | None = None,
                       ours: bool = False, methods: Collection[str] | None = None,
                       residual: bool = True) -> list[Predictor]:
    """The predictors of `predictor.registry.available_methods(rnn_checkpoint, policy_net)`, plus
    "ours_no_policy" with `ours`; only `methods` (ValueError naming unknown ones) when given. With `residual`
    (default) ours and its ablations run with the online along-path residual correction; without it ours is the
    plain two-level predictor and "ours_no_residual" (then the same predictor) is not a row."""
    names = available_methods(rnn_checkpoint, policy_net, ours)
    if not residual:
        names = [m for m in names if m != NO_RESIDUAL]
    if ours and "ours_no_policy" not in names:
        names.append("ours_no_policy")
    if methods:
        unknown = sorted(set(methods) - set(names))
        if unknown:
            raise ValueError(f"--methods: unknown {unknown}; available {names}")
        names = [m for m in names if m in methods]
    return build_predictors(names, policy_net, rnn_checkpoint, residual=residual)


def evaluate_real(files: Sequence[str | os.PathLike], out_dir: str | os.PathLike, obs_s: float = 2.0,
                  horizon_s: float = 4.0, predictors: Sequence[Predictor] | None = None, progress: bool = False,
                  agents: Mapping[str, Collection[int]] | None = None, finetune: Mapping | None = None,
                  tracker: str = "kalman", workers: int = 1, backend: str = "local",
                  address: str | None = None, check_lights: bool = True, others: str = "predicted") -> dict:
    """Evaluate predictors on CommonRoad files and write predictions.csv, results.json, results.md, figures.

    Args:
        files: CommonRoad files (XML, or 2024 protobuf dynamic files with their map beside them); those that cannot be read are listed in results["skipped"].
        out_dir: output folder (created).
        obs_s: [s] observation window (history length).
        horizon_s: [s] longest look-ahead.
        predictors: objects following `predictor.base.Predictor`; default `default_predictors()`.
        progress: show a tqdm bar.
        agents: {benchmark_id: obstacle ids} to evaluate only those vehicles (e.g. the test side of
            `vehicle_split`); the others stay in the scene as moving obstacles. Default: every vehicle.
        finetune: facts of a fine-tuned row (see `evaluate_real_finetuned`), stored as results["finetune"].
        tracker: "kalman" (every method's history from `experiments.real_tracking`), "kalman-auto" (the same with
            the file's own position noise) or "none".
        workers, backend, address: the files in `workers` local processes or on Ray (`experiments.pool`), one
            job per file; one local worker: here, in order. The results do not depend on them.
        check_lights: check each light's phases against the recorded stop-line crossings and pass a light they
            contradict on as GREEN (`predictor.lights.LightCheck`; results["files"][id]["light_check"]).
        others: the other vehicles' moving obstacles, "predicted" (each method's own previous predictions of them)
            or "cv" (constant-velocity tracks of their tracked states, as the tracker smooths their own windows; of
            the recorded state for a vehicle seen less than `obs_s`); `predictor.evaluation.run_windows`.

    Returns:
        The results dictionary written to results.json.

    Raises:
        ValueError: no file could be evaluated (naming each file's reason), bad window lengths or predictors.
    """
    if not files:
        raise ValueError("evaluate_real: no files given; expected at least one CommonRoad file")
    check_window(obs_s, horizon_s)
    if tracker not in TRACKERS:
        raise ValueError(f"--tracker = {tracker!r}; expected one of {TRACKERS}")
    check_backend(backend, address)
    predictors = list(predictors) if predictors is not None else default_predictors()
    names = [p.name for p in predictors]
    if len(set(names)) != len(names) or not names:
        raise ValueError(f"evaluate_real: predictor names {names} must be unique and non-empty")
    horizon = round(horizon_s / FRAME_DT)
    scenarios, skipped = load_files(files)
    if not scenarios:
        raise ValueError(f"FILES: no file could be evaluated; {'; '.join(skipped.values())}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    bar, remote = None, {}
    if workers > 1 or backend != "local":
        import torch

        jobs = [(sc.benchmark_id, sc, predictors, obs_s, horizon_s, None if agents is None else
                 agents.get(sc.benchmark_id, ()), tracker, torch.get_num_threads(), check_lights, others) for sc in scenarios]
        remote = run_jobs(jobs, _file_job, workers, progress, "evaluate-real", "file", backend, address)
    elif progress:
        from tqdm import tqdm

        bar = tqdm(total=0, desc="evaluate-real", unit="pred")
    from predictor.residual import ResidualCorrected

    results = {"obs_s": obs_s, "horizon_s": horizon_s, "methods": names, "tracker": tracker, "others": others,
               "residual_corrected": [p.name for p in predictors if isinstance(p, ResidualCorrected)], "files": {},
               "skipped": skipped, "all": {"methods": {}}}
    if finetune is not None:
        results["finetune"] = dict(finetune)
    pooled = {k: {m: [] for m in names} for k in ("errors", "steps", "probs", "chosen", "modes")}
    parts, multi_parts = [csv_text((), header=True)], [multi_csv_text((), header=True)]
    for sc in scenarios:
        sel = None if agents is None else agents.get(sc.benchmark_id, ())
        if bar is not None:
            bar.total += len(track_windows(sc, obs_s, horizon_s, sel)) * len(predictors)
            bar.refresh()
        res, unmatched = remote.get(sc.benchmark_id) or _windows(sc, predictors, obs_s, horizon_s, sel, tracker, bar,
                                                                 check_lights, others)
        parts.append(csv_text(res["rows"]))
        multi_parts.append(multi_csv_text(res["multi_rows"]))
        fig_name = f"birdseye_{sc.benchmark_id}.png"
        save_png(scene_figure(sc, res["first"], title=f"{sc.benchmark_id}: each track's first prediction"), out / fig_name)
        results["files"][sc.benchmark_id] = {
            "source": sc.source, "dt": sc.dt, "n_tracks": len(sc.tracks), "n_windows": res["n_windows"],
            "figure": fig_name, "agents": "all" if sel is None else sorted(int(i) for i in sel),
            "warning_counts": sc.warning_counts, "warnings": warning_lines(sc),
            "untracked_windows": unmatched, "light_check": res["lights"],
            "tracker_pos_sigma_m": file_pos_sigma(sc) if tracker == "kalman-auto" else None,
            "methods": {m: summarize_windows(res["errors"][m], res["steps"][m], horizon, res["probs"][m], res["chosen"][m],
                                             res["modes"][m]) for m in names},
        }
        for k in pooled:
            for m in names:
                pooled[k][m] += res[k][m]
    if bar is not None:
        bar.close()
    results["all"]["methods"] = {m: summarize_windows(pooled["errors"][m], pooled["steps"][m], horizon,
                                                      pooled["probs"][m], pooled["chosen"][m], pooled["modes"][m])
                                 for m in names}
    atomic_write_text(out / "predictions.csv", "".join(parts))
    atomic_write_text(out / "predictions_multi.csv", "".join(multi_parts))
    atomic_write_text(out / "results.json", json.dumps(results, indent=2) + "\n")
    atomic_write_text(out / "results.md", real_markdown(results) + files_markdown(results)
                      + real_multimodal_markdown(results))
    return results


def _windows(sc: CommonRoadScenario, predictors, obs_s: float, horizon_s: float, sel, tracker: str, bar=None,
             check_lights: bool = True, others: str = "predicted"):
    """`run_windows` of one file through the tracking front end; and the count of windows it could not track."""
    preds, scene = tracked(predictors, sc, obs_s, tracker)
    state = None if scene is None else (lambda hist, frame: scene.history(hist, frame)[-1])
    res = run_windows(sc, preds, obs_s, horizon_s, progress=bar, agents=sel, check_lights=check_lights, others=others,
                      tracked_state=state)
    return res, 0 if scene is None else scene.unmatched


def _file_job(job: tuple) -> tuple:
    """One file as a pool job (torch threads as in the calling process): `_windows` of it."""
    _, sc, predictors, obs_s, horizon_s, sel, tracker, threads, check_lights, others = job
    torch_threads(threads)
    return _windows(sc, predictors, obs_s, horizon_s, sel, tracker, check_lights=check_lights, others=others)


def files_markdown(results: dict) -> str:
    """The results.md section on the front end and on what was read, defaulted or skipped in each file."""
    lines = ["", "## Inputs", "",
             ("Histories: the Kalman filter + RTS smoother of `predictor.tracking` over each vehicle's recorded "
              "positions in the observation window (`experiments.real_tracking`), the same for every method, with "
              + ("each file's own position noise (`predictor.tracking.position_noise_sigma`)." if results["tracker"] == "kalman-auto"
                 else "the simulated sensor's noise model (`predictor.tracking.SENSOR_NOISE`).")
              if results["tracker"].startswith("kalman") else "Histories: the recorded states, interpolated to 0.1 s."), ""]
    for bid, block in results["files"].items():
        counts = block.get("warning_counts", {})
        sigma = block.get("tracker_pos_sigma_m")
        lines.append(f"- {block['source']} ({bid}): read" + (f" (position noise {sigma:.4f} m, estimated)" if sigma else "") + (
            "; " + ", ".join(f"{n} x {k}" for k, n in counts.items()) + " (skipped or defaulted, see results.json)"
            if counts else ", nothing skipped"))
        for light, frame in ((block.get("light_check") or {}).get("dropped") or {}).items():
            ok, late = block["light_check"]["crossings"].get(light, (0, 0))
            lines.append(f"  - traffic light {light}: phases dropped at frame {frame} (taken as GREEN from then on); "
                         f"its own stop-line crossings: {late} late in RED, {ok} agreeing")
        lines += [f"  - {w}" for w in block.get("warnings", [])[:10]]
        if len(block.get("warnings", [])) > 10:
            lines.append(f"  - ... {len(block['warnings']) - 10} more in results.json")
    for f, reason in results.get("skipped", {}).items():
        lines.append(f"- SKIPPED: {reason if f in reason else f + ': ' + reason}")
    return "\n".join(lines) + "\n"


def real_problems(sc: CommonRoadScenario, ours, agents: Collection[int], obs_s: float = 2.0, horizon_s: float = 4.0,
                  tracker: str = "kalman", check_lights: bool = True, others: str = "predicted") -> list[tuple]:
    """The prediction problems of `trajpred fit-weights` from a recording: (history, network probabilities, context,
    true future (H, 2), NaN rows where the recording has no position) of every window of the vehicles `agents`,
    exactly as `ours` (an `OursPredictor`) meets them in `evaluate_real` (the tracked history, the light check,
    its own previous predictions of the other vehicles, or with `others` "cv" their constant-velocity tracks)."""
    seen: list[tuple] = []
    orig = ours._low_level

    def spy(hist, probs, n, ctx, net):
        seen.append((hist, probs, ctx))
        return orig(hist, probs, n, ctx, net)

    ours._low_level = spy
    try:
        _windows(sc, [ours], obs_s, horizon_s, agents, tracker, check_lights=check_lights, others=others)
    finally:
        del ours._low_level
    windows = track_windows(sc, obs_s, horizon_s, agents)
    if len(windows) != len(seen):  # run_windows predicts the windows in this order, one call each
        raise RuntimeError(f"real_problems: {len(seen)} predictions for {len(windows)} windows of {sc.benchmark_id}")
    horizon = round(horizon_s / FRAME_DT)
    out = []
    for (hist, probs, ctx), w in zip(seen, windows):
        fut = np.full((horizon, 2), np.nan)
        fut[w["steps"] - 1] = w["truth"]
        out.append((hist, probs, ctx, fut))
    return out


def real_rnn_windows(sc: CommonRoadScenario, rnn, agents: Collection[int], obs_s: float = 2.0, horizon_s: float = 4.0,
                     tracker: str = "kalman") -> tuple[np.ndarray, np.ndarray]:
    """Fine-tuning windows of the RNN baseline from a recording: its inputs (N, T, 7) (`RNNPredictor.inputs` of the
    history `evaluate_real` hands it, through the same tracker) and the recorded futures (N, t_pred, 2) in the
    latest pose's frame, times the inputs' shrink, NaN rows where the recording has no position."""
    from predictor.features import N_KIN, to_local

    _, scene = tracked([], sc, obs_s, tracker)
    t_pred, ratio = rnn.net.config["t_pred"], sc.dt / FRAME_DT
    feats, futs = [], []
    for w in track_windows(sc, obs_s, horizon_s, agents):
        hist = w["history"] if scene is None else scene.history(w["history"], round(w["time_step"] * ratio))
        x, k = rnn.inputs(hist[-rnn.net.config["t_obs"]:])
        fut = np.full((t_pred, 2), np.nan)
        keep = w["steps"] <= t_pred
        fut[w["steps"][keep] - 1] = k * to_local(w["truth"][keep], hist[-1, :3])
        feats.append(x)
        futs.append(fut)
    if not feats:
        return np.zeros((0, round(obs_s / FRAME_DT), N_KIN), np.float32), np.zeros((0, t_pred, 2))
    return np.stack(feats), np.stack(futs)


def calibrate_ours(scenarios: Sequence[CommonRoadScenario], ours, agents: Mapping[str, Collection[int]],
                   obs_s: float = 2.0, horizon_s: float = 4.0, tracker: str = "kalman", passes: int = 1,
                   log=None, others: str = "predicted") -> tuple[object, dict]:
    """Ours with its cost weights, driver model, policy temperature and heading anchor refitted on recorded
    vehicles: the coordinate search of `trajpred fit-weights` (`experiments.fit_weights.fit`, the mean squared
    error at 1-4 s through the solve) from `ours`'s values, on the problems of the vehicles `agents` of each file
    (`real_problems`; the fine-tune side of `vehicle_split`, so the test vehicles never enter the fit).

    Returns:
        (the calibrated predictor, named "ours_calibrated"; the fit as the JSON of `trajpred fit-weights`).
    """
    from dataclasses import replace

    from experiments.fit_weights import fit
    from predictor.longitudinal import DriverModel

    problems = []
    for sc in scenarios:
        problems += real_problems(sc, ours, agents.get(sc.benchmark_id, ()), obs_s, horizon_s, tracker, others=others)
    if not problems:
        raise ValueError("calibrate_ours: no window on the fine-tune vehicles; expected tracks of at least "
                         f"{obs_s} s + 0.1 s")
    weights, driver, fields, j0, j1 = fit(problems, ours, passes=passes, log=log or (lambda _msg: None))
    tuned = replace(ours, params=replace(ours.params, weights=weights), driver=DriverModel(**driver), label="ours_calibrated",
                    **fields)
    report = {"schema_version": 1, "method": "coordinate search on the mean squared error at 1-4 s through the solve "
              "(trajpred fit-weights), on the fine-tune vehicles of real recordings",
              "files": [sc.benchmark_id for sc in scenarios], "problems": len(problems), "passes": passes,
              "objective_start_m2": j0, "objective_fitted_m2": j1, "weights": weights, "driver": driver, **fields}
    return tuned, report


def evaluate_real_finetuned(files: Sequence[str | os.PathLike], out_dir: str | os.PathLike,
                            policy_net: str | os.PathLike, rnn_checkpoint: str | os.PathLike | None = None,
                            test_fraction: float = FINETUNE_TEST_FRACTION, seed: int = 0, cfg=None,
                            obs_s: float = 2.0, horizon_s: float = 4.0, progress: bool = False,
                            methods: Collection[str] | None = None, tracker: str = "kalman",
                            calibrate_passes: int = 1, fold: int = 0, others: str = "predicted",
                            residual: bool = True) -> dict:
    """Sim-to-real and fine-tuned rows side by side, on held-out vehicles.

    Each file's vehicles are split with `vehicle_split(sc, test_fraction, seed)`. The fine-tune vehicles' tracks
    are labelled by `sim.labels.label_agent` (`predictor.finetune.real_policy_windows`, windows of the
    evaluation's observation window, round(obs_s / 0.1) rows: the network runs on histories shorter than its
    trained t_obs as given, so fine-tuning sees exactly what evaluation feeds it). A copy of the network is
    fine-tuned on the windows of all files pooled (`predictor.finetune.finetune_policy`) and written to
    `out_dir/policy_net_finetuned.pt`. Then cv, ctrv, poly, rnn (with a checkpoint), "ours" (the network as is)
    and "ours_finetuned" run on the test vehicles only (the fine-tune vehicles stay in the scene as obstacles).
    With `calibrate_passes` > 0 also "ours_calibrated": ours (the shipped network) whose weights and driver model
    were refitted on the fine-tune vehicles (`calibrate_ours`, that many coordinate-search passes; the fit is written
    to `out_dir/ours_params_calibrated.json`). `fold` 1 swaps the two sides of the split, so that folds 0 and 1
    together evaluate every vehicle once, each by rows fitted without it (2-fold cross-fitting).

    Args:
        methods: keep only these rows (default all).
        others: the other vehicles' moving obstacles, in the evaluation and the calibration (`evaluate_real`).
        residual: ours, ours_finetuned and ours_calibrated with the online residual correction (default).
        cfg: a `predictor.finetune.FinetuneConfig` (default its defaults with `seed`).

    Returns:
        The results dictionary, with results["finetune"] describing the split and the fine-tuning.
    """
    from experiments.checkpoints import save_checkpoint
    from predictor.finetune import FinetuneConfig, finetune_policy, network_inputs, real_policy_windows
    from predictor.network import load_policy_net
    from predictor.ours import OursPredictor
    from predictor.residual import ResidualCorrected

    if not files:
        raise ValueError("evaluate_real_finetuned: no files given; expected at least one CommonRoad file")
    if fold not in (0, 1):
        raise ValueError(f"--finetune-fold = {fold!r}; expected 0 or 1")
    cfg = cfg if cfg is not None else FinetuneConfig(seed=seed)
    net = load_policy_net(policy_net)
    hists, labels, maps, test, train_ids, scenarios = [], [], [], {}, {}, []
    for f in files:
        sc = load_commonroad(f)
        scenarios.append(sc)
        tr, te = vehicle_split(sc, test_fraction, seed)
        if fold == 1:  # the other side: fine-tune on the test vehicles of fold 0, test on its fine-tune vehicles
            tr, te = te, tr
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
    preds = default_predictors(rnn_checkpoint, policy_net, residual=residual)
    corrected = ResidualCorrected if residual else (lambda p: p)
    preds.append(corrected(Renamed(OursPredictor(policy_net=tuned), "ours_finetuned")))
    rnn = next((p for p in preds if p.name == "rnn"), None)
    rnn_report = None
    if rnn is not None and (not methods or "rnn_finetuned" in methods):
        from predictor.finetune import finetune_rnn
        from predictor.rnn import RNNPredictor

        parts = [real_rnn_windows(sc, rnn, train_ids[sc.benchmark_id], obs_s, horizon_s, tracker) for sc in scenarios]
        x = np.concatenate([p[0] for p in parts])
        if len(x):
            tuned_rnn, rnn_report = finetune_rnn(rnn.net, x, np.concatenate([p[1] for p in parts]), cfg)
            save_checkpoint(tuned_rnn.checkpoint({"finetune": {k: v for k, v in rnn_report.items() if k != "history"}}),
                            out / "rnn_finetuned.pt")
            preds.append(Renamed(RNNPredictor(tuned_rnn), "rnn_finetuned"))
    calibration = None
    if calibrate_passes > 0 and (not methods or "ours_calibrated" in methods):
        ours = next(p for p in preds if p.name == "ours")
        ours = ours.inner if residual else ours  # the fit runs through the solve, uncorrected
        calibrated, calibration = calibrate_ours(scenarios, ours, {k: set(v) for k, v in train_ids.items()}, obs_s,
                                                 horizon_s, tracker, calibrate_passes,
                                                 log=(lambda msg: print(f"calibrate: {msg}", file=sys.stderr))
                                                 if progress else None, others=others)
        atomic_write_text(out / "ours_params_calibrated.json", json.dumps(calibration, indent=2) + "\n")
        preds.append(corrected(calibrated))
    if methods:
        unknown = sorted(set(methods) - {p.name for p in preds})
        if unknown:
            raise ValueError(f"methods: unknown {unknown}; available {[p.name for p in preds]}")
        preds = [p for p in preds if p.name in methods]
    facts = {**report, "test_fraction": test_fraction, "split_seed": seed, "fold": fold,
             "checkpoint": "policy_net_finetuned.pt",
             "source_checkpoint": str(policy_net), "finetune_vehicles": train_ids,
             "rnn_finetune": None if rnn_report is None else {
                 "checkpoint": "rnn_finetuned.pt", **{k: v for k, v in rnn_report.items() if k != "history"}},
             "calibration": None if calibration is None else {
                 "file": "ours_params_calibrated.json",
                 **{k: calibration[k] for k in ("problems", "passes", "objective_start_m2", "objective_fitted_m2")}}}
    return evaluate_real(files, out, obs_s, horizon_s, preds, progress, agents=test, finetune=facts, tracker=tracker,
                         others=others)


def _run(args: argparse.Namespace) -> int:
    check_window(args.obs_s, args.horizon_s)
    files = args.scenario_files or shipped_files()
    torch_threads(args.threads)
    if args.finetune:
        if args.policy_net is None:
            raise ValueError("--finetune needs --policy-net (the network to fine-tune)")
        if isinstance(args.calibrate_passes, bool) or args.calibrate_passes < 0:
            raise ValueError(f"--calibrate-passes = {args.calibrate_passes!r}; expected an integer >= 0")
        from predictor.finetune import FinetuneConfig

        keep = [m.strip() for m in args.methods.split(",") if m.strip()] or None
        res = evaluate_real_finetuned(files, args.out, args.policy_net, args.rnn, args.finetune_test_fraction,
                                      args.seed, FinetuneConfig(args.finetune_epochs, args.finetune_lr, args.seed,
                                                                threads=args.threads),
                                      args.obs_s, args.horizon_s, not args.quiet, keep, args.tracker,
                                      args.calibrate_passes, args.finetune_fold, args.others,
                                      args.residual == "on")
        _print(res, args.out)
        return 0
    keep = [m.strip() for m in args.methods.split(",") if m.strip()]
    preds = default_predictors(args.rnn, args.policy_net, args.ours, keep, args.residual == "on")
    res = evaluate_real(files, args.out, args.obs_s, args.horizon_s, preds, progress=not args.quiet,
                        tracker=args.tracker, workers=args.workers, backend=args.backend, address=args.address,
                        check_lights=args.light_check == "on", others=args.others)
    _print(res, args.out)
    return 0


def torch_threads(n: int) -> None:
    """Set torch's intra-op threads (the machine is shared: 1 by default)."""
    if n < 1:
        raise ValueError(f"--threads = {n!r}; expected >= 1")
    import torch

    torch.set_num_threads(n)


def _print(res: dict, out_dir) -> None:
    for f, reason in res.get("skipped", {}).items():
        print(f"trajpred evaluate-real: skipped {reason if f in reason else f + ': ' + reason}", file=sys.stderr)
    for block in res["files"].values():
        if block.get("warning_counts"):
            counts = ", ".join(f"{n} x {k}" for k, n in block["warning_counts"].items())
            print(f"trajpred evaluate-real: warning: {block['source']}: {counts} (skipped or defaulted; "
                  "see results.md)", file=sys.stderr)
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
    # dest "scenario_files", not "files": a file that cannot be read is skipped with its reason, not fatal
    p.add_argument("scenario_files", nargs="*", metavar="FILES",
                   help="CommonRoad files: XML (2018b, 2020a) or 2024 protobuf dynamic files (.pb, their map file beside them); default: the NGSIM files shipped in assets/data/commonroad")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--obs-s", type=float, default=2.0, help="observation window [s] (default 2)")
    p.add_argument("--horizon-s", type=float, default=4.0, help="longest look-ahead [s] (default 4)")
    p.add_argument("--methods", default="", help="comma-separated subset of the methods (default all)")
    p.add_argument("--rnn", default=str(SHIPPED_RNN), help="RNN encoder-decoder checkpoint of method rnn "
                   "(default the shipped assets/rnn.pt)")
    p.add_argument("--policy-net", default=str(SHIPPED_POLICY_NET), help="policy-network checkpoint of method ours "
                   "(default the shipped assets/policy_net.pt)")
    p.add_argument("--ours", action="store_true", help="also add ours_no_policy (the FORWARD policy only)")
    p.add_argument("--tracker", default="kalman", choices=TRACKERS,
                   help="histories of every method: kalman (filter + smoother of the recorded positions with the "
                        "simulated sensor's noise, default), kalman-auto (the same with each file's own position "
                        "noise, estimated from its tracks) or none (the recorded states)")
    p.add_argument("--light-check", default="on", choices=("on", "off"),
                   help="on (default): a traffic light whose phases the recorded vehicles contradict (late RED "
                        "crossings, `predictor.lights`) is taken as GREEN from then on; off: the file's cycles as given")
    p.add_argument("--residual", default="on", choices=("on", "off"),
                   help="on (default): ours (and ours_finetuned, ours_calibrated) corrects its along-path error online "
                        "from the scene's earlier predictions (`predictor.residual`), beside the row ours_no_residual; "
                        "off: ours is the plain two-level predictor, as in reproduce and drive")
    p.add_argument("--others", default="predicted", choices=OTHERS,
                   help="the other vehicles as moving obstacles: predicted (each method's own previous predictions of "
                        "them, default) or cv (constant-velocity tracks of their tracked states)")
    p.add_argument("--finetune", action="store_true",
                   help="split each file's vehicles; add ours_finetuned (the --policy-net fine-tuned on one side), "
                        "rnn_finetuned (the --rnn fine-tuned there) and ours_calibrated (ours' weights and driver model "
                        "refitted there; about 20 min on the shipped files) and evaluate every row on the other side only")
    p.add_argument("--finetune-test-fraction", type=float, default=FINETUNE_TEST_FRACTION,
                   help=f"share of each file's vehicles held out for testing (default {FINETUNE_TEST_FRACTION})")
    p.add_argument("--finetune-epochs", type=int, default=5, help="fine-tuning epochs (default 5)")
    p.add_argument("--finetune-lr", type=float, default=1e-4, help="fine-tuning learning rate (default 1e-4)")
    p.add_argument("--finetune-fold", type=int, default=0,
                   help="0 (default): fine-tune on one side of the split and test on the other; 1: the sides swapped "
                        "(folds 0 and 1 together test every vehicle once)")
    p.add_argument("--calibrate-passes", type=int, default=1,
                   help="with --finetune: coordinate-search passes of ours_calibrated, ours with its weights and driver "
                        "model refitted on the fine-tune vehicles (default 1; 0: no ours_calibrated row)")
    p.add_argument("--seed", type=int, default=0, help="seed of the vehicle split and the fine-tuning (default 0)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--workers", type=int, default=1, help="files evaluated in parallel (default 1: in this process)")
    add_backend_args(p)
    p.set_defaults(func=_run)
