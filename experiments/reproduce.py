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
import io
import json
import os
import pickle
import platform
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from experiments import figures as figs
from experiments.io import atomic_write_bytes
from experiments.report import LOOKAHEADS_S, write_results
from predictor import metrics
from sim.types import FRAME_DT, LightPhase

PAPER_CASES = (
    "curved_road",
    "intersection_construction",
    "red_light_construction",
    "pedestrian_crossing",
    "red_light_offence",
)
EXTRA_CASES = ("lane_change",)
TITLES = {
    "curved_road": "Curved road",
    "intersection_construction": "Intersection with road construction",
    "red_light_construction": "Red light with road construction",
    "pedestrian_crossing": "Heading towards a pedestrian",
    "red_light_offence": "Red light offence",
    "lane_change": "Lane change (multi-lane road)",
    "random_towns": "Held-out random towns",
}
MAIN_METHODS = ("ours", "poly", "rnn", "cv", "ctrv")
ABLATIONS = (
    "ours_no_policy",
    "ours_no_opt",
    "ours_no_static",
    "ours_no_moving",
    "ours_no_context",
    "ours_no_nonholonomic",
)
EVAL_SEED0 = 100_000  # first held-out town seed; training uses seeds below it
HORIZON = 40  # [frames] T_pred
PLAYER_ID, OBSERVER_ID = 0, 1
CSV_HEADER = "case,method,frame,agent_id,step,t_ahead,x_pred,y_pred,x_true,y_true"
STAGES = ("network_ms", "cost_map_ms", "optimization_ms")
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
    """

    quick: bool = False
    n_towns: int = 50
    town_seed0: int = EVAL_SEED0
    town_seconds: float = 30.0  # [s]
    town_stride: int = 10  # [frames]
    methods: tuple[str, ...] = MAIN_METHODS + ABLATIONS
    cases: tuple[str, ...] = PAPER_CASES + EXTRA_CASES
    video_stride: int = 1  # [frames]
    image_size: tuple[int, int] = (640, 480)  # [px]
    policy_net: str | None = str(ASSETS / "policy_net.pt")
    rnn: str | None = str(ASSETS / "rnn.pt")

    def __post_init__(self) -> None:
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
        unknown = sorted(set(self.cases) - set(PAPER_CASES + EXTRA_CASES))
        if unknown:
            raise ValueError(f"ReproduceConfig.cases: unknown {unknown}; expected some of {PAPER_CASES + EXTRA_CASES}")

    @classmethod
    def make(cls, quick: bool = False, seeds: int | None = None, **kw) -> ReproduceConfig:
        """The full or quick preset, with `seeds` held-out towns when given."""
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
        base.update(kw)
        return cls(**base)

    def key(self) -> str:
        """A short hash of the config, the checkpoints and the closed loop's source code.

        Cached episodes of another config, checkpoint or code version are not reused.
        """
        h = hashlib.sha1(json.dumps(asdict(self), sort_keys=True).encode())
        root = Path(__file__).resolve().parents[1]
        files = [Path(p) for p in (self.policy_net, self.rnn) if p is not None and Path(p).exists()]
        files += sorted(f for pkg in ("sim", "predictor", "controllers") for f in (root / pkg).rglob("*.py"))
        files += sorted((root / "sim" / "scenarios").rglob("*.toml"))
        for f in files:
            h.update(f.read_bytes())
        return h.hexdigest()[:12]


# --------------------------------------------------------------------------------------------- logging
@dataclass
class EpisodeLog:
    """Everything one closed-loop episode produced that the scoring needs (picklable, cached per episode).

    Attributes:
        case: case name of the CSV (a paper case, or random_town_<seed>).
        preds: (method, frame, agent_id, (H, 2) [m] points) for every scored prediction.
        tracks: agent_id -> {frame: (x, y, yaw, speed, yaw_rate, accel)} ground truth of every agent.
        timings: per ours-prediction stage timings [ms] (network, cost map, optimization, interpreter, total).
        warnings: (frame, agent_id, distance [m] to the stop line) red-light offence warnings of "ours".
        observed: agent_id -> frames at which the online predictor predicted it.
        lights: frame -> light phases.
        media: file names relative to the output folder, and the figure frame's data.
    """

    case: str
    preds: list = field(default_factory=list)
    tracks: dict = field(default_factory=dict)
    timings: list = field(default_factory=list)
    warnings: list = field(default_factory=list)
    observed: dict = field(default_factory=dict)
    lights: dict = field(default_factory=dict)
    media: dict = field(default_factory=dict)
    elapsed_s: float = 0.0  # [s]


def pair_predictions(log: EpisodeLog, method: str, horizon: int = HORIZON):
    """The scored predictions of `method` whose whole ground-truth future is known.

    Returns:
        (frames (N,), agent_ids (N,), pred (N, H, 2) [m], true (N, H, 2) [m]).
    """
    frames, ids, ps, ts = [], [], [], []
    for m, f, aid, pts in log.preds:
        if m != method:
            continue
        tr = log.tracks.get(aid, {})
        fut = [tr.get(f + k) for k in range(1, horizon + 1)]
        if any(p is None for p in fut):
            continue
        frames.append(f)
        ids.append(aid)
        ps.append(np.asarray(pts)[:horizon])
        ts.append(np.array([(p[0], p[1]) for p in fut]))
    if not ps:
        return np.zeros(0, int), np.zeros(0, int), np.zeros((0, horizon, 2)), np.zeros((0, horizon, 2))
    return np.array(frames), np.array(ids), np.stack(ps), np.stack(ts)


def csv_rows(log: EpisodeLog, methods: tuple[str, ...], dt: float = FRAME_DT) -> str:
    """The predictions.csv rows (no header) of one episode's complete predictions."""
    buf = io.StringIO()
    for m in methods:
        frames, ids, p, t = pair_predictions(log, m)
        for i in range(len(frames)):
            for k in range(p.shape[1]):
                buf.write(
                    f"{log.case},{m},{frames[i]},{ids[i]},{k + 1},{(k + 1) * dt:.1f},"
                    f"{p[i, k, 0]:.3f},{p[i, k, 1]:.3f},{t[i, k, 0]:.3f},{t[i, k, 1]:.3f}\n"
                )
    return buf.getvalue()


