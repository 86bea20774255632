"""`trajpred drive`: run a scenario or scenario file (or replay a CommonRoad file) with the observer predicting live;
write tracks.csv, predictions.csv (and every mode in predictions_multi.csv), videos and a rerun recording."""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from experiments.io import atomic_savez, atomic_write_bytes, atomic_write_text
from experiments.perception import add_perception_flag, camera_spec, perception_callback
from predictor.evaluation import EpisodeLog, csv_rows, csv_text, multi_csv_rows, multi_csv_text
from sim.types import FRAME_DT, AgentKind

PEDESTRIAN_SIZE_M = 0.5  # [m] a pedestrian's square footprint in an exported CommonRoad file

DEFAULT_METHODS = ("ours",)


def drive(
    scenario_name: str | None,
    out_dir: str | Path,
    *,
    town_seed: int | None = None,
    seconds: float | None = None,
    seed: int = 0,
    video: bool | None = None,
    rerun: bool = False,
    commonroad: str | Path | None = None,
    follow_id: int | None = None,
    export_commonroad: bool = False,
    export_dt: float = FRAME_DT,
    width: int = 640,
    height: int = 480,
    methods: tuple[str, ...] = DEFAULT_METHODS,
    script: str | Path | None = None,
    camera: str = "chase",
    inset: bool = False,
    score_all: bool | None = None,
    exact_detections: bool = False,
    report=None,
    perception: str = "truth",
    depth_noise: tuple[float, float] = (0.0, 0.0),
) -> dict:
    """Run one episode with the observer predicting live and write its outputs into `out_dir`, each atomically.

    Always writes `tracks.csv` (header `frame,time_s,agent_id,kind,x,y,yaw,speed,accel,steer,lane_id`),
    `episode.npz` (the dataset schema, with labels) and `summary.json` (with the red-light warnings); with
    `methods` also `predictions.csv` (the schema of `trajpred reproduce`, the same code path: `LiveRun`); with
    `video` `observer.mp4` (`camera` view, boxes, IDs, speeds, past observations and predictions drawn) and
    `birdseye.mp4`; with `rerun` `episode.rrd`; with `export_commonroad` `episode.xml` (CommonRoad 2020a).

    Args:
        scenario_name: a registered preset or a scenario TOML file; None means `random_town`.
        out_dir: output folder (created).
        town_seed: town of `random_town`.
        seconds: duration [s] (default: the scenario's, a recording script's length, or the followed
            CommonRoad track's).
        seed: scenario seed (also the seed of the sensor noise).
        video: render headless to mp4; None means on exactly when no scenario is named (the foundation form
            `trajpred drive --town-seed N`).
        rerun: render headless to a rerun recording.
        commonroad: a CommonRoad XML file to replay instead of a scenario (its map built as the world, its
            vehicles kinematic, the observer following `follow_id`, default the longest-recorded vehicle).
        follow_id: the CommonRoad obstacle id the observer follows.
        export_commonroad: also write the episode as CommonRoad XML.
        export_dt: [s] the time step of that file, a multiple of the 0.1 s frame step (0.2 or 0.5 s, as real
            datasets record; every k-th frame is kept).
        width, height: image size [px].
        methods: the predictors run live (names of `predictor.registry`; "ours" is run first); () for none.
        script: a drive script file (timeline or wheel recording) put on the player.
        camera: the view of observer.mp4: "chase" (behind the player) or "observer" (the observer car's camera).
        inset: a bird's-eye inset in observer.mp4.
        score_all: write every predicted vehicle to predictions.csv; None: as `reproduce` (every vehicle in a
            random town, else the player).
        exact_detections: perfect detections instead of the sensor model.
        report: called with each line to show (red-light warnings), or None.
        perception: "truth" (the simulator's states) or "camera" (rendered depth + segmentation, detector,
            tracker: `experiments.perception`; also writes detections.csv and perception.json).
        depth_noise: (sigma [m], relative sigma [-]) per-pixel depth noise of the camera (camera perception only;
            `experiments.perception.camera_spec`); (0, 0): exact depth.

    Returns:
        A summary dict (scenario, frames, agents, reason, files, predictions).
    """
    from experiments.drive_media import DriveMedia
    from experiments.scenario_args import load_script, resolve_scenario, with_script

    methods = _method_list(methods)
    export_every = export_stride(export_dt)
    spec = camera_spec(perception, depth_noise)
    out = Path(out_dir)
    if video is None:
        video = scenario_name is None and commonroad is None
    if commonroad is not None:
        if scenario_name is not None or town_seed is not None or script is not None:
            raise ValueError("--commonroad replays a file; do not also give a scenario, --town-seed or --script")
        from experiments.replay import replay_commonroad

        run = lambda cbs: replay_commonroad(commonroad, seconds, follow_id, cbs)  # noqa: E731
        title = case = Path(commonroad).stem
        town = False
    else:
        from controllers.build import run_episode

        scenario = resolve_scenario(scenario_name, town_seed, seed)
        if script is not None:
            sc = load_script(script)
            scenario = with_script(scenario, sc)
            if seconds is None and sc.recording is not None:
                seconds = sc.recording.duration_s
        run = lambda cbs: run_episode(scenario, seconds, cbs)  # noqa: E731
        title = scenario.name
        town = scenario.name == "random_town"
        case = f"random_town_{scenario.seed}" if town else scenario.name
        seed = scenario.seed
    out.mkdir(parents=True, exist_ok=True)
    log = EpisodeLog(case=case)
    media = DriveMedia(out, title, video, rerun, width, height, camera, inset, log) if video or rerun else None
    camera = perception_callback(perception, spec)
    live = None
    if methods:
        from experiments.live import LiveRun

        live = LiveRun(log, shipped_predictors(methods), exact_detections=exact_detections, seed=seed,
                       score_all=town if score_all is None else score_all, media=media, perception=camera)
        if media is not None:
            media.live = live
    files: list[Path] = []
    try:
        rec = run([live] if live is not None else [c for c in (camera, media) if c is not None])
        if media is not None:
            files += media.close()
    except BaseException:
        if media is not None:
            media.abort()
        raise
    finally:
        if camera is not None:
            camera.close()
    if camera is not None:
        files += camera.write(out)
    predict = None
    if live is not None:
        live.finish()
        files.append(atomic_write_text(out / "predictions.csv", csv_text((), header=True) + csv_rows(log, methods)))
        files.append(atomic_write_text(out / "predictions_multi.csv",  # every mode, beside the top-1 rows
                                       multi_csv_text((), header=True) + multi_csv_rows(log, methods)))
        predict = _prediction_summary(log, methods, live, report)
    return _write_outputs(out, rec, files, export_commonroad, predict, export_every)


