"""results.md of `trajpred evaluate-real`: per-file and pooled tables of every method's metrics."""

from __future__ import annotations

from predictor.evaluation import MISS_THRESHOLD_M
from sim.types import Policy

REPORT_LOOKAHEADS_S = (0.5, 1.0, 2.0, 3.0, 4.0)


def real_markdown(results: dict) -> str:
    """The markdown report of a results dict of `experiments.real.evaluate_real`."""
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
        rf = ft.get("rnn_finetune")
        if rf:
            lines += [f"`rnn_finetuned` = the RNN baseline fine-tuned the same way on {rf['n_windows']} windows of the "
                      f"fine-tune vehicles (recorded future rows only, {rf['epochs']} epochs at lr {rf['lr']:g}; ADE on "
                      f"them {rf['ade_before']:.2f} -> {rf['ade_after']:.2f} m).", ""]
        cal = ft.get("calibration")
        if cal:
            lines += [f"`ours_calibrated` = ours (the simulation-trained network) with its cost weights and driver model "
                      f"refitted on {cal['problems']} prediction problems of the fine-tune vehicles (the coordinate search "
                      f"of `trajpred fit-weights`, {cal['passes']} pass(es); mean squared error at 1-4 s on them "
                      f"{cal['objective_start_m2']:.3f} -> {cal['objective_fitted_m2']:.3f} m^2; `{cal['file']}`).", ""]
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