# What marks each case's event (the paper's ~4 s region of interest is centred on it).
EVENT_KIND = {
    "curved_road": "turn",
    "intersection_construction": "turn",
    "lane_change": "turn",
    "red_light_construction": "brake",
    "pedestrian_crossing": "brake",
    "red_light_offence": "crossing",  # the red stop-line crossing (set from the red-light events)
}


def event_frame(track: dict, frames: np.ndarray | None = None, kind: str = "turn", dt: float = FRAME_DT) -> int | None:
    """The frame of the player's manoeuvre: max lateral acceleration |v * yaw_rate| ("turn") or max
    deceleration ("brake"), over a 1 s moving mean. Ground truth only, so the same for every method.

    Args:
        track: {frame: (x, y, yaw, speed, yaw_rate, accel)} of the player.
        frames: only these frames are candidates (e.g. those with a prediction), or None for all.
        kind: "turn" or "brake".
        dt: frame period [s].
    """
    if kind not in ("turn", "brake"):
        raise ValueError(f"event_frame kind = {kind!r}; expected 'turn' or 'brake'")
    if not track:
        return None
    fr = np.array(sorted(track))
    rows = np.array([track[f] for f in fr])
    intensity = np.abs(rows[:, 3] * rows[:, 4]) if kind == "turn" else -rows[:, 5]
    k = max(1, int(round(1.0 / dt)))
    smooth = np.convolve(intensity, np.ones(k) / k, mode="same")
    if frames is not None and len(frames):
        smooth = np.where(np.isin(fr, frames), smooth, -np.inf)
    return int(fr[int(np.argmax(smooth))])


def summarize(logs: list[EpisodeLog], methods: tuple[str, ...], event: int | None = None) -> dict:
    """Per-method metrics of a case (one or many episodes), the curves, and the end-frame improvement."""
    out: dict = {"methods": {}, "curves": {}, "max_inst_error_roi": {}, "inst_series": {}}
    for m in methods:
        parts = [pair_predictions(lg, m) for lg in logs]
        frames = np.concatenate([p[0] for p in parts])
        if len(frames) == 0:
            continue
        err = metrics.displacement_errors(np.concatenate([p[2] for p in parts]), np.concatenate([p[3] for p in parts]))
        st = metrics.lookahead_stats(err)
        inst = metrics.instantaneous_error(err)
        r = {"n": st.count, **{f"rmse_{int(t)}s": st.at(t) for t in LOOKAHEADS_S}}
        r.update(
            ade=metrics.ade(err),
            fde=metrics.fde(err),
            miss_rate=metrics.miss_rate(err, 2.0),
            max_inst_error=float(inst.max()),
        )
        out["methods"][m] = r
        out["curves"][m] = {"t_ahead": st.t_ahead, "rmse": st.rmse, "mean": st.mean, "std": st.std, "count": st.count}
        if event is not None and len(logs) == 1:
            roi = metrics.event_window(frames, event)
            if roi.any():
                out["max_inst_error_roi"][m] = float(inst[roi].max())
            order = np.argsort(frames)
            out["inst_series"][m] = {"t": frames[order] * FRAME_DT, "err": inst[order]}
    end = {m: r["rmse_4s"] for m, r in out["methods"].items()}
    try:
        out["end_frame_improvement_pct"], out["best_baseline"] = metrics.end_frame_improvement(end)
    except ValueError:
        out["end_frame_improvement_pct"], out["best_baseline"] = None, None
    return out