def shipped_predictors(methods: tuple[str, ...]) -> list:
    """The predictors called `methods` with the shipped checkpoints (assets/)."""
    from experiments.reproduce import ASSETS
    from predictor.registry import build_predictors

    return build_predictors(methods, ASSETS / "policy_net.pt", ASSETS / "rnn.pt")


def parse_methods(text: str, no_predict: bool = False) -> tuple[str, ...]:
    """The --methods list ("ours" first), or () with --no-predict; ValueError naming an unknown or empty one."""
    if no_predict:
        return ()
    methods = tuple(m.strip() for m in text.split(",") if m.strip())
    if not methods:
        raise ValueError(f"--methods = {text!r}; expected comma-separated method names, e.g. ours,rnn,cv")
    return _method_list(methods)


def _method_list(methods) -> tuple[str, ...]:
    """The methods to run, "ours" first; ValueError naming an unknown one."""
    from predictor.registry import METHODS

    methods = tuple(dict.fromkeys(methods))
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise ValueError(f"--methods: unknown {unknown}; expected names from {list(METHODS)}")
    return tuple(sorted(methods, key=lambda m: m != "ours"))


def _prediction_summary(log: EpisodeLog, methods: tuple[str, ...], live, report) -> dict:
    """The summary's predictions block; each red-light warning episode (first frame per car and stop line)
    is also passed to `report` as a line."""
    warnings = [
        {"frame": w.frame, "time_s": round(w.frame * FRAME_DT, 3), "agent_id": w.agent_id, "stop_id": w.stop_id,
         "distance_m": round(w.distance, 2), "speed_mps": round(w.speed, 2), "method": w.method}
        for w in live.online.warnings
    ] if live.online is not None else []
    last: dict[tuple, int] = {}
    for w in warnings:
        key = (w["agent_id"], w["stop_id"], w["method"])
        if report is not None and last.get(key, -10) < w["frame"] - 1:
            report(f"red-light warning at t = {w['time_s']:.1f} s ({w['method']}): car {w['agent_id']} "
                   f"{w['distance_m']:.1f} m before stop line {w['stop_id']} at {w['speed_mps']:.1f} m/s")
        last[key] = w["frame"]
    total = [t[-1] for t in log.timings]
    return {
        "methods": list(methods),
        "rounds_with_predictions": len({f for _, f, _, _ in log.preds}),
        "ours_total_ms_mean": round(float(np.mean(total)), 3) if total else None,
        "red_light_warnings": warnings,
        "red_light": log.media.get("red_light", {}),
    }


