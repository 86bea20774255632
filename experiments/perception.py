"""Camera perception in the experiments: `--perception truth|camera`, detections.csv, scoring against truth.

`DrivePerception` is the `trajpred drive --perception camera` callback: each frame the observer's camera
renders RGB, depth and segmentation, the detector and the multi-object tracker run
(`predictor.mot.CameraPerception`), and the tracker's output goes to `detections.csv` (header
DETECTIONS_HEADER, world frame, a car's rear-axle centre like tracks.csv; kind `car` or `pedestrian`)
and its scores against the ground truth to `perception.json`. `CameraScoring` is the reproduce callback:
a second online predictor fed by the camera runs beside the default one in the same episode, and its
predictions enter the log as `<method>@camera` rows, keyed by the true agent a track is matched to.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from experiments.io import atomic_write_text
from predictor.perception_eval import PerceptionScore, match, paired_rmse, silhouette_area, visible_fraction
from sim.sensors import CLASS_NAMES, PEDESTRIAN, CameraSpec
from sim.types import OBSERVER_ID, PLAYER_ID, AgentKind

PERCEPTIONS = ("truth", "camera")
DETECTIONS_HEADER = "frame,time_s,track_id,kind,x,y,yaw,length,width,speed"
CAMERA_SUFFIX = "@camera"
NOISY_DEPTH_SMOOTH = 7  # [px] the detector's depth averaging window for a camera with depth noise
CAMERA_METHODS = ("ours",)  # the methods the camera-fed predictor runs in reproduce


def add_perception_flag(parser) -> None:
    """Add `--perception truth|camera` and the camera's `--depth-noise SIGMA_M,REL` to a subcommand's parser."""
    parser.add_argument("--perception", choices=PERCEPTIONS, default="truth",
                        help="what the observer's predictor perceives: the simulator's states through the sensor "
                        "model (truth, default) or its camera: depth + segmentation, detector, tracker (camera)")
    parser.add_argument("--depth-noise", type=parse_depth_noise, default=(0.0, 0.0), metavar="SIGMA_M,REL",
                        help="with --perception camera: per-pixel depth noise of the camera, sigma = SIGMA_M + REL x "
                        "depth (e.g. 0.05,0.01: 5 cm plus 1 %% of the range; default 0,0: exact depth)")


def parse_depth_noise(text: str) -> tuple[float, float]:
    """`--depth-noise` SIGMA_M,REL -> (sigma [m], relative sigma [-]), each in [0, 10]."""
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != 2 or not all(math.isfinite(v) and 0 <= v <= 10 for v in vals):
        raise argparse.ArgumentTypeError(f"{text!r}: expected SIGMA_M,REL, two numbers in [0, 10] (e.g. 0.05,0.01)")
    return vals


def camera_spec(perception: str, depth_noise: tuple[float, float], where: str = "--depth-noise") -> CameraSpec | None:
    """The observer camera's spec for (sigma [m], relative sigma) depth noise; None for exact depth (the default
    camera). ValueError naming `where` for noise without camera perception or for values CameraSpec rejects."""
    a, b = (float(v) for v in depth_noise)
    if a == 0 and b == 0:
        return None
    if perception != "camera":
        raise ValueError(f"{where} = {a:g},{b:g} with perception {perception!r}; expected it only with camera perception "
                         "(--perception camera), whose depth it perturbs")
    try:
        return CameraSpec(depth_sigma_m=a, depth_sigma_rel=b)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None


def perception_callback(perception: str, spec: CameraSpec | None = None) -> DrivePerception | None:
    """The drive callback of `--perception` (None for truth); ValueError naming an unknown value."""
    check_perception(perception)
    return DrivePerception(spec) if perception == "camera" else None


def build_perception(world, spec: CameraSpec | None = None):
    """The camera front end of `world`'s observer: sensor (one GL context), detector (averaging the depth
    in the masks where the spec has depth noise), tracker."""
    from predictor.detector import DetectorParams
    from predictor.mot import CameraPerception
    from sim.sensors import SensorCamera

    noisy = spec is not None and (spec.depth_sigma_m > 0 or spec.depth_sigma_rel > 0)
    return CameraPerception(SensorCamera(world, spec), world, DetectorParams(depth_smooth=NOISY_DEPTH_SMOOTH if noisy else 0))


def truth_in_view(perception, snapshot) -> list[tuple]:
    """(agent_id, x, y, yaw, visible fraction) of every true car but the observer at the camera's last frame.

    A car's visible fraction is its segmentation pixels over its unoccluded silhouette (0 for a car partly
    behind the camera: it never counts for the recall, but a detection of it is not a false one).
    """
    frame, sensor = perception.last_frame, perception.sensor
    labels, counts = np.unique(frame.instance[frame.instance >= 0], return_counts=True)
    pixels = dict(zip(labels.tolist(), counts.tolist()))
    truth = []
    for a in snapshot.agents:
        if a.kind == AgentKind.PEDESTRIAN or a.agent_id == OBSERVER_ID:
            continue
        area = silhouette_area(a.x, a.y, a.yaw, frame.focal, frame.cam_pos, frame.cam_rot)
        truth.append((a.agent_id, a.x, a.y, a.yaw, visible_fraction(pixels.get(sensor.label_of(a.agent_id), 0), area)))
    return truth


def score_frame(score: PerceptionScore, perception, snapshot, detections: bool = False) -> dict[int, int]:
    """Score the perception's last tracks (or its raw detections, best hypothesis) of cars against the truth.

    Returns:
        {track id: agent id} of the matched tracks.
    """
    if detections:
        est = [(-1, d.best.x, d.best.y, d.best.yaw) for d in perception.last_detections if d.kind != PEDESTRIAN]
    else:
        est = [(t.track_id, t.x, t.y, t.yaw) for t in perception.last_tracks if t.kind != PEDESTRIAN]
    pairs = score.add_frame(truth_in_view(perception, snapshot), est, tuple(perception.last_frame.cam_pos[:2]))
    return {eid: aid for aid, eid in pairs}


def track_ids_to_agents(perception, snapshot, gate: float = 2.0) -> dict[int, int]:
    """{track id: agent id} of this frame's tracks matched one to one to the true agents (scoring only)."""
    agents = [a for a in snapshot.agents if a.agent_id != OBSERVER_ID]
    tracks = perception.last_tracks
    pairs = match(np.array([[a.x, a.y] for a in agents]), np.array([[t.x, t.y] for t in tracks]), gate)
    return {tracks[j].track_id: agents[i].agent_id for i, j, _ in pairs}