# ----------------------------------------------------------------------------------------- red lights
def _crossings(track: dict, p0: np.ndarray, p1: np.ndarray) -> list[int]:
    """Frames f at which the segment (pos(f-1), pos(f)) crosses the stop-line segment p0-p1."""
    out = []
    frames = sorted(track)
    for a, b in zip(frames[:-1], frames[1:]):
        if b != a + 1:
            continue
        q0, q1 = np.array(track[a][:2]), np.array(track[b][:2])
        d, e = q1 - q0, p1 - p0
        den = d[0] * e[1] - d[1] * e[0]
        if abs(den) < 1e-12:
            continue
        w = p0 - q0
        t = (w[0] * e[1] - w[1] * e[0]) / den
        u = (w[0] * d[1] - w[1] * d[0]) / den
        if 0 < t <= 1 and 0 <= u <= 1:
            out.append(b)
    return out


def red_light_events(log: EpisodeLog, lanemap, lookback_s: float = 6.0, stop_speed: float = 0.5) -> dict:
    """Red-light offences (crossing a stop line on red) and normal red stops, with the warnings around them.

    Only stops of vehicles the observer predicted for at least half of the look-back window count (a
    vehicle never seen cannot be warned about).

    Args:
        log: one episode.
        lanemap: its map (stop lines, lights).
        lookback_s: a warning counts for an event when it fired this long before it [s].
        stop_speed: a vehicle below this speed [m/s] within 15 m before a red stop line has stopped.

    Returns:
        {"offences": [{agent_id, frame, warning_lead_s}], "stops": [{agent_id, frame, warned}]}.
    """
    warn: dict[int, list[int]] = {}
    dist: dict[tuple[int, int], float] = {}
    for f, aid, *d in log.warnings:
        warn.setdefault(aid, []).append(f)
        dist.setdefault((aid, f), d[0] if d else float("nan"))
    look = int(round(lookback_s / FRAME_DT))
    offences, stops = [], []
    for sl in lanemap.stop_lines:
        if sl.light_id < 0:
            continue
        p0, p1 = np.array(sl.p0, float), np.array(sl.p1, float)
        mid, along = (p0 + p1) / 2, p1 - p0
        normal = np.array([along[1], -along[0]]) / max(np.linalg.norm(along), 1e-9)
        heading = lanemap.lane_heading(sl.lane_id, np.array([sl.s]))
        hd = np.array([np.cos(float(np.ravel(heading)[0])), np.sin(float(np.ravel(heading)[0]))])
        normal = normal if normal @ hd > 0 else -normal
        half = np.linalg.norm(along) / 2
        for aid, tr in log.tracks.items():
            if aid >= 100 or aid == OBSERVER_ID:
                continue
            ws = warn.get(aid, [])
            for f in _crossings(tr, p0, p1):
                if log.lights.get(f, ())[sl.light_id : sl.light_id + 1] == (LightPhase.RED,):
                    prior = [w for w in ws if f - look <= w <= f]
                    offences.append(
                        {
                            "agent_id": aid,
                            "frame": f,
                            "stop_id": sl.stop_id,
                            "warning_lead_s": (f - min(prior)) * FRAME_DT if prior else None,
                            "warning_distance_m": dist[(aid, min(prior))] if prior else None,
                        }
                    )
            stopped_at = None
            for f in sorted(tr):
                x, y, _, v = tr[f][:4]
                rel = np.array([x, y]) - mid
                ahead, lat = rel @ normal, abs(rel @ (along / max(2 * half, 1e-9)))
                red = log.lights.get(f, ())[sl.light_id : sl.light_id + 1] == (LightPhase.RED,)
                if v < stop_speed and -15.0 <= ahead <= 0.5 and lat <= half + 1.0 and red:
                    seen = sum(k in log.observed.get(aid, ()) for k in range(f - look, f + 1))
                    if (stopped_at is None or f > stopped_at + look) and seen >= look // 2:
                        stops.append(
                            {
                                "agent_id": aid,
                                "frame": f,
                                "stop_id": sl.stop_id,
                                "warned": any(f - look <= w <= f for w in ws),
                            }
                        )
                    stopped_at = f
    return {"offences": offences, "stops": stops}


# ------------------------------------------------------------------------------------- the closed loop
_PREDICTORS: dict = {}  # per process: config key -> predictor objects (loaded once)


