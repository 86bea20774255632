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
    corrected = results.get("residual_corrected")
    if corrected is not None:
        lines += [("Online along-path residual correction (`predictor.residual`): "
                   + (", ".join(f"`{m}`" for m in corrected) if corrected else "off (`--residual off`)") + "."), ""]
    ft = results.get("finetune")
    if ft is not None:
        lines += [
            f"Rows: `ours` = the simulation-trained policy network as is (sim-to-real); `ours_finetuned` = that "
            f"network fine-tuned on the tracks of the other vehicles (split by vehicle, seed {ft['seed']}, "
            + (f"{ft['test_fraction']:.0%} of each file's vehicles held out for testing" if not ft.get("fold") else
               f"fold 1: the sides swapped, the {1 - ft['test_fraction']:.0%} that fold 0 fine-tunes on held out for testing")
            + f"; {ft['n_windows']} labelled "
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


def pool_folds(results: list[dict]) -> dict:
    """{method: {"count_by_t", "rmse_by_t"}} over the pooled windows of several results dicts of `evaluate_real`
    (e.g. the two folds of `--finetune --finetune-fold 0/1`, which test disjoint vehicles): RMSE at each look-ahead
    from each result's RMSE and count there (sum of squares = RMSE^2 x count). Methods missing in one result are
    left out."""
    if not results:
        raise ValueError("pool_folds: no results given; expected at least one results.json")
    methods = [m for m in results[0]["all"]["methods"] if all(m in r["all"]["methods"] for r in results)]
    out = {}
    for m in methods:
        blocks = [r["all"]["methods"][m] for r in results]
        ts = sorted({t for b in blocks for t in b.get("rmse_by_t", {})}, key=float)
        count = {t: sum(int(b["count_by_t"].get(t, 0)) for b in blocks) for t in ts}
        sq = {t: sum(float(b["rmse_by_t"][t]) ** 2 * int(b["count_by_t"][t]) for b in blocks if t in b["rmse_by_t"])
              for t in ts}
        out[m] = {"count_by_t": count, "rmse_by_t": {t: (sq[t] / count[t]) ** 0.5 for t in ts if count[t]}}
    return out


def pooled_markdown(pooled: dict) -> str:
    """The pooled folds as a markdown table of RMSE at REPORT_LOOKAHEADS_S."""
    keys = [f"{t:.1f}" for t in REPORT_LOOKAHEADS_S]
    lines = ["| method | " + " | ".join(f"RMSE {float(k):g} s [m]" for k in keys) + " |", "|---" * (1 + len(keys)) + "|"]
    for m, s in pooled.items():
        lines.append(f"| {m} | " + " | ".join(f"{s['rmse_by_t'][k]:.2f}" if k in s["rmse_by_t"] else "-" for k in keys)
                     + " |")
    counts = next(iter(pooled.values()))["count_by_t"] if pooled else {}
    return "\n".join(lines + ["", "Windows: " + ", ".join(f"{float(k):g} s: {counts.get(k, 0)}" for k in keys)]) + "\n"


def main(argv: list[str] | None = None) -> int:
    """`python -m experiments.real_report pool OUT_DIR...`: the folds' results.json pooled (`pool_folds`)."""
    import argparse
    import json
    import sys
    from pathlib import Path

    p = argparse.ArgumentParser(prog="python -m experiments.real_report", description="evaluate-real report tools")
    sub = p.add_subparsers(dest="cmd", required=True)
    pl = sub.add_parser("pool", help="pool the results.json of several evaluate-real outputs (folds of --finetune)")
    pl.add_argument("dirs", nargs="+", help="evaluate-real --out folders")
    pl.add_argument("--json", default=None, help="also write the pooled table as JSON here")
    args = p.parse_args(argv)
    try:
        results = []
        for d in args.dirs:
            path = Path(d) / "results.json"
            try:
                results.append(json.loads(path.read_text(encoding="utf-8")))
            except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
                raise ValueError(f"{path}: unreadable ({type(exc).__name__}); expected the results.json of "
                                 "trajpred evaluate-real") from None
            if not isinstance(results[-1], dict) or "methods" not in results[-1].get("all", {}):
                raise ValueError(f"{path}: field 'all.methods' missing; expected the results.json of trajpred evaluate-real")
        pooled = pool_folds(results)
        print(pooled_markdown(pooled), end="")
        if args.json:
            from experiments.io import atomic_write_text

            atomic_write_text(Path(args.json), json.dumps(pooled, indent=2) + "\n")
    except (ValueError, KeyError, TypeError) as exc:
        print(f"python -m experiments.real_report: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
