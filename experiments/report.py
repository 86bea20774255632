"""The reproduction report: results.json (every number) and results.md (tables beside the paper's, figures, goals)."""

from __future__ import annotations

import json
import math
import os
import platform
import statistics
from pathlib import Path

from experiments.io import atomic_write_text
from predictor.metrics import BASELINES

# Figures the paper reports (Sec. VII, Table I); numbers not given there are absent.
PAPER_CASES: dict[str, dict[str, float]] = {
    "curved_road": {"end_frame_improvement_pct": 44.0, "max_inst_error_baseline_m": 6.3, "max_inst_error_ours_m": 3.0},
    "intersection_construction": {"end_frame_improvement_pct": 56.0},
}
PAPER_RUNTIME: dict = {
    "count": 3886,
    "machine": "Intel i7-8700K + NVIDIA GTX 1080 Ti (network on GPU)",
    "stages": {
        "network_ms": {"avg": 2.9, "std": 2.2, "max": 7.2},
        "cost_map_ms": {"avg": 16.2, "std": 3.1, "max": 27.0},
        "optimization_ms": {"avg": 3.4, "std": 6.0, "max": 40.0},
        "total_ms": {"avg": 22.6, "std": 7.6, "max": 68.5},
    },
}
STAGE_TITLES = {
    "network_ms": "Network inference",
    "cost_map_ms": "Cost map rendering",
    "optimization_ms": "Non-linear optimization",
    "total_ms": "**Total**",
}
GOAL_IMPROVEMENT = {"curved_road": 44.0, "intersection_construction": 56.0}
GOAL_TOWN_RATIOS = {"cv": 0.5, "rnn": 0.7}
GOAL_MODES = {"own_top1_fde": 0.5, "lane_cv": 0.8}  # issue 14: minFDE_6 of ours <= these x the reference
MODE_KS = (1, 3, 6)


