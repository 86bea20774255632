"""The scenario in the MuJoCo loop with the online predictor live: one case of `trajpred reproduce`, and every
`trajpred drive` (both through `LiveRun`, so a drive's predictions are reproduce's).

At every 0.1 s frame the observer's online predictor predicts every vehicle it sees with every method;
`LiveScoring` records the ground truth, the scored predictions, the stage timings and the red-light
warnings into an `EpisodeLog`, and `PredictionMedia` renders the observer view with the player's projected
predictions (mp4, rerun recording, and JPEGs for the sensor figure).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from experiments import figures as figs
from experiments.media import FrameMedia, annotate, caption, image_boxes
from experiments.perception import camera_scoring, scored_by_agent
from predictor.evaluation import HORIZON, EpisodeLog, pack_modes, record_prediction, red_light_events, trajectory_sanity
from predictor.registry import MAIN_METHODS, EveryNth, build_predictors
from predictor.tracking import SENSOR_NOISE
from sim.types import OBSERVER_ID, PLAYER_ID, LightPhase

STAGES = ("network_ms", "cost_map_ms", "optimization_ms")
_PREDICTORS: dict = {}  # per process: config key -> predictor objects (loaded once)


def scenario_of(case: str, seed: int | None):
    """The scenario of a case name ("random_town_<seed>" is the random town of `seed`, "<preset>_<seed>" of a
    validation scene the preset at `seed`); a bare preset name is that preset at `seed` (its own default without)."""
    from sim import scenario as scn

    if case.startswith("random_town"):
        return scn.get_scenario("random_town", seed)
    if seed is not None and case.endswith(f"_{seed}"):
        return scn.get_scenario(case.removesuffix(f"_{seed}"), seed)
    return scn.get_scenario(case) if seed is None else scn.get_scenario(case, seed)


def case_predictors(cfg, stride: int = 1) -> list:
    """The config's predictors (built once per process); all but "ours" only every `stride` frames."""
    key = cfg.key()
    if key not in _PREDICTORS:
        _PREDICTORS[key] = build_predictors(cfg.methods, cfg.policy_net, cfg.rnn, residual=cfg.residual)
    preds = _PREDICTORS[key]
    return [p if p.name == "ours" or stride == 1 else EveryNth(p, stride) for p in preds]


class LiveScoring:
    """Per-frame callback: ground truth, the online predictor's round, the scored predictions, warnings."""

    def __init__(self, log: EpisodeLog, online, score_all: bool, stride: int, media=None) -> None:
        self.log, self.online, self.score_all, self.stride, self.media = log, online, score_all, stride, media

    def __call__(self, snapshot, world) -> None:
        f, log = snapshot.frame, self.log
        log.lights[f] = tuple(LightPhase(p) for p in snapshot.light_phases)
        for a in snapshot.agents:
            log.tracks.setdefault(a.agent_id, {})[f] = (a.x, a.y, a.yaw, a.speed, a.yaw_rate, a.accel)
        out = self.online.update(snapshot, OBSERVER_ID)
        out = scored_by_agent(self.online, out)  # camera perception: track ids -> the agents they are matched to
        for aid, by_method in out.items():
            log.observed.setdefault(aid, set()).add(f)
            ours = by_method.get("ours")
            if ours is not None and all(k in ours.info for k in STAGES):
                t = [float(ours.info[k]) for k in STAGES] + [float(ours.info.get("interpreter_ms", 0.0))]
                log.timings.append(t + [float(ours.info.get("total_ms", sum(t)))])
            if (self.score_all or aid == PLAYER_ID) and f % self.stride == 0:
                for m, pred in by_method.items():
                    record_prediction(log, m, f, aid, pred)
        log.warnings += [(f, w.agent_id, w.distance) for w in self.online.last_warnings if w.method == "ours"]
        if self.media is not None:
            self.media(snapshot, world, out)