class DrivePerception:
    """`drive --perception camera`: camera, detector and tracker every frame; detections.csv and scores.

    Either a callback of its own (`drive --no-predict`) or the online predictor's perception
    (`bind(world)` builds it on the first frame; the predictor then calls `observe`).
    """

    def __init__(self, spec: CameraSpec | None = None) -> None:
        self.spec, self.perception = spec, None
        self.agent_of: dict[int, int] = {}
        self.rows: list[str] = []
        self.tracker_score, self.detector_score = PerceptionScore(), PerceptionScore()

    def bind(self, world) -> DrivePerception:
        """Build the camera front end of `world` (once) and return self."""
        if self.perception is None:
            self.perception = build_perception(world, self.spec)
        return self

    def __call__(self, snapshot, world) -> None:
        self.bind(world).observe(snapshot, OBSERVER_ID)

    def observe(self, snapshot, observer_id: int) -> list:
        """One frame: the tracker's confirmed tracks, recorded for detections.csv and scored; `agent_of` maps
        this frame's track ids to the true agents they are matched to (for scoring only)."""
        tracks = self.perception.observe(snapshot, observer_id)
        self.agent_of = track_ids_to_agents(self.perception, snapshot)
        f, t = snapshot.frame, snapshot.time_s
        for s in tracks:
            self.rows.append(f"{f},{t:.1f},{s.track_id},{CLASS_NAMES[s.kind]},{s.x:.3f},{s.y:.3f},{s.yaw:.4f},"
                             f"{s.length:.2f},{s.width:.2f},{s.speed:.3f}")
        score_frame(self.tracker_score, self.perception, snapshot)
        score_frame(self.detector_score, self.perception, snapshot, detections=True)
        return tracks

    @property
    def sensor(self):
        return None if self.perception is None else self.perception.sensor

    def close(self) -> None:
        if self.perception is not None:
            self.perception.sensor.close()

    def summary(self) -> dict:
        """The scores of the tracker's output and of the raw detections (best hypothesis)."""
        return {"tracker": self.tracker_score.summary(), "detector": self.detector_score.summary()}

    def write(self, out: Path) -> list[Path]:
        """Write detections.csv and perception.json (atomically); returns their paths."""
        text = DETECTIONS_HEADER + "\n" + "".join(r + "\n" for r in self.rows)
        return [atomic_write_text(out / "detections.csv", text),
                atomic_write_text(out / "perception.json", json.dumps(self.summary(), indent=2, sort_keys=True) + "\n")]