def _meta(res):
    """The `EpisodeMeta` of a run: the replay's, or the scenario's."""
    from sim.recording import EpisodeMeta

    if "meta" in res.info:
        return res.info["meta"]
    sc = res.scenario
    return EpisodeMeta(scenario=sc.name, seed=sc.seed, town_seed=sc.town_seed, map=res.lanemap.name or sc.map)


def _write_outputs(out: Path, res, files: list[Path], export_commonroad: bool, predict: dict | None = None,
                   export_every: int = 1) -> dict:
    from sim.recording import episode_arrays, tracks_csv

    snaps, meta = res.snapshots, _meta(res)
    files.append(atomic_write_text(out / "tracks.csv", tracks_csv(snaps)))
    arrays = episode_arrays(snaps, meta, res.lanemap)
    files.append(atomic_savez(out / "episode.npz", **arrays))
    if export_commonroad:
        files.append(
            atomic_write_bytes(
                out / "episode.xml", episode_commonroad_xml(arrays, res.lanemap, meta.scenario, export_every,
                                                            _map_number(meta), max(int(meta.seed), 0) + 1)
            )
        )
    kinds = {a.agent_id: AgentKind(a.kind).value for s in snaps for a in s.agents}
    summary = {
        "scenario": meta.scenario,
        "seed": meta.seed,
        "town_seed": meta.town_seed,
        "map": meta.map,
        "frames": len(snaps),
        "agents": {str(k): v for k, v in sorted(kinds.items())},
        "reason": res.reason,
        "files": sorted(p.name for p in files) + ["summary.json"],
    }
    summary.update({k: v for k, v in res.info.items() if k == "followed"})
    if predict is not None:
        summary["predictions"] = predict
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2, sort_keys=True) + "\n")
    return summary


def export_stride(dt: float) -> int:
    """Frames per time step of an exported CommonRoad file at `dt` [s]; ValueError names --export-dt."""
    k = round(float(dt) / FRAME_DT) if math.isfinite(float(dt)) else 0
    if k < 1 or abs(k * FRAME_DT - float(dt)) > 1e-9:
        raise ValueError(f"--export-dt {dt!r}: expected a positive multiple of the {FRAME_DT} s frame step "
                         "(e.g. 0.1, 0.2, 0.5)")
    return k


def _map_number(meta) -> int:
    """The benchmark id's map number of an episode: its town (or highway) seed, else 1."""
    n = meta.town_seed if meta.town_seed is not None else meta.seed
    return int(n) if n is not None and int(n) >= 1 else 1


def episode_commonroad_xml(arrays: dict[str, np.ndarray], lanemap, name: str, every: int = 1, map_number: int = 1,
                           config: int = 1) -> bytes:
    """A recorded episode's cars (centre of each car's box) and pedestrians (type "pedestrian") as CommonRoad 2020a
    XML with its lanelet map, every
    `every`-th frame (time step `every` x 0.1 s); benchmark id ZAM_<Name>-<map_number>_<config>_T-1 (the town and
    scenario seeds of an episode, so that the exports of different towns are different recordings)."""
    from sim.car import CarParams
    from sim.commonroad import commonroad_xml, tracks_from_arrays
    from sim.recording import KIND_CODES

    on_step = arrays["frame"] % every == 0
    walker = arrays["kind"] == KIND_CODES[AgentKind.PEDESTRIAN]
    cars, peds = ~walker & on_step, walker & on_step
    half_wb = CarParams().wheelbase / 2  # the box centre is half a wheelbase ahead of the rear axle
    yaw = arrays["yaw"][cars]
    x = arrays["x"][cars] + half_wb * np.cos(yaw)
    y = arrays["y"][cars] + half_wb * np.sin(yaw)
    tracks = tracks_from_arrays(
        arrays["agent_id"][cars], arrays["frame"][cars] // every, x, y, yaw, arrays["speed"][cars], every * FRAME_DT
    )
    tracks += tuple(replace(tr, kind="pedestrian") for tr in tracks_from_arrays(  # walkers: CommonRoad pedestrians
        arrays["agent_id"][peds], arrays["frame"][peds] // every, arrays["x"][peds], arrays["y"][peds],
        arrays["yaw"][peds], arrays["speed"][peds], every * FRAME_DT, PEDESTRIAN_SIZE_M, PEDESTRIAN_SIZE_M))
    safe = "".join(c if c.isalnum() else "" for c in name.title()) or "Episode"
    return commonroad_xml(lanemap, tracks, every * FRAME_DT, f"ZAM_{safe}-{map_number}_{config}_T-1")