class PredictionMedia(FrameMedia):
    """The media of one case: the annotated observer image with the player's projected predictions to
    `cases/<case>/<case>.mp4` and `.rrd`, and a JPEG of every rendered frame (with the projections) in
    `log.media["frames"]` for the sensor figure."""

    def __init__(self, out_dir: Path, case: str, cfg, log: EpisodeLog) -> None:
        w, h = cfg.image_size
        rel = Path("cases") / case
        super().__init__(Path(out_dir) / rel, None, case, True, True, w, h, stride=cfg.video_stride,
                         files={"observer": f"{case}.mp4", "rrd": f"{case}.rrd"})
        self.app, self.log = f"trajpred-{case}", log
        (Path(out_dir) / rel).mkdir(parents=True, exist_ok=True)
        log.media.update(video=str(rel / f"{case}.mp4"), rrd=str(rel / f"{case}.rrd"), frames={})

    def images(self, snap, world, predictions: dict | None = None) -> dict:
        """The observer image with boxes, the player's past and predictions drawn, and a caption."""
        import cv2

        r, f = self.renderer, snap.frame
        rgb = r.observer(world).rgb
        me = snap.agent(OBSERVER_ID) if any(a.agent_id == OBSERVER_ID for a in snap.agents) else None
        eye = (me.x, me.y) if me is not None else None
        size = (self.width, self.height)
        boxes = image_boxes(snap, lambda p: r.project(world, p), size, exclude=(OBSERVER_ID,), eye=eye)
        img = annotate(rgb, boxes)
        tr = self.log.tracks.get(PLAYER_ID, {})
        past = np.array([tr[k][:2] for k in range(f - HORIZON + 1, f + 1) if k in tr]).reshape(-1, 2)
        uv = {"past": self._uv(world, past)}
        for m, pred in (predictions or {}).get(PLAYER_ID, {}).items():
            if m in MAIN_METHODS:
                uv[m] = self._uv(world, pred.points)
        self.log.media["frames"][f] = (
            cv2.imencode(".jpg", img[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 85])[1].tobytes(),
            uv,
        )
        frame = img.copy()
        for m, pts in uv.items():
            colour = figs.rgb255(figs.PAST_COLOR if m == "past" else figs.method_color(m))
            if len(pts) > 1:
                cv2.polylines(frame, [np.round(pts).astype(np.int32)], False, colour, 2, cv2.LINE_AA)
        return {"observer": caption(frame, f"{self.title}  frame {f}  t = {snap.time_s:.1f} s")}

    def log_extra(self, snap, predictions: dict | None) -> None:
        """Every method's prediction of the player as a rerun line strip."""
        import rerun as rr

        for m, pred in (predictions or {}).get(PLAYER_ID, {}).items():
            self.recorder.rec.log(
                f"predictions/{m}", rr.LineStrips2D([pred.points], colors=figs.rgb255(figs.method_color(m)), radii=0.1)
            )

    def _uv(self, world, xy: np.ndarray) -> np.ndarray:
        if len(xy) == 0:
            return np.zeros((0, 2))
        uv, vis = self.renderer.project(world, np.c_[xy, np.full(len(xy), 0.3)])
        return uv[vis]