def _scenario(case: str, seed: int | None):
    from sim import scenario as scn

    return scn.get_scenario("random_town", seed) if case.startswith("random_town") else scn.get_scenario(case)


def build_predictors(methods: tuple[str, ...], policy_net: str | None, rnn: str | None) -> list:
    """The predictor objects called `methods`, from the given checkpoints.

    Raises:
        FileNotFoundError: when a needed checkpoint is missing (naming it and the command that makes it).
        ValueError: for an unknown method name.
    """
    from predictor.baselines import CTRV, ConstantVelocity, PolyFit
    from predictor.network import load_policy_net
    from predictor.ours import ABLATIONS as OURS_VARIANTS
    from predictor.ours import OursPredictor
    from predictor.rnn import RNNPredictor

    def need(path: str | None, what: str, cmd: str) -> str:
        if path is None or not Path(path).exists():
            raise FileNotFoundError(f"{what} checkpoint {path!r} not found; make it with `{cmd}`")
        return path

    net = None
    if any(m in OURS_VARIANTS and m != "ours_no_policy" for m in methods):
        net = load_policy_net(need(policy_net, "policy network", "trajpred train policy --data DIR --out FILE"))
    if methods[0] != "ours":
        raise ValueError(f"methods = {methods!r}; expected 'ours' first (its previous round feeds the moving-obstacle term)")
    out = []
    for m in methods:
        if m in OURS_VARIANTS:
            out.append(OursPredictor.variant(m, policy_net=net))
        elif m == "rnn":
            out.append(RNNPredictor(need(rnn, "RNN baseline", "trajpred train rnn --data DIR --out FILE")))
        elif m in ("cv", "ctrv", "poly"):
            out.append({"cv": ConstantVelocity, "ctrv": CTRV, "poly": PolyFit}[m]())
        else:
            raise ValueError(f"unknown method {m!r}; expected one of {MAIN_METHODS + ABLATIONS}")
    return out


class EveryNth:
    """A predictor that runs only on frames divisible by `stride` and returns no predictions otherwise.

    The online predictor pairs the returned list with the vehicles (zip), so an empty list means no
    prediction of this method at that frame. Used for the methods that are only scored (baselines and
    ablations in the random towns); "ours" runs every frame since its previous round feeds the
    moving-obstacle term of the next.
    """

    def __init__(self, inner, stride: int) -> None:
        self.inner, self.stride, self.name = inner, int(stride), inner.name

    def predict_many(self, histories: list, horizon: int, ctxs: list) -> list:
        """The inner predictions on a scored frame, else []."""
        if not ctxs or ctxs[0].frame % self.stride:
            return []
        if hasattr(self.inner, "predict_many"):
            return self.inner.predict_many(histories, horizon, ctxs)
        return [self.inner.predict(h, horizon, c) for h, c in zip(histories, ctxs)]

    def predict(self, history, horizon: int, ctx):
        """The Predictor protocol (always predicts)."""
        return self.inner.predict(history, horizon, ctx)


def _predictors(cfg: ReproduceConfig, stride: int = 1) -> list:
    """`build_predictors` of the config (once per process); all but "ours" only every `stride` frames."""
    key = cfg.key()
    if key not in _PREDICTORS:
        _PREDICTORS[key] = build_predictors(cfg.methods, cfg.policy_net, cfg.rnn)
    preds = _PREDICTORS[key]
    return [p if p.name == "ours" or stride == 1 else EveryNth(p, stride) for p in preds]


class _Live:
    """Per-frame callback: ground truth, the online predictor's round, the scored predictions, warnings."""

    def __init__(self, log: EpisodeLog, online, score_all: bool, stride: int, media=None) -> None:
        self.log, self.online, self.score_all, self.stride, self.media = log, online, score_all, stride, media

    def __call__(self, snapshot, world) -> None:
        f, log = snapshot.frame, self.log
        log.lights[f] = tuple(LightPhase(p) for p in snapshot.light_phases)
        for a in snapshot.agents:
            log.tracks.setdefault(a.agent_id, {})[f] = (a.x, a.y, a.yaw, a.speed, a.yaw_rate, a.accel)
        out = self.online.update(snapshot, OBSERVER_ID)
        for aid, by_method in out.items():
            log.observed.setdefault(aid, set()).add(f)
            ours = by_method.get("ours")
            if ours is not None and all(k in ours.info for k in STAGES):
                t = [float(ours.info[k]) for k in STAGES] + [float(ours.info.get("interpreter_ms", 0.0))]
                log.timings.append(t + [float(ours.info.get("total_ms", sum(t)))])
            if (self.score_all or aid == PLAYER_ID) and f % self.stride == 0:
                for m, pred in by_method.items():
                    log.preds.append((m, f, aid, np.asarray(pred.points, dtype=np.float64)))
        log.warnings += [(f, w.agent_id, w.distance) for w in self.online.last_warnings if w.method == "ours"]
        if self.media is not None:
            self.media(snapshot, world, out)


