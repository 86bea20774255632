"""`trajpred reproduce`: the paper's Sec. VII experiments end to end, closed loop with the predictor live.

Every case runs its scenario in the MuJoCo loop; at every 0.1 s frame the observer's online predictor
predicts every vehicle it sees with every method (ours, the baselines and the ablations), using the
previous round's predictions for the moving-obstacle term. The paper cases score the player (id 0), the
random towns every observed vehicle. Town seeds start at EVAL_SEED0 = 100000; training collections use
seeds from 0 upward, so no evaluation town was ever seen in training or weight tuning.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from experiments import figures as figs
from experiments.case_figures import case_figures
from experiments.episode_cache import cache_path, cached_or_run
from experiments.live import STAGES, run_case_episode
from experiments.perception import (
    add_perception_flag,
    camera_method_names,
    camera_spec,
    check_perception,
    perception_results,
)
from experiments.pool import add_backend_args, check_backend, run_jobs
from experiments.report import machine_description, write_results
from predictor import metrics
from predictor.evaluation import (
    CSV_HEADER,
    MULTI_CSV_HEADER,
    EpisodeLog,
    csv_rows,
    event_frame,
    multi_csv_rows,
    red_light_summary,
    summarize,
    summarize_logs_modes,
)
from predictor.registry import ABLATION_METHODS, MAIN_METHODS
from sim.types import FRAME_DT, PLAYER_ID

PAPER_CASES = (
    "curved_road",
    "intersection_construction",
    "red_light_construction",
    "pedestrian_crossing",
    "red_light_offence",
)
EXTRA_CASES = ("lane_change",)
# Validation scenes of the paper cases' kinds on training towns (`sim.scenario`, seeds below EVAL_SEED0): a tuning run's
# stand-in for the cases, `reproduce --validation N`; never an evaluation scene.
VALIDATION_CASES = ("give_way_town", "red_light_town", "crosswalk_town", "curvy_road", "overtake_road")
TITLES = {
    "curved_road": "Curved road",
    "intersection_construction": "Intersection with road construction",
    "red_light_construction": "Red light with road construction",
    "pedestrian_crossing": "Heading towards a pedestrian",
    "red_light_offence": "Red light offence",
    "lane_change": "Lane change (multi-lane road)",
    "random_towns": "Held-out random towns",
    "give_way_town": "Validation: left turn giving way to an oncoming car (training towns)",
    "red_light_town": "Validation: red light, stop or run (training towns)",
    "crosswalk_town": "Validation: a pedestrian on the crosswalk ahead (training towns)",
    "curvy_road": "Validation: a drawn road of strong curves",
    "overtake_road": "Validation: passing a slow car on a drawn multi-lane road",
}
EVAL_SEED0 = 100_000  # first held-out town seed; training uses seeds below it
ASSETS = Path(__file__).resolve().parents[1] / "assets"


@dataclass(frozen=True)
class ReproduceConfig:
    """What `reproduce` runs.

    Attributes:
        quick: the reduced run (fewer cases, towns and ablations, smaller video).
        n_towns: number of random towns (seeds town_seed0 ..).
        town_seed0: first town seed: EVAL_SEED0 for the held-out evaluation; a seed below it selects
            training towns, for tuning cost weights (the report then labels the set as training towns).
        town_seconds: episode length of a random town [s].
        town_stride: score a town prediction every this many frames (the predictor still runs every frame).
        methods: the predictors run and scored.
        cases: the named scenario cases run.
        video_stride: render every this many frames for the mp4/rrd.
        image_size: (width, height) [px] of the observer images.
        policy_net: policy network checkpoint, or None to use the predictor's default.
        rnn: RNN baseline checkpoint, or None to use the predictor's default.
        perception: "truth" (the rows as before) or "camera": a second online predictor fed by the
            observer's camera (depth + segmentation, detector, tracker; `experiments.perception`) runs beside
            in the same episode, its rows named `<method>@camera` (CAMERA_METHODS), its perception scores in
            results.json.
        validation_seeds: seeds of each VALIDATION_CASES scene (a tuning run: training town seeds only, with training
            towns or none, the paper cases left out); each is scored like a paper case (the player, every frame).
        depth_noise: (sigma [m], relative sigma [-]) of the camera's depth per pixel, sigma = sigma_m + rel x depth
            (`sim.sensors.CameraSpec`; camera perception only); (0, 0): exact depth.
        exact_detections: the observer sees exact poses and speeds (the paper's set-up) instead of the
            default sensor model (predictor.tracking.SENSOR_NOISE through the Kalman filter).
        residual: ours and its ablations with the online along-path residual correction (`predictor.residual`,
            as `evaluate-real` runs them); off by default: the observer's online predictor is the plain one.
    """

    quick: bool = False
    n_towns: int = 50
    town_seed0: int = EVAL_SEED0
    town_seconds: float = 30.0  # [s]
    town_stride: int = 10  # [frames]
    methods: tuple[str, ...] = MAIN_METHODS + ABLATION_METHODS
    cases: tuple[str, ...] = PAPER_CASES + EXTRA_CASES
    video_stride: int = 1  # [frames]
    image_size: tuple[int, int] = (640, 480)  # [px]
    policy_net: str | None = str(ASSETS / "policy_net.pt")
    rnn: str | None = str(ASSETS / "rnn.pt")
    exact_detections: bool = False
    perception: str = "truth"
    residual: bool = False
    depth_noise: tuple[float, float] = (0.0, 0.0)  # ([m], [-]) the camera's per-pixel depth noise (camera perception)
    validation_seeds: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        check_perception(self.perception, "ReproduceConfig.perception")
        camera_spec(self.perception, self.depth_noise, "ReproduceConfig.depth_noise")
        if self.n_towns < 0:
            raise ValueError(f"ReproduceConfig.n_towns = {self.n_towns!r}; expected >= 0")
        if self.town_seed0 < 0 or (self.town_seed0 < EVAL_SEED0 < self.town_seed0 + self.n_towns):
            raise ValueError(f"ReproduceConfig.town_seed0 = {self.town_seed0!r}; expected >= 0 and the towns either all "
                             f"below {EVAL_SEED0} (training) or all from it (held out)")
        if not self.town_seconds > 0:
            raise ValueError(f"ReproduceConfig.town_seconds = {self.town_seconds!r}; expected > 0 [s]")
        for name in ("town_stride", "video_stride"):
            if getattr(self, name) < 1:
                raise ValueError(f"ReproduceConfig.{name} = {getattr(self, name)!r}; expected >= 1 [frames]")
        if not self.methods or self.methods[0] != "ours":
            raise ValueError(f"ReproduceConfig.methods = {self.methods!r}; expected 'ours' first")
        if self.validation_seeds:
            bad = [s for s in self.validation_seeds if not (isinstance(s, int) and 0 <= s < EVAL_SEED0)]
            if bad or (self.n_towns and self.town_seed0 >= EVAL_SEED0) or self.cases:
                raise ValueError(f"ReproduceConfig.validation_seeds = {self.validation_seeds!r}; expected training seeds "
                                 f"in [0, {EVAL_SEED0}), with training towns only (town_seed0 < {EVAL_SEED0} or no towns) "
                                 "and no paper cases: a validation run is a tuning run")
        unknown = sorted(set(self.cases) - set(PAPER_CASES + EXTRA_CASES))
        if unknown:
            raise ValueError(f"ReproduceConfig.cases: unknown {unknown}; expected some of {PAPER_CASES + EXTRA_CASES}")

    @property
    def scored_methods(self) -> tuple[str, ...]:
        """The methods, and with camera perception the camera rows."""
        return self.methods + (camera_method_names(self.methods) if self.perception == "camera" else ())

    @classmethod
    def make(cls, quick: bool = False, seeds: int | None = None, validation: int = 0, validation_seed0: int = 6000,
             **kw) -> ReproduceConfig:
        """The full or quick preset, with `seeds` held-out towns when given; `validation` > 0: a tuning run of that many
        seeds (from `validation_seed0`) of each validation scene in place of the paper cases."""
        if quick:
            base = {
                "quick": True,
                "n_towns": 2,
                "town_seconds": 12.0,
                "methods": MAIN_METHODS + ("ours_no_policy", "ours_no_opt"),
                "cases": ("curved_road", "red_light_offence"),
                "video_stride": 3,
                "image_size": (320, 240),
            }
        else:
            base = {}
        if seeds is not None:
            base["n_towns"] = seeds
        if validation:
            base.update(cases=(), validation_seeds=tuple(range(validation_seed0, validation_seed0 + validation)))
        base.update(kw)
        return cls(**base)

    def key(self) -> str:
        """A short hash of the config, the checkpoints and the closed loop's source code.

        Cached episodes of another config, checkpoint or code version are not reused.
        """
        h = hashlib.sha1(json.dumps(asdict(self), sort_keys=True).encode())
        root = Path(__file__).resolve().parents[1]
        files = [Path(p) for p in (self.policy_net, self.rnn) if p is not None and Path(p).exists()]
        files += [f for f in (ASSETS / "ours_params.json",) if f.exists()]
        files += sorted(f for pkg in ("sim", "predictor", "controllers") for f in (root / pkg).rglob("*.py"))
        files += sorted((root / "sim" / "scenarios").rglob("*.toml"))
        for f in files:
            h.update(f.read_bytes())
        return h.hexdigest()[:12]


# What marks each case's event (the paper's ~4 s region of interest is centred on it).
EVENT_KIND = {
    "curved_road": "turn",
    "intersection_construction": "turn",
    "lane_change": "turn",
    "red_light_construction": "brake",
    "pedestrian_crossing": "brake",
    "red_light_offence": "crossing",  # the red stop-line crossing (set from the red-light events)
}


# ------------------------------------------------------------------------------------------ the run
def _run_job(job: tuple) -> EpisodeLog:
    """One episode, or its validated cached log from an earlier interrupted run of the same config."""
    case, seed, media, cfg, out_dir, key = job
    seconds = cfg.town_seconds if case.startswith("random_town") else None
    return cached_or_run(cache_path(out_dir, key, case), key, case,
                         lambda: run_case_episode(case, seed, cfg, out_dir if media else None, seconds=seconds))


def _write_csv(path: Path, logs: list[EpisodeLog], methods: tuple[str, ...], multi: bool = False) -> int:
    """Stream every log's rows into predictions.csv (`multi`: every mode of the main methods, predictions_multi.csv)
    under a temporary name, then rename; returns the row count."""
    tmp = path.with_name(f".{path.name}.tmp")
    n = 0
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(",".join(MULTI_CSV_HEADER if multi else CSV_HEADER) + "\n")
        for lg in logs:
            rows = multi_csv_rows(lg, MAIN_METHODS) if multi else csv_rows(lg, methods)
            n += rows.count("\n")
            f.write(rows)
    tmp.replace(path)
    return n


def reproduce(
    out_dir: str | Path,
    quick: bool = False,
    seeds: int | None = None,
    workers: int = 1,
    config: ReproduceConfig | None = None,
    progress: bool = True,
    backend: str = "local",
    address: str | None = None,
) -> dict:
    """Run the paper's experiments and write predictions.csv, figures, media, results.md and results.json.

    Args:
        out_dir: output folder (created; per-episode results are cached in out_dir/cache, so an
            interrupted run resumes where it stopped).
        quick: the reduced run.
        seeds: number of held-out random towns (default 50, quick 2).
        workers: parallel episode processes.
        config: a full config, overriding `quick` and `seeds`.
        progress: show a tqdm progress bar.
        backend, address: where the episodes run (`experiments.pool`: local processes or Ray); same results.

    Returns:
        The results dict (as in results.json) with "files" naming what was written.
    """
    if isinstance(workers, bool) or int(workers) != workers or workers < 1:
        raise ValueError(f"reproduce: workers = {workers!r}; expected an integer >= 1")
    check_backend(backend, address)
    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cfg = config or ReproduceConfig.make(quick=quick, seeds=seeds)
    town_seeds = list(range(cfg.town_seed0, cfg.town_seed0 + cfg.n_towns))
    held_out = cfg.town_seed0 >= EVAL_SEED0 and not cfg.validation_seeds
    town_note = (f"{len(town_seeds)} held-out towns, seeds >= {EVAL_SEED0} (training collections use seeds from 0 upward)"
                 if held_out else f"{len(town_seeds)} TRAINING towns (seeds < {EVAL_SEED0}): a tuning run, not an evaluation")
    key = cfg.key()  # once per run: code edited mid-run does not split the cache
    jobs = [(c, None, True, cfg, out, key) for c in cfg.cases]
    jobs += [(f"random_town_{s}", s, i == 0, cfg, out, key) for i, s in enumerate(town_seeds)]
    jobs += [(f"{v}_{s}", s, False, cfg, out, key) for v in VALIDATION_CASES for s in cfg.validation_seeds]
    logs = run_jobs(jobs, _run_job, workers, progress, desc="reproduce", unit="episode", backend=backend,
                    address=address)
    ordered = [logs[j[0]] for j in jobs]

    cases: dict = {}
    columns: list[dict] = []
    for name in cfg.cases:
        lg = logs[name]
        scored = np.array(sorted({f for m, f, aid, _ in lg.preds if m == "ours" and aid == PLAYER_ID}))
        kind = EVENT_KIND.get(name, "turn")
        ev = event_frame(lg.tracks.get(PLAYER_ID, {}), scored, "brake" if kind == "brake" else "turn")
        offence = [o for o in lg.media.get("red_light", {}).get("offences", []) if o["agent_id"] == PLAYER_ID]
        if kind == "crossing" and offence:
            ev = offence[0]["frame"]
        summ = summarize([lg], cfg.scored_methods, ev)
        columns.append({})
        files = case_figures(out, name, TITLES[name], [lg], summ, ev, columns[-1])
        cases[name] = {
            "title": TITLES[name],
            "kind": "paper" if name in PAPER_CASES else "extra",
            "n_episodes": 1,
            "event_time_s": ev * FRAME_DT if ev is not None else None,
            "files": files,
            **{k: v for k, v in summ.items() if k != "inst_series"},
        }
    fig5 = None
    if columns:
        figs.save_png(figs.fig5_grid(columns), out / "fig5.png")
        fig5 = "fig5.png"
    if town_seeds:
        tl = [logs[f"random_town_{s}"] for s in town_seeds]
        summ = summarize(tl, cfg.scored_methods)
        files = case_figures(out, "random_towns", TITLES["random_towns"], tl, summ, None)
        cases["random_towns"] = {
            "title": TITLES["random_towns"] if held_out else "Training towns (tuning only, not held out)",
            "kind": "towns",
            "n_episodes": len(tl),
            "seeds": [town_seeds[0], town_seeds[-1]],
            "files": files,
            "held_out": held_out,
            "note": f"{town_note}; seeds {town_seeds[0]}..{town_seeds[-1]}; "
            f"every observed vehicle, scored every {cfg.town_stride * FRAME_DT:.1f} s.",
            **{k: v for k, v in summ.items() if k != "inst_series"},
        }
    for name in VALIDATION_CASES if cfg.validation_seeds else ():
        vl = [logs[f"{name}_{s}"] for s in cfg.validation_seeds]
        summ = summarize(vl, cfg.scored_methods)
        cases[name] = {
            "title": TITLES[name],
            "kind": "validation",
            "n_episodes": len(vl),
            "seeds": [cfg.validation_seeds[0], cfg.validation_seeds[-1]],
            "files": case_figures(out, name, TITLES[name], vl, summ, None),
            "note": f"validation scenes on training towns (tuning only); seeds {cfg.validation_seeds[0]}.."
            f"{cfg.validation_seeds[-1]}; the player, scored every frame.",
            **{k: v for k, v in summ.items() if k != "inst_series"},
        }
    runtime = metrics.runtime_summary([lg.timings for lg in ordered], STAGES + ("interpreter_ms", "total_ms"))
    n_rows = _write_csv(out / "predictions.csv", ordered, cfg.scored_methods)
    n_multi = _write_csv(out / "predictions_multi.csv", ordered, cfg.methods, multi=True)
    results = {
        "schema_version": 1,
        "command": f"trajpred reproduce --out {out_dir}{' --quick' if cfg.quick else ''} --seeds {cfg.n_towns}"
        + (f" --town-seed0 {cfg.town_seed0}" if not held_out else "") + f" --workers {workers}"
        + (" --exact-detections" if cfg.exact_detections else "")
        + (f" --perception {cfg.perception}" if cfg.perception != "truth" else "")
        + (f" --depth-noise {cfg.depth_noise[0]:g},{cfg.depth_noise[1]:g}" if any(cfg.depth_noise) else "")
        + (f" --validation {len(cfg.validation_seeds)} --validation-seed0 {cfg.validation_seeds[0]}"
           if cfg.validation_seeds else ""),
        "detections": "exact (simulator poses and speeds)" if cfg.exact_detections else
        "sensor model: position sigma 0.2 m, heading sigma 3 deg, 2 % missed, no speed measured; Kalman filter",
        **perception_results(cfg, logs, town_seeds),
        "machine": machine_description(workers),
        "quick": cfg.quick,
        "config": asdict(cfg),
        "checkpoints": {"policy_net": cfg.policy_net, "rnn": cfg.rnn},
        "eval_seeds": town_seeds,
        "eval_seeds_note": town_note,
        "cases": cases,
        "fig5": fig5,
        "runtime": runtime,
        "ours_sanity": {k: sum(lg.media.get("sanity", {}).get(k, 0) for lg in ordered)
                        for k in ("predictions", "reversing", "off_drivable")},
        "red_light": red_light_summary(ordered),
        "lights_dropped": {lg.case: lg.media["light_check"]["dropped"] for lg in ordered
                           if (lg.media.get("light_check") or {}).get("dropped")},
        "predictions_csv_rows": n_rows,
        "predictions_multi_csv_rows": n_multi,
        "multimodal_pooled": summarize_logs_modes(ordered, cfg.methods),
        "episode_seconds": {lg.case: lg.elapsed_s for lg in ordered},
        "elapsed_s": time.perf_counter() - t0,
    }
    md, js = write_results(out, results)
    results["files"] = {"results_md": str(md), "results_json": str(js), "predictions_csv": str(out / "predictions.csv"),
                        "predictions_multi_csv": str(out / "predictions_multi.csv")}
    return results


# -------------------------------------------------------------------------------------------- the CLI
def _parse_args(args: argparse.Namespace) -> int:
    kw = {k: v for k, v in (("policy_net", args.policy_net), ("rnn", args.rnn)) if v is not None}
    if args.town_seed0 is not None:
        kw["town_seed0"] = args.town_seed0
    if args.exact_detections:
        kw["exact_detections"] = True
    if args.residual == "on":
        kw["residual"] = True
    if args.perception != "truth":
        kw["perception"] = args.perception
    if any(args.depth_noise):
        camera_spec(args.perception, args.depth_noise)  # a flag error names the flag
        kw["depth_noise"] = tuple(args.depth_noise)
    if args.validation and args.seeds != 0 and (args.town_seed0 is None or args.town_seed0 >= EVAL_SEED0):
        raise ValueError(f"--validation = {args.validation}: a tuning run on training seeds; expected --town-seed0 below "
                         f"{EVAL_SEED0} for its towns, or --seeds 0 (the held-out towns are evaluation scenes)")
    if args.validation:
        kw.update(validation=args.validation, validation_seed0=args.validation_seed0)
    cfg = ReproduceConfig.make(quick=args.quick, seeds=args.seeds, **kw)
    res = reproduce(args.out, workers=args.workers, config=cfg, backend=args.backend, address=args.address)
    print(f"trajpred reproduce: wrote {res['files']['results_md']}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add the `reproduce` subcommand."""
    p = sub.add_parser("reproduce", help="the paper's experiments end to end: tables, figures, videos, runtime")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--quick", action="store_true", help="reduced run (about 3 minutes)")
    p.add_argument("--seeds", type=int, default=None, help="number of random towns (default 50 held-out; quick 2; 0: none)")
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                   help="parallel episode processes (default: min(2, cores)); results do not depend on it")
    p.add_argument("--policy-net", default=None, help="policy network checkpoint (default assets/policy_net.pt)")
    p.add_argument("--rnn", default=None, help="RNN baseline checkpoint (default assets/rnn.pt)")
    add_perception_flag(p)
    p.add_argument("--exact-detections", action="store_true",
                   help="perfect detections (the paper's set-up) instead of the default sensor model")
    p.add_argument("--residual", default="off", choices=("on", "off"),
                   help="on: ours and its ablations correct their along-path error online (`predictor.residual`, as in "
                        "evaluate-real); off (default): the plain two-level predictor")
    p.add_argument("--town-seed0", type=int, default=None,
                   help=f"first town seed (default {EVAL_SEED0}, held out); below it: training towns, for tuning")
    p.add_argument("--validation", type=int, default=0,
                   help=f"tuning run: this many seeds of each validation scene ({', '.join(VALIDATION_CASES)}; training "
                        "towns) in place of the paper cases; with --town-seed0 below the evaluation seeds, or --seeds 0")
    p.add_argument("--validation-seed0", type=int, default=6000, help="first seed of the validation scenes (default 6000)")
    add_backend_args(p)
    p.set_defaults(func=_parse_args)