class LiveRun:
    """The closed-loop predictor as an episode callback; `trajpred reproduce` and `trajpred drive` both run it.

    On the first frame it builds the observer's `OnlinePredictor` (the world's map and static obstacles,
    the sensor model, `seed`), then every frame `LiveScoring` runs a round and logs it. `finish()` adds the
    red-light events and the sanity counts to the log.

    Args:
        log: the episode log to fill.
        predictors: the predictor objects, "ours" first (its previous round is the moving-obstacle term).
        exact_detections: exact poses and speeds instead of the sensor model.
        seed: seed of the sensor noise.
        score_all: log every predicted vehicle (else only the player).
        stride: log a prediction every this many frames.
        media: a per-frame media callback `media(snapshot, world, predictions)`, or None.
        perception: the camera front end instead of the simulator's states (`experiments.perception`), or None.
    """

    def __init__(self, log: EpisodeLog, predictors: list, *, exact_detections: bool = False, seed: int = 0,
                 score_all: bool = False, stride: int = 1, media=None, perception=None) -> None:
        import torch

        torch.set_num_threads(1)  # batch-1 inference is fastest on one thread (PLATFORM.md); workers run in parallel
        self.log, self.predictors, self.exact, self.seed = log, list(predictors), exact_detections, int(seed)
        self.score_all, self.stride, self.media = score_all, int(stride), media
        self.perception = perception  # a camera front end with bind(world) (experiments.perception), or None
        self.scoring: LiveScoring | None = None
        self.lanemap, self.obstacles = None, ()

    def __call__(self, snapshot, world) -> None:
        if self.scoring is None:  # the first frame builds what needs the world
            from predictor.online import OnlinePredictor

            self.lanemap = world.lanemap
            self.obstacles = tuple(o.footprint() for o in world.spec.obstacles)
            online = OnlinePredictor(world.lanemap, self.predictors, obstacles=self.obstacles,
                                     sensor=None if self.exact else SENSOR_NOISE, seed=self.seed,
                                     perception=None if self.perception is None else self.perception.bind(world))
            self.scoring = LiveScoring(self.log, online, self.score_all, self.stride, self.media)
        self.scoring(snapshot, world)

    @property
    def online(self):
        """The observer's OnlinePredictor (None before the first frame)."""
        return None if self.scoring is None else self.scoring.online

    def finish(self) -> EpisodeLog:
        """The log with the red-light events, trajectory sanity counts and the light check's report added (after
        the run)."""
        if self.lanemap is not None:
            self.log.media["red_light"] = red_light_events(self.log, self.lanemap)
            self.log.media["sanity"] = trajectory_sanity(self.log, self.lanemap)
        check = None if self.online is None else self.online.light_check
        if check is not None:  # lights whose phases the observed traffic contradicted (predictor.lights)
            self.log.media["light_check"] = check.report()
        return self.log


def run_case_episode(case: str, seed: int | None, cfg, out_dir: Path | None, seconds=None) -> EpisodeLog:
    """Run one case (a paper case, or random_town_<seed>) closed loop and return its log.

    Args:
        case: scenario case name; "random_town_<seed>" for a town.
        seed: the town seed (None for the paper cases).
        cfg: what to run (an `experiments.reproduce.ReproduceConfig`).
        out_dir: output folder for the mp4/rrd, or None for no media.
        seconds: episode length [s], or None for the scenario's own.
    """
    from controllers.build import run_episode

    t0 = time.perf_counter()
    scenario = scenario_of(case, seed)
    log = EpisodeLog(case=case)
    town = case.startswith("random_town")
    stride = cfg.town_stride if town else 1
    media = PredictionMedia(out_dir, case, cfg, log) if out_dir is not None else None
    live = LiveRun(log, case_predictors(cfg, stride), exact_detections=cfg.exact_detections, seed=seed or 0,
                   score_all=town, stride=stride, media=media)
    camera = camera_scoring(cfg, log, live, town, stride)  # the camera-fed rows beside (perception camera)
    try:
        run_episode(scenario, seconds=seconds, callbacks=(live,) + ((camera,) if camera is not None else ()))
    finally:
        if media is not None:
            media.close()
        if camera is not None:
            camera.close()
    live.finish()
    if out_dir is not None and live.lanemap is not None:
        from sim.types import BoundaryType

        log.media["map_lines"] = live.lanemap.boundary_polylines(BoundaryType.SOLID) + live.lanemap.boundary_polylines(
            BoundaryType.BROKEN
        )
        log.media["obstacles"] = live.obstacles
    pack_modes(log)  # the modes as a few arrays in log.media (what the episode cache stores)
    log.elapsed_s = time.perf_counter() - t0
    return log