class CaseMedia:
    """Per-frame media of one case: the annotated observer image with projected predictions to an mp4 and a
    rerun recording, and a JPEG of every rendered frame (with the projections) for the sensor figure."""

    def __init__(self, world, out_dir: Path, case: str, cfg: ReproduceConfig, log: EpisodeLog) -> None:
        from experiments.io import AtomicVideoWriter
        from experiments.media import RerunRecorder
        from sim.render import RenderSettings, SceneRenderer

        w, h = cfg.image_size
        self.renderer = SceneRenderer(world, RenderSettings(width=w, height=h))
        self.size, self.stride, self.case, self.log = (w, h), cfg.video_stride, case, log
        rel = Path("cases") / case
        (out_dir / rel).mkdir(parents=True, exist_ok=True)
        self.video = AtomicVideoWriter(out_dir / rel / f"{case}.mp4", fps=10.0 / self.stride, size=(w, h))
        self.rrd = RerunRecorder(out_dir / rel / f"{case}.rrd", world.lanemap, app=f"trajpred-{case}")
        log.media.update(video=str(rel / f"{case}.mp4"), rrd=str(rel / f"{case}.rrd"), frames={})

    def __call__(self, snapshot, world, out: dict) -> None:
        import cv2
        import rerun as rr

        from experiments.media import annotate, image_boxes

        f = snapshot.frame
        if f % self.stride:
            return
        r = self.renderer
        rgb = r.observer(world).rgb
        me = snapshot.agent(OBSERVER_ID) if any(a.agent_id == OBSERVER_ID for a in snapshot.agents) else None
        eye = (me.x, me.y) if me is not None else None
        boxes = image_boxes(snapshot, lambda p: r.project(world, p), self.size, exclude=(OBSERVER_ID,), eye=eye)
        img = annotate(rgb, boxes, player_id=PLAYER_ID)
        tr = self.log.tracks.get(PLAYER_ID, {})
        past = np.array([tr[k][:2] for k in range(f - HORIZON + 1, f + 1) if k in tr]).reshape(-1, 2)
        uv = {"past": self._uv(world, past)}
        for m, pred in out.get(PLAYER_ID, {}).items():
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
        text = f"{self.case}  frame {f}  t = {snapshot.time_s:.1f} s"
        (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)
        cv2.rectangle(frame, (4, 4), (12 + tw, 12 + th), (0, 0, 0), -1)
        cv2.putText(frame, text, (8, 8 + th), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
        self.video.write(frame)
        self.rrd.log_frame(snapshot, {"observer": frame})
        for m, pred in out.get(PLAYER_ID, {}).items():
            self.rrd.rec.log(
                f"predictions/{m}", rr.LineStrips2D([pred.points], colors=figs.rgb255(figs.method_color(m)), radii=0.1)
            )

    def _uv(self, world, xy: np.ndarray) -> np.ndarray:
        if len(xy) == 0:
            return np.zeros((0, 2))
        uv, vis = self.renderer.project(world, np.c_[xy, np.full(len(xy), 0.3)])
        return uv[vis]

    def close(self) -> None:
        """Finish the mp4 and the recording (moved into place) and free the renderer."""
        self.video.close()
        self.rrd.close()
        self.renderer.close()


def run_case_episode(
    case: str, seed: int | None, cfg: ReproduceConfig, out_dir: Path | None, seconds=None
) -> EpisodeLog:
    """Run one case (a paper case, or random_town_<seed>) closed loop and return its log.

    Args:
        case: scenario case name; "random_town_<seed>" for a town.
        seed: the town seed (None for the paper cases).
        cfg: what to run.
        out_dir: output folder for the mp4/rrd, or None for no media.
        seconds: episode length [s], or None for the scenario's own.
    """
    import torch

    from predictor.online import OnlinePredictor
    from sim.episode import run_episode

    torch.set_num_threads(1)  # batch-1 inference is fastest on one thread (PLATFORM.md); workers run in parallel
    t0 = time.perf_counter()
    scenario = _scenario(case, seed)
    log = EpisodeLog(case=case)
    town = case.startswith("random_town")
    state: dict = {}

    def start(snapshot, world):  # the first frame builds what needs the world
        if "live" not in state:
            obstacles = tuple(o.footprint() for o in world.spec.obstacles)
            online = OnlinePredictor(world.lanemap, _predictors(cfg, cfg.town_stride if town else 1), obstacles=obstacles)
            media = CaseMedia(world, out_dir, case, cfg, log) if out_dir is not None else None
            state["live"] = _Live(log, online, score_all=town, stride=cfg.town_stride if town else 1, media=media)
            state["media"], state["lanemap"], state["obstacles"] = media, world.lanemap, obstacles
        state["live"](snapshot, world)

    try:
        run_episode(scenario, seconds=seconds, callbacks=(start,))
    finally:
        if state.get("media") is not None:
            state["media"].close()
    lanemap = state.get("lanemap")
    if lanemap is not None:
        log.media["red_light"] = red_light_events(log, lanemap)
        if out_dir is not None:
            from sim.types import BoundaryType

            log.media["map_lines"] = lanemap.boundary_polylines(BoundaryType.SOLID) + lanemap.boundary_polylines(
                BoundaryType.BROKEN
            )
            log.media["obstacles"] = state["obstacles"]
    log.elapsed_s = time.perf_counter() - t0
    return log


# ------------------------------------------------------------------------------------------ the run
def _run_job(job: tuple) -> EpisodeLog:
    """One episode, or its cached log from an earlier interrupted run of the same config."""
    case, seed, media, cfg, out_dir, key = job
    cache = out_dir / "cache" / key / f"{case}.pkl"
    if cache.exists():
        return pickle.loads(cache.read_bytes())
    seconds = cfg.town_seconds if seed is not None else None
    log = run_case_episode(case, seed, cfg, out_dir if media else None, seconds=seconds)
    atomic_write_bytes(cache, pickle.dumps(log))
    return log


def _save(fig, path: Path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    figs.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def _positions(log: EpisodeLog, frame: int, which) -> np.ndarray:
    """(K, 2) [m] positions at `frame` of the agents whose id passes `which`."""
    pts = [tr[frame][:2] for aid, tr in log.tracks.items() if which(aid) and frame in tr]
    return np.array(pts).reshape(-1, 2)


def _case_figures(out_dir: Path, name: str, logs: list[EpisodeLog], summary: dict, event: int | None,
                  column: dict | None = None) -> dict:
    """The Fig. 5 set of one case as PNGs; returns their paths relative to `out_dir`.

    When `column` is a dict it is filled with this case's panels for `figures.fig5_grid`.
    """
    column = {} if column is None else column
    column["title"] = TITLES.get(name, name)
    import cv2

    rel = Path("cases") / name
    (out_dir / rel).mkdir(parents=True, exist_ok=True)
    files: dict = {}
    stats = {
        m: metrics.LookaheadStats(c["t_ahead"], c["rmse"], c["mean"], c["std"], c["count"])
        for m, c in summary["curves"].items()
    }
    main = {m: st for m, st in stats.items() if m in MAIN_METHODS}
    ablations = {m: st for m, st in stats.items() if m == "ours" or m not in MAIN_METHODS}
    column["stats"] = main
    if main:
        _save(figs.lookahead_figure(main, f"{TITLES.get(name, name)}: RMSE vs look-ahead"), out_dir / rel / "lookahead.png")
        files["lookahead"] = str(rel / "lookahead.png")
    if len(ablations) > 1:
        _save(figs.lookahead_figure(ablations, f"{TITLES.get(name, name)}: ablations"), out_dir / rel / "ablations.png")
        files["ablations"] = str(rel / "ablations.png")
    if summary["inst_series"]:
        ser = {m: (v["t"], v["err"]) for m, v in summary["inst_series"].items() if m in MAIN_METHODS}
        ev = event * FRAME_DT if event is not None else None
        win = (ev - 4.0, ev + 4.0) if ev is not None else None
        column.update(series=ser, event_t=ev, window=win)
        _save(
            figs.instantaneous_figure(ser, ev, win, f"{TITLES.get(name, name)}: instantaneous error"),
            out_dir / rel / "instantaneous.png",
        )
        files["instantaneous"] = str(rel / "instantaneous.png")
    lg = next((g for g in logs if g.media.get("frames")), None)
    if lg is not None:
        frames = lg.media["frames"]
        scored = {fr for m, fr, aid, _ in lg.preds if aid == PLAYER_ID and m != "ours"}
        with_pred = [k for k, (_, uv) in frames.items() if k in scored and any(len(v) > 1 for m, v in uv.items() if m != "past")]
        target = (event if event is not None else max(frames)) - 10  # 1 s before the event
        f = min(with_pred or list(frames), key=lambda k: (abs(k - target), k))
        jpg, uv = frames[f]
        img = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]
        preds_uv = {m: v for m, v in uv.items() if m != "past"}
        u0, v0, u1, v1 = figs.zoom_window(img.shape, [uv["past"][-10:], *preds_uv.values()])
        img = img[v0:v1, u0:u1]
        shift = np.array([u0, v0], dtype=float)
        uv = {"past": uv["past"] - shift}
        preds_uv = {m: v - shift for m, v in preds_uv.items()}
        column["sensor"] = {"image": img, "past_uv": uv["past"], "preds_uv": preds_uv}
        _save(
            figs.sensor_figure(img, uv["past"], preds_uv, title=f"{TITLES.get(name, name)}, t = {f * FRAME_DT:.1f} s"),
            out_dir / rel / "sensor.png",
        )
        files["sensor"] = str(rel / "sensor.png")
        tr = lg.tracks.get(PLAYER_ID, {})
        past = np.array([tr[k][:2] for k in range(f - HORIZON + 1, f + 1) if k in tr])
        true = np.array([tr[k][:2] for k in range(f + 1, f + HORIZON + 1) if k in tr])
        preds = {m: p for m, fr, aid, p in lg.preds if fr == f and aid == PLAYER_ID and m in MAIN_METHODS}
        if len(past) and preds:
            fig = figs.birdseye_figure(
                lg.media.get("map_lines", []),
                past,
                preds,
                true if len(true) else None,
                f"{TITLES.get(name, name)}, t = {f * FRAME_DT:.1f} s (top view)",
                obstacles=lg.media.get("obstacles", ()),
                vehicles=_positions(lg, f, lambda a: a != PLAYER_ID and a < 100),
                pedestrians=_positions(lg, f, lambda a: a >= 100),
            )
            _save(fig, out_dir / rel / "birdseye.png")
            files["birdseye"] = str(rel / "birdseye.png")
        files.update(video=lg.media["video"], rrd=lg.media["rrd"])
    return files


def _write_csv(path: Path, logs: list[EpisodeLog], methods: tuple[str, ...]) -> int:
    """Stream every log's rows into predictions.csv under a temporary name, then rename; returns the row count."""
    tmp = path.with_name(f".{path.name}.tmp")
    n = 0
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(CSV_HEADER + "\n")
        for lg in logs:
            rows = csv_rows(lg, methods)
            n += rows.count("\n")
            f.write(rows)
    tmp.replace(path)
    return n


def _red_light_summary(logs: list[EpisodeLog]) -> dict:
    offence = next((g for g in logs if g.case == "red_light_offence"), None)
    out: dict = {}
    if offence is not None:
        ev = [o for o in offence.media.get("red_light", {}).get("offences", []) if o["agent_id"] == PLAYER_ID]
        out["player_offence_detected"] = bool(ev)
        if ev:
            out["player_crosses_red_stop_line_at_s"] = ev[0]["frame"] * FRAME_DT
            out["warning_lead_s"] = ev[0]["warning_lead_s"]
            out["warning_distance_m"] = ev[0]["warning_distance_m"]
            out["predictions_start_s"] = min((f for m, f, aid, _ in offence.preds if aid == PLAYER_ID), default=0) * FRAME_DT
            out["warning_fired"] = ev[0]["warning_lead_s"] is not None
    stops = [s for g in logs for s in g.media.get("red_light", {}).get("stops", [])]
    offences = [o for g in logs for o in g.media.get("red_light", {}).get("offences", [])]
    out["normal_red_stops"] = len(stops)
    out["false_warnings"] = sum(s["warned"] for s in stops)
    out["false_warning_rate"] = out["false_warnings"] / len(stops) if stops else None
    out["red_offences_all_cases"] = len(offences)
    out["red_offences_warned"] = sum(o["warning_lead_s"] is not None for o in offences)
    out["warnings_total"] = sum(len(g.warnings) for g in logs)
    return out


def _machine(workers: int) -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), cpu)
    except OSError:
        pass
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    return (f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, {workers} worker process(es), "
            f"no GPU; load average {load} at the end")


