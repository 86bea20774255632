"""`trajpred bench sim|predictor`: the benchmarks, printed as one JSON object."""

from __future__ import annotations

import argparse
import json
import os
import platform
from pathlib import Path

SHIPPED_POLICY_NET = Path(__file__).resolve().parent.parent / "assets" / "policy_net.pt"


def run_bench(target: str) -> dict:
    """Run benchmark `target` ("sim" or "predictor") and return its measurements plus the machine."""
    if target == "sim":
        from controllers.bench import bench_sim

        result = bench_sim()
    elif target == "predictor":
        from predictor.bench import bench_predictor
        from predictor.network import load_policy_net

        net = load_policy_net(SHIPPED_POLICY_NET) if SHIPPED_POLICY_NET.exists() else None
        result = bench_predictor(policy_net=net)
        result["policy_net"] = str(SHIPPED_POLICY_NET) if net is not None else "untrained (no shipped checkpoint)"
    else:
        raise ValueError(f"bench target = {target!r}; expected 'sim' or 'predictor'")
    result["machine"] = f"{platform.machine()} {platform.processor() or ''} {platform.python_version()}".strip()
    if hasattr(os, "getloadavg"):  # other processes on the machine inflate the wall-clock keys (cpu_* less so)
        result["load_average_1min"] = round(os.getloadavg()[0], 2)
    result["cpu_count"] = os.cpu_count()
    return result


def _cmd(args: argparse.Namespace) -> int:
    result = run_bench(args.target)
    if args.json:
        print(json.dumps(result, sort_keys=True))
    else:
        for k, v in sorted(result.items()):
            print(f"{k:28s} {v}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add the `bench` subcommand."""
    p = sub.add_parser("bench", help="benchmarks: sim (physics, rendering, town build) or predictor")
    p.add_argument("target", choices=["sim", "predictor"])
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd)