def _cmd(args: argparse.Namespace) -> int:
    methods = parse_methods(args.methods, args.no_predict)
    summary = drive(
        args.scenario,
        args.out,
        town_seed=args.town_seed,
        seconds=args.seconds,
        seed=args.seed,
        video=args.video,
        rerun=args.rerun,
        commonroad=args.commonroad,
        follow_id=args.follow,
        export_commonroad=args.export_commonroad,
        export_dt=args.export_dt,
        width=args.width,
        height=args.height,
        methods=methods,
        script=args.script,
        camera=args.camera,
        inset=args.inset,
        score_all=True if args.score_all else None,
        exact_detections=args.exact_detections,
        report=lambda line: print(f"trajpred drive: {line}"),
        perception=args.perception,
        depth_noise=args.depth_noise,
    )
    pred = summary.get("predictions")
    extra = ""
    if pred is not None:
        extra = f"; predicted {', '.join(pred['methods'])} live: {len(pred['red_light_warnings'])} red-light warning frames"
    print(
        f"trajpred drive: {summary['scenario']}: {summary['frames']} frames ({summary['reason']}){extra}; wrote "
        + ", ".join(str(Path(args.out) / f) for f in summary["files"])
    )
    return 0


def _positive(text: str) -> float:
    v = float(text)
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a duration > 0 [s]")
    return v


def register(sub: argparse._SubParsersAction) -> None:
    """Add the `drive` subcommand."""
    p = sub.add_parser("drive", help="run a scenario headless with the predictor live; write tracks.csv, "
                       "predictions.csv, videos and a rerun recording")
    p.add_argument("scenario", nargs="?", default=None,
                   help="preset name or scenario TOML file (default: random_town; see `trajpred scenarios`)")
    p.add_argument("--town-seed", type=int, default=None, help="town of random_town")
    p.add_argument("--seconds", type=_positive, default=None, help="duration [s] (default: the scenario's)")
    p.add_argument("--seed", type=int, default=0, help="scenario seed")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument(
        "--video",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="write observer.mp4 and birdseye.mp4 (default: on when no scenario is named)",
    )
    p.add_argument("--rerun", action="store_true", help="write episode.rrd")
    p.add_argument("--commonroad", default=None, help="replay a CommonRoad XML file instead of a scenario")
    p.add_argument("--follow", type=int, default=None, help="CommonRoad obstacle id the observer follows")
    p.add_argument("--export-commonroad", action="store_true", help="also write episode.xml (CommonRoad 2020a)")
    p.add_argument("--export-dt", type=float, default=FRAME_DT,
                   help="[s] time step of episode.xml: a multiple of the 0.1 s frame step (default 0.1; 0.2 or 0.5 "
                        "as real datasets record)")
    p.add_argument("--width", type=int, default=640, help="image width [px]")
    p.add_argument("--height", type=int, default=480, help="image height [px]")
    p.add_argument("--methods", default=",".join(DEFAULT_METHODS),
                   help="predictors run live, comma-separated (default: ours; e.g. ours,rnn,cv)")
    p.add_argument("--no-predict", action="store_true", help="run no predictor (no predictions.csv)")
    p.add_argument("--script", default=None, help="drive script (timeline or wheel recording TOML) for the player")
    p.add_argument("--camera", choices=("chase", "observer"), default="chase",
                   help="view of observer.mp4: chase (behind the player, default) or observer (the observer car's camera)")
    p.add_argument("--inset", action="store_true", help="bird's-eye inset in observer.mp4")
    p.add_argument("--score-all", action="store_true",
                   help="predictions.csv rows for every predicted vehicle (default: as reproduce; the player, "
                   "every vehicle in a random town)")
    p.add_argument("--exact-detections", action="store_true", help="perfect detections instead of the sensor model")
    add_perception_flag(p)
    p.set_defaults(func=_cmd)