def reproduce(
    out_dir: str | Path,
    quick: bool = False,
    seeds: int | None = None,
    workers: int = 1,
    config: ReproduceConfig | None = None,
    progress: bool = True,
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

    Returns:
        The results dict (as in results.json) with "files" naming what was written.
    """
    from tqdm import tqdm

    if isinstance(workers, bool) or int(workers) != workers or workers < 1:
        raise ValueError(f"reproduce: workers = {workers!r}; expected an integer >= 1")
    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cfg = config or ReproduceConfig.make(quick=quick, seeds=seeds)
    town_seeds = list(range(cfg.town_seed0, cfg.town_seed0 + cfg.n_towns))
    held_out = cfg.town_seed0 >= EVAL_SEED0
    town_note = (f"{len(town_seeds)} held-out towns, seeds >= {EVAL_SEED0} (training collections use seeds from 0 upward)"
                 if held_out else f"{len(town_seeds)} TRAINING towns (seeds < {EVAL_SEED0}): a tuning run, not an evaluation")
    key = cfg.key()  # once per run: code edited mid-run does not split the cache
    jobs = [(c, None, True, cfg, out, key) for c in cfg.cases]
    jobs += [(f"random_town_{s}", s, i == 0, cfg, out, key) for i, s in enumerate(town_seeds)]
    logs: dict[str, EpisodeLog] = {}
    bar = tqdm(total=len(jobs), desc="reproduce", unit="episode", disable=not progress)
    if workers > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
            futs = {pool.submit(_run_job, j): j[0] for j in jobs}
            for fut in as_completed(futs):
                logs[futs[fut]] = fut.result()
                bar.set_postfix_str(futs[fut])
                bar.update()
    else:
        for j in jobs:
            bar.set_postfix_str(j[0])
            logs[j[0]] = _run_job(j)
            bar.update()
    bar.close()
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
        summ = summarize([lg], cfg.methods, ev)
        columns.append({})
        files = _case_figures(out, name, [lg], summ, ev, columns[-1])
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
        _save(figs.fig5_grid(columns), out / "fig5.png")
        fig5 = "fig5.png"
    if town_seeds:
        tl = [logs[f"random_town_{s}"] for s in town_seeds]
        summ = summarize(tl, cfg.methods)
        files = _case_figures(out, "random_towns", tl, summ, None)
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
    names = STAGES + ("interpreter_ms", "total_ms")
    timings = np.array([t for lg in ordered for t in lg.timings]).reshape(-1, len(names))
    steady = np.array([t for lg in ordered for t in lg.timings[1:]]).reshape(-1, len(names))
    runtime = None
    if len(timings):
        runtime = {
            "count": int(len(timings)),
            "stages": {k: asdict(metrics.runtime_stats(timings[:, i])) for i, k in enumerate(names)},
        }
        if len(steady):  # without each episode's first prediction, which builds the map's static layer
            runtime["steady"] = {
                "count": int(len(steady)),
                "stages": {k: asdict(metrics.runtime_stats(steady[:, i])) for i, k in enumerate(names)},
            }
    n_rows = _write_csv(out / "predictions.csv", ordered, cfg.methods)
    results = {
        "schema_version": 1,
        "command": f"trajpred reproduce --out {out_dir}{' --quick' if cfg.quick else ''} --seeds {cfg.n_towns}"
        + (f" --town-seed0 {cfg.town_seed0}" if not held_out else "") + f" --workers {workers}",
        "machine": _machine(workers),
        "quick": cfg.quick,
        "config": asdict(cfg),
        "checkpoints": {"policy_net": cfg.policy_net, "rnn": cfg.rnn},
        "eval_seeds": town_seeds,
        "eval_seeds_note": town_note,
        "cases": cases,
        "fig5": fig5,
        "runtime": runtime,
        "red_light": _red_light_summary(ordered),
        "predictions_csv_rows": n_rows,
        "episode_seconds": {lg.case: lg.elapsed_s for lg in ordered},
        "elapsed_s": time.perf_counter() - t0,
    }
    md, js = write_results(out, results)
    results["files"] = {"results_md": str(md), "results_json": str(js), "predictions_csv": str(out / "predictions.csv")}
    return results


# -------------------------------------------------------------------------------------------- the CLI
def _parse_args(args: argparse.Namespace) -> int:
    kw = {k: v for k, v in (("policy_net", args.policy_net), ("rnn", args.rnn)) if v is not None}
    if args.town_seed0 is not None:
        kw["town_seed0"] = args.town_seed0
    cfg = ReproduceConfig.make(quick=args.quick, seeds=args.seeds, **kw)
    res = reproduce(args.out, workers=args.workers, config=cfg)
    print(f"trajpred reproduce: wrote {res['files']['results_md']}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add the `reproduce` subcommand."""
    p = sub.add_parser("reproduce", help="the paper's experiments end to end: tables, figures, videos, runtime")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--quick", action="store_true", help="reduced run (about 3 minutes)")
    p.add_argument("--seeds", type=int, default=None, help="number of held-out random towns (default 50; quick 2)")
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                   help="parallel episode processes (default: min(2, cores)); results do not depend on it")
    p.add_argument("--policy-net", default=None, help="policy network checkpoint (default assets/policy_net.pt)")
    p.add_argument("--rnn", default=None, help="RNN baseline checkpoint (default assets/rnn.pt)")
    p.add_argument("--town-seed0", type=int, default=None,
                   help=f"first town seed (default {EVAL_SEED0}, held out); below it: training towns, for tuning")
    p.set_defaults(func=_parse_args)