def _clean(obj):
    """JSON-safe copy: numpy scalars/arrays to Python, non-finite floats to None."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if hasattr(obj, "tolist"):
        return _clean(obj.tolist())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    return obj


def evaluate_goals(results: dict) -> list[dict]:
    """The issue's goals checked against the measured numbers, each with its shortfall stated.

    Args:
        results: the reproduction results (see `experiments.reproduce`), with "cases".

    Returns:
        One record per goal: {"goal", "case", "measured", "target", "met", "shortfall"}.
    """
    goals: list[dict] = []
    for case, c in results["cases"].items():
        ms = c["methods"]
        if "ours" not in ms or not c.get("held_out", True):  # training towns (tuning) are not scored
            continue
        ours = ms["ours"]["rmse_4s"]
        for b in BASELINES:
            if b not in ms:
                continue
            ref = ms[b]["rmse_4s"]
            met = ours < ref
            goals.append(
                {
                    "goal": f"ours beats {b} at 4 s",
                    "case": case,
                    "measured": ours,
                    "target": ref,
                    "met": met,
                    "shortfall": ""
                    if met
                    else f"ours {ours:.2f} m vs {b} {ref:.2f} m (+{ours - ref:.2f} m, {100 * (ours / ref - 1):.0f} % worse)",
                }
            )
        if case in GOAL_IMPROVEMENT and c.get("end_frame_improvement_pct") is not None:
            imp, target = c["end_frame_improvement_pct"], GOAL_IMPROVEMENT[case]
            met = imp > target
            goals.append(
                {
                    "goal": f"end-frame improvement over best baseline > paper's {target:.0f} %",
                    "case": case,
                    "measured": imp,
                    "target": target,
                    "met": met,
                    "shortfall": "" if met else f"{imp:.1f} % vs {target:.0f} % ({target - imp:.1f} points short)",
                }
            )
        if c.get("kind") == "towns":
            for b, limit in GOAL_TOWN_RATIOS.items():
                if b not in ms or not ms[b]["rmse_4s"] > 0:
                    continue
                ratio = ours / ms[b]["rmse_4s"]
                met = ratio <= limit
                goals.append(
                    {
                        "goal": f"random towns: RMSE@4s ours/{b} <= {limit}",
                        "case": case,
                        "measured": ratio,
                        "target": limit,
                        "met": met,
                        "shortfall": "" if met else f"ratio {ratio:.2f} vs {limit} ({ratio - limit:+.2f})",
                    }
                )
    goals += multimodal_goals(results)
    return goals


def _goal(goal: str, case: str, measured: float, target: float, met: bool, shortfall: str) -> dict:
    return {"goal": goal, "case": case, "measured": measured, "target": target, "met": met,
            "shortfall": "" if met else shortfall}


def multimodal_goals(results: dict) -> list[dict]:
    """Issue 14's goals on the held-out towns: minFDE_6 of ours <= 0.5 x its top-1 FDE and <= 0.8 x lane_cv's
    minFDE_6, and its Brier-minFDE_6 below that of every multimodal baseline (a method with more than one mode)."""
    goals = []
    for case, c in results["cases"].items():
        mm = c.get("multimodal", {})
        if c.get("kind") != "towns" or not c.get("held_out", True) or "ours" not in mm or not mm["ours"].get("k6"):
            continue
        ours = mm["ours"]["k6"]
        top1 = c["methods"]["ours"]["fde"]
        lim = GOAL_MODES["own_top1_fde"] * top1
        goals.append(_goal(f"minFDE_6 ours <= {GOAL_MODES['own_top1_fde']} x its top-1 FDE", case, ours["min_fde"], lim,
                           ours["min_fde"] <= lim, f"{ours['min_fde']:.2f} m vs {lim:.2f} m (top-1 FDE {top1:.2f} m)"))
        if mm.get("lane_cv", {}).get("k6"):
            ref = mm["lane_cv"]["k6"]["min_fde"]
            lim = GOAL_MODES["lane_cv"] * ref
            goals.append(_goal(f"minFDE_6 ours <= {GOAL_MODES['lane_cv']} x lane_cv's", case, ours["min_fde"], lim,
                               ours["min_fde"] <= lim, f"{ours['min_fde']:.2f} m vs {lim:.2f} m (lane_cv {ref:.2f} m)"))
        for b in BASELINES:
            r = mm.get(b, {})
            if r.get("mean_modes", 1.0) <= 1.0 or not r.get("k6"):
                continue
            ref = r["k6"]["brier_min_fde"]
            goals.append(_goal(f"Brier-minFDE_6 ours < {b}'s", case, ours["brier_min_fde"], ref,
                               ours["brier_min_fde"] < ref, f"{ours['brier_min_fde']:.2f} vs {ref:.2f}"))
    return goals


def multimodal_table(mm: dict) -> list[str]:
    """Markdown rows of the multimodal metrics {method: summarize_modes output} at k = 1, 3, 6."""
    head = ("| method | # pred | modes (mean) | " + " | ".join(f"minADE_{k}" for k in MODE_KS) + " | "
            + " | ".join(f"minFDE_{k}" for k in MODE_KS) + " | " + " | ".join(f"MR_{k}" for k in MODE_KS)
            + " | " + " | ".join(f"Brier-minFDE_{k}" for k in MODE_KS) + " | NLL_6 |")
    lines = [head, "|---|---|---|" + "---|" * (4 * len(MODE_KS) + 1)]
    for m, r in mm.items():
        ks = [r.get(f"k{k}", {}) for k in MODE_KS]
        cells = ([_f(k.get("min_ade")) for k in ks] + [_f(k.get("min_fde")) for k in ks]
                 + [_f(k.get("miss_rate")) for k in ks] + [_f(k.get("brier_min_fde")) for k in ks]
                 + [_f(ks[-1].get("nll"))])
        name = f"**{m}**" if m == "ours" else m
        lines.append(f"| {name} | {r.get('n', 0)} | {_f(r.get('mean_modes'), '{:.1f}')} | " + " | ".join(cells) + " |")
    return lines


MULTIMODAL_NOTE = ("Multimodal metrics (Argoverse 2 conventions): each method's k most probable modes, probabilities "
                   "renormalised over them; minADE_k / minFDE_k [m] of the best of them, MR_k the share with minFDE_k "
                   "> 2 m, Brier-minFDE_k = minFDE_k + (1 - p of that mode)^2, NLL_6 [nats] of the true end point "
                   "under the modes' Gaussians where a covariance is given. A method without modes is one mode of "
                   "probability 1; k = 1 is the most probable mode (ours' top-1 tables score the probability-weighted "
                   "mean of its modes instead). Every mode is in [predictions_multi.csv](predictions_multi.csv).")


def real_multimodal_markdown(results: dict) -> str:
    """The results.md section of `trajpred evaluate-real` on the multimodal metrics: all files pooled, then each."""
    blocks = [("all files", results.get("all", {}))] + list(results.get("files", {}).items())
    lines = ["", "## Multimodal forecasts", "", MULTIMODAL_NOTE,
             "A window's end point is its last compared step (shorter near a track's end).", ""]
    for name, block in blocks:
        mm = {m: r["multimodal"] for m, r in block.get("methods", {}).items() if r.get("multimodal")}
        if mm:
            lines += [f"### {name}", "", *multimodal_table(mm), ""]
    return "\n".join(lines) if len(lines) > 6 else ""


def _f(x, fmt: str = "{:.2f}") -> str:
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else fmt.format(x)


def _case_table(c: dict) -> list[str]:
    lines = [
        "| method | # pred | RMSE 1 s [m] | RMSE 2 s [m] | RMSE 3 s [m] | RMSE 4 s [m] | ADE [m] | FDE [m] | miss rate (>2 m) | max inst. err [m] |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for m, r in c["methods"].items():
        name = f"**{m}**" if m == "ours" else m
        lines.append(
            f"| {name} | {r['n']} | {_f(r['rmse_1s'])} | {_f(r['rmse_2s'])} | {_f(r['rmse_3s'])} | {_f(r['rmse_4s'])} "
            f"| {_f(r['ade'])} | {_f(r['fde'])} | {_f(r['miss_rate'])} | {_f(r['max_inst_error'])} |"
        )
    return lines


def summary_table(cases: dict) -> list[str]:
    """RMSE at 4 s of every method (rows) in every case (columns), the best per case in bold."""
    names = list(cases)
    methods = list(dict.fromkeys(m for c in cases.values() for m in c["methods"]))
    lines = ["| method | " + " | ".join(f"`{n}`" for n in names) + " |", "|---|" + "---|" * len(names)]
    best = {n: min((r["rmse_4s"] for r in cases[n]["methods"].values()), default=None) for n in names}
    for m in methods:
        cells = []
        for n in names:
            r = cases[n]["methods"].get(m)
            v = None if r is None else r["rmse_4s"]
            cells.append("n/a" if v is None else (f"**{v:.2f}**" if v == best[n] else f"{v:.2f}"))
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    imp = [_f(cases[n].get("end_frame_improvement_pct"), "{:.0f} %") for n in names]
    lines.append("| ours vs best baseline | " + " | ".join(imp) + " |")
    return lines


def runtime_table(runtime: dict) -> list[str]:
    """The paper's Table I layout, ours beside the paper's, as markdown lines."""
    lines = [
        "| # of predictions | time [ms] | " + " | ".join(STAGE_TITLES.values()) + " |",
        "|---|---|" + "---|" * len(STAGE_TITLES),
    ]
    blocks = [("this run", runtime)]
    if runtime.get("steady"):
        blocks.append(("this run, steady", runtime["steady"]))
    for label, src in (*blocks, ("paper", PAPER_RUNTIME)):
        for i, stat in enumerate(("avg", "std", "max")):
            cells = [
                _f(src["stages"].get(k, {}).get(stat), "{:.1f}" if label == "paper" else "{:.2f}") for k in STAGE_TITLES
            ]
            head = f"{src['count']} ({label})" if i == 0 else ""
            lines.append(f"| {head} | {stat} | " + " | ".join(cells) + " |")
    return lines


def perception_markdown(results: dict) -> list[str]:
    """results.md section of a `--perception camera` run: the camera front end's scores per case (the
    held-out towns pooled: recall and precision weighted by counts, medians of the towns' medians, the worst
    p95) and ours' RMSE at 4 s on the same predictions with truth and camera perception."""
    per, pair = results["perception"], results.get("camera_vs_truth_rmse_4s", {})
    groups: dict[str, list[dict]] = {}
    for name, sc in per.items():
        groups.setdefault("random_towns" if name.startswith("random_town_") else name, []).append(sc)
    out = ["## Camera perception (`--perception camera`)", "",
           "Tracker output against the truth, cars at least half visible within 40 m (per case; the held-out towns "
           "pooled: counts-weighted recall and precision, the median of the towns' medians, the worst p95). The last "
           "column: ours' RMSE at 4 s on the same predictions, default sensor model -> camera.", "",
           "| case | recall | precision | position error median / p95 [m] | heading error median / p95 [deg] | "
           "id switches | ours RMSE@4s truth -> camera [m] |", "|---|---|---|---|---|---|---|"]
    for case, eps in groups.items():
        nt, ne = sum(e["n_truth"] for e in eps), sum(e["n_estimates"] for e in eps)
        rec = sum(e["recall"] * e["n_truth"] for e in eps) / nt if nt else float("nan")
        prec = sum(e["precision"] * e["n_estimates"] for e in eps) / ne if ne else float("nan")
        med = {k: float(statistics.median(e[k] for e in eps)) for k in ("pos_err_median_m", "heading_err_median_deg")}
        p = pair.get(case)
        out.append(f"| `{case}` | {rec:.3f} | {prec:.3f} | {med['pos_err_median_m']:.3f} / "
                   f"{max(e['pos_err_p95_m'] for e in eps):.2f} | {med['heading_err_median_deg']:.2f} / "
                   f"{max(e['heading_err_p95_deg'] for e in eps):.1f} | {sum(e['id_switches'] for e in eps)} | "
                   + (f"{p['rmse_a']:.2f} -> {p['rmse_b']:.2f} ({p['ratio']:.2f}x) |" if p else "- |"))
    return out + [""]