class CameraScoring:
    """Reproduce's camera rows: a camera-fed online predictor beside the default one, scored by true agent.

    Args:
        log: the episode's `EpisodeLog` (predictions go in as `<method>@camera`; the perception scores
            into `log.media["perception"]`).
        predictors: the methods the camera-fed predictor runs.
        score_all: score every matched vehicle (towns), else only the player.
        stride: score every this many frames.
        spec: the camera (image size, depth noise).
        obstacles_of: world -> the static obstacle polygons the observer knows (as the default predictor).
    """

    def __init__(self, log, predictors: list, score_all: bool, stride: int, spec: CameraSpec | None = None,
                 obstacles_of=None) -> None:
        self.log, self.predictors, self.score_all, self.stride = log, predictors, score_all, stride
        self.spec, self.obstacles_of, self.online = spec, obstacles_of, None
        self.score = PerceptionScore()

    def __call__(self, snapshot, world) -> None:
        from predictor.online import OnlinePredictor

        if self.online is None:
            obstacles = self.obstacles_of(world) if self.obstacles_of is not None else ()
            self.online = OnlinePredictor(world.lanemap, self.predictors, obstacles=obstacles,
                                          perception=build_perception(world, self.spec))
        f = snapshot.frame
        out = self.online.update(snapshot, OBSERVER_ID)
        perception = self.online.perception
        score_frame(self.score, perception, snapshot)
        agent_of = track_ids_to_agents(perception, snapshot)
        for tid, by_method in out.items():
            aid = agent_of.get(tid)
            if aid is None or not (self.score_all or aid == PLAYER_ID) or f % self.stride:
                continue
            for m, pred in by_method.items():
                self.log.preds.append((m + CAMERA_SUFFIX, f, aid, np.asarray(pred.points, dtype=np.float64)))
        self.log.media["perception"] = {k: v for k, v in self.score.summary().items() if v is not None}

    def close(self) -> None:
        if self.online is not None:
            self.online.perception.sensor.close()


def scored_by_agent(online, out: dict) -> dict:
    """An online round's predictions keyed by true agent: unchanged with truth perception; with a camera
    front end that matches tracks to agents (`DrivePerception.agent_of`), each matched track's predictions
    under its agent's id (unmatched tracks cannot be scored and are left out)."""
    agent_of = getattr(getattr(online, "perception", None), "agent_of", None)
    if agent_of is None:
        return out
    return {agent_of[t]: v for t, v in out.items() if t in agent_of}


def camera_method_names(methods: tuple[str, ...]) -> tuple[str, ...]:
    """The camera rows' method names for a run of `methods`."""
    return tuple(m + CAMERA_SUFFIX for m in CAMERA_METHODS if m in methods)


def camera_vs_truth(logs: list, method: str = "ours", step: int = 40) -> dict:
    """Paired RMSE at `step` of `method` with truth and with camera perception over `logs` (the predictions
    both made of the same agent at the same frame), as `predictor.perception_eval.paired_rmse`."""
    a, b, truth = {}, {}, {}
    for i, lg in enumerate(logs):
        for m, f, aid, pts in lg.preds:
            if m in (method, method + CAMERA_SUFFIX):
                (a if m == method else b)[(i, f, aid)] = pts
                p = lg.tracks.get(aid, {}).get(f + step)
                if p is not None:
                    truth[(i, f, aid)] = p[:2]
    return paired_rmse(a, b, truth, step)


def perception_results(cfg, logs: dict, town_seeds: list[int]) -> dict:
    """Reproduce's results.json entries of camera perception (none for truth): the perception scores per
    episode and `camera_vs_truth` per case and over the towns."""
    if getattr(cfg, "perception", "truth") != "camera":
        return {}
    towns = [logs[f"random_town_{s}"] for s in town_seeds]
    paired = {c: camera_vs_truth([logs[c]]) for c in cfg.cases}
    if towns:
        paired["random_towns"] = camera_vs_truth(towns)
    return {"perception": {k: lg.media["perception"] for k, lg in logs.items() if "perception" in lg.media},
            "camera_vs_truth_rmse_4s": paired}


def check_perception(value: str, where: str = "--perception") -> None:
    """ValueError naming `where` unless `value` is one of PERCEPTIONS."""
    if value not in PERCEPTIONS:
        raise ValueError(f"{where} = {value!r}; expected one of {', '.join(PERCEPTIONS)}")


def camera_scoring(cfg, log, live, town: bool, stride: int) -> CameraScoring | None:
    """Reproduce's camera callback for one case (None unless `cfg.perception` is "camera"): CAMERA_METHODS of
    the live run's predictors, the same objects, fed by the camera (a residual-corrected one gets its own
    statistics: the camera's errors are its own)."""
    from predictor.residual import ResidualCorrected

    if getattr(cfg, "perception", "truth") != "camera":
        return None
    preds = [p.fresh() if isinstance(p, ResidualCorrected) else p for p in live.predictors if p.name in CAMERA_METHODS]
    spec = camera_spec(cfg.perception, getattr(cfg, "depth_noise", (0.0, 0.0)), "ReproduceConfig.depth_noise")
    return CameraScoring(log, preds, score_all=town, stride=stride, spec=spec,
                         obstacles_of=lambda world: tuple(o.footprint() for o in world.spec.obstacles))


__all__ = ["CAMERA_METHODS", "DETECTIONS_HEADER", "PERCEPTIONS", "CameraScoring", "DrivePerception",
           "add_perception_flag", "build_perception", "camera_scoring", "camera_spec", "parse_depth_noise", "camera_vs_truth", "perception_results", "check_perception", "perception_callback", "scored_by_agent", "camera_method_names", "score_frame", "track_ids_to_agents",
           "truth_in_view"]