def render_markdown(results: dict) -> str:
    """results.md: how it was run, per-case tables and figures beside the paper, runtime, red light, goals."""
    out = [
        "# trajpred: reproduction of Ding & Shen (ICRA 2019), Sec. VII",
        "",
        f"Command: `{results.get('command', 'trajpred reproduce')}`  ",
        f"Machine: {results.get('machine', '?')}  ",
        f"Wall time: {_f(results.get('elapsed_s'), '{:.0f}')} s; quick: {results.get('quick', False)}  ",
        f"Checkpoints: {results.get('checkpoints', {})}  ",
        f"Evaluation town seeds: {results.get('eval_seeds_note', '')}",
        "",
        "Metrics: e = ||predicted - true|| per prediction and step; RMSE(t) = sqrt(mean e(t)^2) over all predictions;",
        "instantaneous error = mean of e over one prediction's 4 s horizon; end-frame improvement =",
        "100 (1 - RMSE_ours(4 s) / min over baselines RMSE(4 s)). Every number is in [results.json](results.json),",
        "every prediction in [predictions.csv](predictions.csv).",
        "",
    ]
    if results["cases"]:
        out += ["## Summary: RMSE at 4 s [m] per case (best in bold)", "", *summary_table(results["cases"]), ""]
    if results.get("fig5"):
        out += ["The paper's Fig. 5 layout (top: sensor image with past observations in orange and predictions; "
                "middle: RMSE vs look-ahead; bottom: instantaneous error around the event):", "",
                f"![Fig. 5]({results['fig5']})", ""]
    goals = results.get("goals", [])
    missed = [g for g in goals if not g["met"]]
    out += ["## Goals", "", f"{len(goals) - len(missed)} of {len(goals)} goals met."]
    if missed:
        out += ["", "Where ours falls short:", ""]
        out += [f"- {g['case']}: {g['goal']}: {g['shortfall']}" for g in missed]
    out.append("")
    for case, c in results["cases"].items():
        out += [f"## {c.get('title', case)} (`{case}`)", ""]
        if c.get("note"):
            out += [c["note"], ""]
        out += _case_table(c) + [""]
        if c.get("multimodal"):
            out += ["Multimodal forecasts:", "", *multimodal_table(c["multimodal"]), ""]
        if c.get("end_frame_improvement_pct") is not None:
            line = f"End-frame (4 s) improvement of ours over the best baseline ({c['best_baseline']}): **{c['end_frame_improvement_pct']:.1f} %**"
            paper = PAPER_CASES.get(case, {})
            if "end_frame_improvement_pct" in paper:
                line += f" (paper: {paper['end_frame_improvement_pct']:.0f} %)"
            out.append(line + ".  ")
        if c.get("max_inst_error_roi"):
            roi = c["max_inst_error_roi"]
            best = min((m for m in roi if m in BASELINES), key=lambda m: roi[m], default=None)
            line = "Max instantaneous error around the event: " + ", ".join(f"{m} {_f(v)} m" for m, v in roi.items())
            paper = PAPER_CASES.get(case, {})
            if "max_inst_error_baseline_m" in paper:
                line += f" (paper: baselines {paper['max_inst_error_baseline_m']} m -> ours {paper['max_inst_error_ours_m']} m)"
            if best:
                line += f"; best baseline {best}"
            out.append(line + ".")
        out.append("")
        files = c.get("files", {})
        for key in ("sensor", "birdseye", "lookahead", "instantaneous", "ablations", "min_fde"):
            if key in files:
                out.append(f"![{case} {key}]({files[key]})")
        links = [f"[{k}]({files[k]})" for k in ("video", "rrd") if k in files]
        if links:
            out += ["", "Media: " + ", ".join(links)]
        out.append("")
    if results.get("multimodal_pooled"):
        out += ["## Multimodal forecasts, every case pooled", "", MULTIMODAL_NOTE, "",
                *multimodal_table(results["multimodal_pooled"]), ""]
    if results.get("ours_sanity"):
        sa = results["ours_sanity"]
        out += ["## Plausibility of ours' predictions", "",
                f"Of {sa['predictions']} scored predictions of ours: {sa['reversing']} reverse (a step of more than "
                f"5 cm backwards), {sa['off_drivable']} leave the drivable area (a point outside every lane and "
                "junction polygon).", ""]
    if "lights_dropped" in results:
        dropped = results["lights_dropped"]
        out += ["## Light check", "", "Lights whose phases the observed stop-line crossings contradicted (`predictor.lights`; "
                "passed on to ours as GREEN from then on): " + ("; ".join(f"{case}: {len(d)} (light {', '.join(map(str, d))})"
                                                                      for case, d in dropped.items()) or "none") + ".", ""]
    if results.get("perception"):
        out += perception_markdown(results)
    if results.get("red_light"):
        rl = results["red_light"]
        out += ["## Red-light offence warning", ""]
        if rl.get("player_offence_detected"):
            line = f"- `red_light_offence`: the player crosses the red stop line at t = {_f(rl['player_crosses_red_stop_line_at_s'], '{:.1f}')} s"
            if rl.get("warning_fired"):
                line += (f"; ours' warning fires **{_f(rl['warning_lead_s'], '{:.1f}')} s before** the line "
                         f"({_f(rl.get('warning_distance_m'), '{:.1f}')} m before it)")
            else:
                line += "; **no warning fired** before the crossing"
            line += f". Predictions start at t = {_f(rl.get('predictions_start_s'), '{:.1f}')} s (4 s of history needed)."
            out.append(line)
        elif "player_offence_detected" in rl:
            out.append("- `red_light_offence`: the player's red-light crossing was not detected in the episode.")
        out.append(f"- Normal red-light stops of observed vehicles (all cases): {rl.get('normal_red_stops', 0)}; "
                   f"with a warning in the 6 s before the stop (false warnings): {rl.get('false_warnings', 0)}"
                   + (f" ({100 * rl['false_warning_rate']:.0f} %)." if rl.get("false_warning_rate") is not None else "."))
        out.append(f"- Red-light crossings by any vehicle (all cases): {rl.get('red_offences_all_cases', 0)}, "
                   f"warned beforehand: {rl.get('red_offences_warned', 0)}; warnings in total: {rl.get('warnings_total', 0)}.")
        out.append("")
    if results.get("runtime"):
        rt = results["runtime"]
        out += ["## Runtime (ours, per vehicle per round)", "", *runtime_table(rt), ""]
        if rt["count"] < 3000:
            out.append(f"Only {rt['count']} predictions in this run (the full run needs >= 3000; the paper has 3886).")
        med = rt["stages"].get("total_ms", {}).get("median")
        if med is not None:
            if rt.get("steady"):
                out.append("\"Steady\" leaves out each episode's first prediction, whose cost map also builds the "
                           "map's static layer once (hundreds of ms).")
            interp = rt["stages"].get("interpreter_ms", {}).get("avg")
            out.append(f"Median total {med:.2f} ms per vehicle. The total also holds the policy interpreter "
                       f"(avg {_f(interp)} ms; not a column in the paper). Timings are wall-clock on a shared machine, "
                       "so the avg/max include other processes' load (see the load average in the machine line).")
        out.append(f"Paper machine: {PAPER_RUNTIME['machine']}. This run: {results.get('machine', '?')}, CPU only.")
        out.append("")
    return "\n".join(out)


def write_results(out_dir: str | os.PathLike, results: dict) -> tuple[Path, Path]:
    """Add the goals to `results` and write DIR/results.json and DIR/results.md atomically.

    Returns:
        (results.md path, results.json path).
    """
    out = Path(out_dir)
    results = dict(results)
    results["goals"] = evaluate_goals(results)
    results["paper"] = {"cases": PAPER_CASES, "runtime": PAPER_RUNTIME}
    clean = _clean(results)
    js, md = out / "results.json", out / "results.md"
    atomic_write_text(js, json.dumps(clean, indent=1, sort_keys=False) + "\n")
    atomic_write_text(md, render_markdown(clean) + "\n")
    return md, js


def machine_description(workers: int) -> str:
    """CPU model, cores, Python, worker processes and the load average now (for results.json)."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), cpu)
    except OSError:
        pass
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    return (f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, {workers} worker process(es), "
            f"no GPU; load average {load} at the end")
