"""The one evaluation module: predictions paired with their ground-truth futures, scored and summarized.

Two sources feed it, scored the same way: closed-loop simulation episodes (`EpisodeLog`, from
`trajpred reproduce`: fixed 40-step horizons, `pair_predictions`, `summarize`, `event_frame`,
`red_light_events`) and recorded CommonRoad tracks (`trajpred evaluate-real`: `track_windows`,
`run_windows`, `summarize_windows`, variable horizons near a track's end). Both write the same
predictions.csv schema (`CSV_HEADER`, `csv_rows`/`window_csv_rows`, `csv_text`), and the multimodal
predictions_multi.csv (`MULTI_CSV_HEADER`, `multi_csv_rows`, `mode_rows`, `multi_csv_text`: every mode of a
method with `Prediction.modes`, mode 0 the most probable) scored at k = 1, 3, 6 (`summarize_modes`; a method
without modes counts as one mode of probability 1). The metric math is `predictor.metrics`. Pure computation: nothing here reads or writes files. The module is longer than
300 lines because both sources share its schema and pairing rules; splitting them would split the schema.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Collection, Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from predictor import metrics
from predictor.base import Modes, PredictContext, Prediction, Predictor
from predictor.hazards import HazardAges
from predictor.lights import LightCheck
from predictor.online import pedestrian_path
from sim.types import FIRST_PEDESTRIAN_ID, FRAME_DT, OBSERVER_ID, PLAYER_ID, LightPhase, Policy

HORIZON = 40  # [frames] T_pred of the simulation episodes
LOOKAHEADS_S: tuple[float, ...] = (1.0, 2.0, 3.0, 4.0)  # the rmse_<t>s columns of a summary
MISS_THRESHOLD_M = 2.0  # [m] a window is a miss when its final error exceeds this
CSV_HEADER = ("case", "method", "frame", "agent_id", "step", "t_ahead", "x_pred", "y_pred", "x_true", "y_true")
MULTI_CSV_HEADER = ("case", "method", "frame", "agent_id", "mode", "prob", "step", "t_ahead", "x_pred", "y_pred",
                    "x_true", "y_true")
_EPS = 1e-6


# ------------------------------------------------------------------------------------- the CSV schema
def csv_text(rows: Iterable[Sequence], header: bool = False, columns: Sequence[str] = CSV_HEADER) -> str:
    """predictions.csv text of `rows` (fields in `columns` order), with the header line first if asked."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    if header:
        writer.writerow(columns)
    writer.writerows(rows)
    return buf.getvalue()


def as_modes(pred: Prediction | Modes) -> Modes:
    """The modes of a prediction, most probable first; a prediction without modes is its one point forecast."""
    if isinstance(pred, Modes):
        m = pred
    elif pred.modes is not None:
        m = pred.modes
    else:
        return Modes(np.asarray(pred.points)[None], np.ones(1))
    return m.top(len(m))


def mode_rows(case: str, method: str, frame: int, agent_id: int, pred: Prediction | Modes,
              steps: np.ndarray | None = None, truth: np.ndarray | None = None, dt: float = FRAME_DT) -> list[tuple]:
    """predictions_multi.csv rows (fields in MULTI_CSV_HEADER order) of one prediction: every mode (0 = the most
    probable) at the 1-based `steps` (default every step); `truth` (len(steps), 2) [m] or None (empty fields)."""
    m = as_modes(pred)
    st = np.arange(1, m.points.shape[1] + 1) if steps is None else np.asarray(steps, dtype=int)
    rows = []
    for j in range(len(m)):
        for i, k in enumerate(st):
            x, y = m.points[j, k - 1]
            tx, ty = ("", "") if truth is None else (f"{truth[i][0]:.3f}", f"{truth[i][1]:.3f}")
            rows.append((case, method, int(frame), int(agent_id), j, f"{m.probs[j]:.6f}", int(k), f"{k * dt:.1f}",
                         f"{x:.3f}", f"{y:.3f}", tx, ty))
    return rows


def multi_csv_text(rows: Iterable[Sequence], header: bool = False) -> str:
    """predictions_multi.csv text of `rows` (fields in MULTI_CSV_HEADER order, e.g. from `mode_rows`)."""
    return csv_text(rows, header, MULTI_CSV_HEADER)


def mode_errors(pred: Prediction | Modes, steps: np.ndarray, truth: np.ndarray) -> dict:
    """One prediction's modes against the truth at 1-based `steps`: {"errors" (K, S) [m], "probs" (K,),
    "end_log_lik" (K,) [nats] of the last compared step where the modes carry a covariance, else None}."""
    m = as_modes(pred)
    idx = np.asarray(steps, dtype=int) - 1
    t = np.asarray(truth, dtype=np.float64)
    err = np.linalg.norm(m.points[:, idx] - t[None], axis=2)
    ll = None if m.cov is None else metrics.gaussian_log_pdf(t[-1][None] - m.points[:, idx[-1]], m.cov[:, idx[-1]])
    return {"errors": err, "probs": m.probs, "end_log_lik": ll}


def summarize_modes(items: list[dict], ks: tuple[int, ...] = metrics.MODE_KS) -> dict:
    """minADE_k, minFDE_k, miss rate at k (MISS_THRESHOLD_M), Brier-minFDE_k and the end point NLL (where every
    item has a covariance) of `mode_errors` items, pooled: {"k1": {...}, "k3": {...}, "k6": {...}, "n": N,
    "mean_modes": mean K}; {} without an item. Items of equal shape are scored together."""
    if not items:
        return {}
    groups: dict = {}
    for it in items:
        groups.setdefault((it["errors"].shape, it["end_log_lik"] is None), []).append(it)
    out: dict = {"n": len(items), "mean_modes": float(np.mean([len(it["probs"]) for it in items]))}
    for k in ks:
        scores = []
        for (_shape, no_cov), g in groups.items():
            ll = None if no_cov else np.stack([it["end_log_lik"] for it in g])
            scores.append(metrics.multimodal_scores(np.stack([it["errors"] for it in g]),
                                                    np.stack([it["probs"] for it in g]), k, MISS_THRESHOLD_M, ll))
        out[f"k{k}"] = metrics.multimodal_summary(scores)
    return out


# ------------------------------------------------------------------------------- simulation episodes
@dataclass
class EpisodeLog:
    """Everything one closed-loop episode produced that the scoring needs.

    Attributes:
        case: case name of the CSV (a paper case, or random_town_<seed>).
        preds: (method, frame, agent_id, (H, 2) [m] points) for every scored prediction.
        tracks: agent_id -> {frame: (x, y, yaw, speed, yaw_rate, accel)} ground truth of every agent.
        timings: per ours-prediction stage timings [ms] (network, cost map, optimization, interpreter, total).
        warnings: (frame, agent_id, distance [m] to the stop line) red-light offence warnings of "ours".
        observed: agent_id -> frames at which the online predictor predicted it.
        lights: frame -> light phases.
        media: file names relative to the output folder, and the figure frame's data; "modes" holds the packed
            multimodal predictions after `pack_modes` (so the episode cache keeps them).
        elapsed_s: wall time of the episode [s].
        modes: (method, frame, agent_id, Modes) of every scored prediction that has modes (`record_prediction`).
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
    modes: list = field(default_factory=list)


def record_prediction(log: EpisodeLog, method: str, frame: int, agent_id: int, pred: Prediction) -> None:
    """Add a scored prediction to the log: its point forecast to `preds`, its modes (if any) to `modes`."""
    log.preds.append((method, frame, agent_id, np.asarray(pred.points, dtype=np.float64)))
    if pred.modes is not None:
        log.modes.append((method, frame, agent_id, pred.modes))


def pack_modes(log: EpisodeLog) -> None:
    """Move `log.modes` into `log.media["modes"]` as a few flat arrays (what the episode cache stores):
    methods (names), method/frame/agent/count/has_cov (M,), probs (sum K,), points (sum K, H, 2) [m], and cov
    (sum K over the entries with one, H, 2, 2) [m^2] float32."""
    if not log.modes:
        return
    names = sorted({m for m, *_ in log.modes})
    ms = [e[3] for e in log.modes]
    packed = {"methods": names, "method": np.array([names.index(e[0]) for e in log.modes], dtype=np.int64),
              "frame": np.array([e[1] for e in log.modes], dtype=np.int64),
              "agent": np.array([e[2] for e in log.modes], dtype=np.int64),
              "count": np.array([len(m) for m in ms], dtype=np.int64),
              "probs": np.concatenate([m.probs for m in ms]),
              "points": np.concatenate([m.points for m in ms])}
    packed["has_cov"] = np.array([m.cov is not None for m in ms], dtype=bool)
    if packed["has_cov"].any():
        packed["cov"] = np.concatenate([m.cov for m in ms if m.cov is not None]).astype(np.float32)
    log.media["modes"] = packed
    log.modes = []


def modes_of(log: EpisodeLog) -> dict:
    """{(method, frame, agent_id): Modes} of a log, from `log.modes` and the packed `log.media["modes"]`."""
    out = {(m, int(f), int(a)): md for m, f, a, md in log.modes}
    pk = log.media.get("modes")
    if pk:
        ends = np.cumsum(pk["count"])
        cov_ends = np.cumsum(np.where(pk["has_cov"], pk["count"], 0))
        for i, e in enumerate(ends):
            b = e - pk["count"][i]
            cb = cov_ends[i] - pk["count"][i]
            cov = pk["cov"][cb:cov_ends[i]].astype(np.float64) if pk["has_cov"][i] else None
            out[(pk["methods"][int(pk["method"][i])], int(pk["frame"][i]), int(pk["agent"][i]))] = Modes(
                pk["points"][b:e], pk["probs"][b:e] / pk["probs"][b:e].sum(), cov)
    return out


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


def pair_modes(log: EpisodeLog, method: str, horizon: int = HORIZON, table: dict | None = None) -> list[dict]:
    """`mode_errors` items of `method`'s scored predictions whose whole future is known (as `pair_predictions`);
    a prediction without modes is one mode of probability 1. `table`: `modes_of(log)`, if already built."""
    table = modes_of(log) if table is None else table
    frames, ids, pred, true = pair_predictions(log, method, horizon)
    steps = np.arange(1, horizon + 1)
    out = []
    for f, a, p, t in zip(frames, ids, pred, true):
        md = table.get((method, int(f), int(a)))
        out.append(mode_errors(md if md is not None else Modes(p[None], np.ones(1)), steps, t))
    return out


def summarize_logs_modes(logs: list[EpisodeLog], methods: tuple[str, ...]) -> dict:
    """{method: `summarize_modes` of its complete predictions over `logs`} (methods without any are left out)."""
    tables = [modes_of(lg) for lg in logs]
    out = {}
    for m in methods:
        mm = summarize_modes([it for lg, tb in zip(logs, tables) for it in pair_modes(lg, m, table=tb)])
        if mm:
            out[m] = mm
    return out


def multi_csv_rows(log: EpisodeLog, methods: Collection[str] | None = None, dt: float = FRAME_DT) -> str:
    """The predictions_multi.csv rows (no header) of one episode: every mode of every complete prediction of the
    methods with modes (of `methods` only, if given), in recording order."""
    rows = []
    for (m, f, aid), md in modes_of(log).items():
        if methods is not None and m not in methods:
            continue
        tr = log.tracks.get(aid, {})
        fut = [tr.get(f + k) for k in range(1, md.points.shape[1] + 1)]
        if any(q is None for q in fut):
            continue
        rows += mode_rows(log.case, m, f, aid, md, truth=np.array([q[:2] for q in fut]), dt=dt)
    return multi_csv_text(rows)


def csv_rows(log: EpisodeLog, methods: tuple[str, ...], dt: float = FRAME_DT) -> str:
    """The predictions.csv rows (no header) of one episode's complete predictions (positions to 1 mm)."""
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
    out: dict = {"methods": {}, "curves": {}, "max_inst_error_roi": {}, "inst_series": {},
                 "multimodal": summarize_logs_modes(logs, methods)}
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
            miss_rate=metrics.miss_rate(err, MISS_THRESHOLD_M),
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
            if aid >= FIRST_PEDESTRIAN_ID or aid == OBSERVER_ID:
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


def red_light_summary(logs: list[EpisodeLog], offence_case: str = "red_light_offence") -> dict:
    """The red-light numbers of a run: the player's offence in `offence_case` (detected, when, the warning's
    lead time and distance), and over every log the normal red stops, false warnings and warned offences."""
    offence = next((g for g in logs if g.case == offence_case), None)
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


# ---------------------------------------------------------------------------------- recorded tracks
def on_frame_grid(time_step: int, dt: float) -> bool:
    """Whether a recording's `time_step` (of `dt` [s]) starts a window: every step at dt >= 0.1 s; finer steps only
    the one nearest each 0.1 s frame (0.04 s: about every 2.5th step), as the predictor runs at 10 Hz and one
    window per frame keeps the frame numbers unique."""
    if dt >= FRAME_DT - _EPS:
        return True
    frame = round(time_step * dt / FRAME_DT)
    return time_step == math.floor(frame * FRAME_DT / dt + 0.5)


def track_windows(sc, obs_s: float = 2.0, horizon_s: float = 4.0, agents: Collection[int] | None = None) -> list[dict]:
    """Every evaluation window of every vehicle track of a `sim.commonroad.CommonRoadScenario`, sorted by
    (time step, obstacle id).

    The history is the last round(obs_s / 0.1) states at 0.1 s (linearly interpolated where the file's dt
    is not 0.1 s; yaw unwrapped first), oldest first; the truth is the recording at the recorded times up
    to `horizon_s` ahead that fall on the 0.1 s grid, so windows near a track's end have shorter horizons.
    A file finer than 0.1 s starts windows only at the step nearest each 0.1 s frame (`on_frame_grid`).

    Args:
        sc: the scenario.
        obs_s, horizon_s: [s] observation window and longest look-ahead.
        agents: only these obstacle ids (default every vehicle).

    Returns:
        Dicts with "agent_id", "time_step" (the file's step), "history" (round(obs_s/0.1), 4) rows (x, y, yaw,
        v) at 0.1 s, "steps" (K,) 0.1 s look-ahead steps with a recorded position, "truth" (K, 2) [m] those
        positions. Also the training samples for fine-tuning on real tracks.
    """
    from sim.commonroad import VEHICLE_TYPES

    n_obs, horizon = round(obs_s / FRAME_DT), round(horizon_s / FRAME_DT)
    if n_obs < 2 or horizon < 1:
        raise ValueError(f"obs_s = {obs_s!r}, horizon_s = {horizon_s!r}; expected obs_s >= 0.2 s, horizon_s >= 0.1 s")
    out = []
    for tr in sc.tracks:
        if tr.kind not in VEHICLE_TYPES or (agents is not None and tr.obstacle_id not in agents):
            continue
        t = tr.time_steps * sc.dt
        yaw = np.unwrap(tr.yaw)
        for k in range(len(t) - 1):
            if not on_frame_grid(int(tr.time_steps[k]), sc.dt):
                continue
            hist_t = t[k] - FRAME_DT * np.arange(n_obs - 1, -1, -1)
            if hist_t[0] < t[0] - _EPS:
                continue
            ahead = (t[k + 1 :] - t[k]) / FRAME_DT
            steps = np.rint(ahead).astype(int)
            keep = (np.abs(ahead - steps) < _EPS) & (steps <= horizon)
            if not keep.any():
                continue
            hist = np.stack([np.interp(hist_t, t, tr.xy[:, 0]), np.interp(hist_t, t, tr.xy[:, 1]),
                             np.interp(hist_t, t, yaw), np.interp(hist_t, t, tr.v)], axis=1)
            out.append({
                "agent_id": tr.obstacle_id,
                "time_step": int(tr.time_steps[k]),
                "history": hist,
                "steps": steps[keep],
                "truth": tr.xy[k + 1 :][keep],
            })
    out.sort(key=lambda w: (w["time_step"], w["agent_id"]))
    return out


def vehicle_split(sc, test_fraction: float = 0.5, seed: int = 0) -> tuple[set[int], set[int]]:
    """Split a recorded scenario's vehicles into (train ids, test ids), seeded, for fine-tuning on real tracks."""
    from sim.commonroad import VEHICLE_TYPES

    if not 0 < test_fraction < 1:
        raise ValueError(f"test_fraction = {test_fraction!r}; expected a fraction in (0, 1)")
    ids = sorted(tr.obstacle_id for tr in sc.tracks if tr.kind in VEHICLE_TYPES)
    rng = np.random.default_rng([seed, sum(map(ord, sc.benchmark_id))])
    test = set(rng.permutation(ids)[: max(1, round(test_fraction * len(ids)))].tolist())
    return set(ids) - test, test


OTHERS = ("predicted", "cv")  # the other vehicles' moving obstacles in `run_windows`


def cv_track(xy: np.ndarray, yaw: float, v: float, horizon: int) -> np.ndarray:
    """(horizon, 2) [m] positions at t + k 0.1 s, k = 1..horizon, of a vehicle at `xy` driving on at speed `v` along `yaw`
    (a moving obstacle with no prediction of its own)."""
    t = FRAME_DT * np.arange(1, horizon + 1)
    return xy + v * t[:, None] * np.array([math.cos(yaw), math.sin(yaw)])


def _realign(points: np.ndarray, shift: int, horizon: int) -> np.ndarray:
    """Rows at t_prev + (k+1) 0.1 s -> rows at t + (k+1) 0.1 s, t = t_prev + shift * 0.1 s; pad at constant velocity."""
    p = points[shift:]
    if len(p) < horizon:
        last = points[-1]
        step = points[-1] - points[-2] if len(points) > 1 else np.zeros(2)
        p = np.concatenate([p, last + step * np.arange(1, horizon - len(p) + 1)[:, None]])
    return p[:horizon]


def run_windows(sc, predictors: Sequence[Predictor], obs_s: float = 2.0, horizon_s: float = 4.0, progress=None,
                agents: Collection[int] | None = None, check_lights: bool = True, others: str = "predicted",
                tracked_state=None) -> dict:
    """Run every predictor on every window of one recorded scenario (of the vehicles `agents`, default all).

    Frames run in time order, as online: the other vehicles are moving obstacles, given (`others` "predicted")
    as this method's prediction for them from the previous round (re-aligned to t + k * 0.1 s), or, for a vehicle
    not predicted then, a constant-velocity extrapolation of its recorded state (`others` "cv": always a
    constant-velocity track, from the state `tracked_state(history, frame)` (x, y, yaw, v) of the vehicle's own
    observation window at this step where it has one and `tracked_state` is given, as an online tracker would
    hand it on, else from the recorded state); their current positions are
    `others_pos`. Pedestrian tracks (CommonRoad type "pedestrian") are not vehicles there: they enter as
    `pedestrians`, each walking on at its recorded velocity (`predictor.online.pedestrian_path`, crosswalk-aware),
    as the online predictor hands them on; `light_ages` and `pedestrian_ages` come from the same clock
    (`predictor.hazards.HazardAges`). Light phases come from the file's cycles; with `check_lights` a light whose phases the
    recorded vehicles' stop-line crossings contradict is passed on as GREEN from then on
    (`predictor.lights.LightCheck`, fed every recorded position at the frames with a window). `frame` is t in
    0.1 s frames.

    Returns:
        {"rows": CSV rows, "errors": {method: [per-window (K,) errors]}, "steps": {method: [(K,) steps]},
         "probs": {method: [(6,) arrays]}, "chosen": {method: [Policy]}, "first": {method: [(H, 2)]}
         (each track's first window, for the figure), "modes": {method: [`mode_errors` items]},
         "multi_rows": predictions_multi.csv rows of the methods with modes, "n_windows": int,
         "lights": the light check's report (None without it)}.
    """
    from sim.commonroad import VEHICLE_TYPES

    if others not in OTHERS:
        raise ValueError(f"--others = {others!r}; expected one of {OTHERS}")
    horizon = round(horizon_s / FRAME_DT)
    windows = track_windows(sc, obs_s, horizon_s, agents)
    lm, ratio = sc.lanemap, sc.dt / FRAME_DT
    own = {}  # (time step, vehicle) -> its observation window, for the tracked states of `others` "cv"
    if others == "cv" and tracked_state is not None:
        every = windows if agents is None else track_windows(sc, obs_s, horizon_s)
        own = {(w["time_step"], w["agent_id"]): w["history"] for w in every}
    obstacles = tuple(p if p.shape == (4, 2) else np.array([p.min(0), [p[:, 0].max(), p[:, 1].min()], p.max(0),
                      [p[:, 0].min(), p[:, 1].max()]]) for p in sc.static_obstacles)
    names = [p.name for p in predictors]
    res = {k: {m: [] for m in names} for k in ("errors", "steps", "probs", "chosen", "first", "modes")}
    res["rows"], res["multi_rows"], res["n_windows"] = [], [], len(windows)
    prev: dict[str, dict[int, tuple[np.ndarray, int]]] = {m: {} for m in names}
    seen: dict[str, set] = {m: set() for m in names}
    by_step: dict[int, list[dict]] = {}
    for w in windows:
        by_step.setdefault(w["time_step"], []).append(w)
    check = LightCheck(lm) if check_lights else None  # fed the motor vehicles (a cyclist's red is not the cars')
    motor = {tr.obstacle_id for tr in sc.tracks if tr.kind in VEHICLE_TYPES}
    hazards = HazardAges(lm)
    for ts in sorted(by_step):
        frame = round(ts * ratio)
        present, walkers = {}, {}
        for tr in sc.tracks:
            k = tr.index_of(ts)
            if k is not None:
                (walkers if tr.kind == "pedestrian" else present)[tr.obstacle_id] = (tr.xy[k], float(tr.yaw[k]),
                                                                                    float(tr.v[k]))
        pedestrians = {o: pedestrian_path(xy[0], xy[1], v * math.cos(yaw), v * math.sin(yaw), horizon, FRAME_DT, lm)
                       for o, (xy, yaw, v) in walkers.items()}
        phases = tuple(lt.phase(frame, FRAME_DT) for lt in lm.lights)
        if check is not None:  # a light whose phases the recorded traffic contradicts is passed on as GREEN
            phases = check.update(frame, FRAME_DT, {o: s[0] for o, s in present.items() if o in motor}, phases)
        light_ages, ped_ages = hazards.update(frame, phases, pedestrians, FRAME_DT)
        tracks = {}  # each present vehicle driving on at constant velocity (tracked state where there is one)
        for oid, (xy, yaw, v) in present.items():
            if (ts, oid) in own:
                x, y, yaw, v = tracked_state(own[(ts, oid)], frame)
                xy = np.array([x, y])
            tracks[oid] = cv_track(xy, yaw, v, horizon)
        for pred in predictors:
            m, new = pred.name, {}
            for w in by_step[ts]:
                aid = w["agent_id"]
                moving = {oid: _realign(prev[m][oid][0], frame - prev[m][oid][1], horizon)
                          if others == "predicted" and oid in prev[m] else track
                          for oid, track in tracks.items() if oid != aid}
                ctx = PredictContext(lanemap=lm, frame=frame, light_phases=phases, obstacles=obstacles, others=moving,
                                     others_pos={o: s[0].copy() for o, s in present.items() if o != aid}, dt=FRAME_DT,
                                     pedestrians=pedestrians, light_ages=light_ages, pedestrian_ages=ped_ages,
                                     agent_id=aid)
                p = pred.predict(w["history"], horizon, ctx)
                pts = np.asarray(p.points, dtype=float)
                if pts.shape != (horizon, 2):
                    raise ValueError(f"predictor {m!r} returned points of shape {pts.shape}; expected ({horizon}, 2)")
                new[aid] = (pts, frame)
                est = pts[w["steps"] - 1]
                res["errors"][m].append(np.linalg.norm(est - w["truth"], axis=1))
                res["steps"][m].append(w["steps"])
                res["modes"][m].append(mode_errors(p, w["steps"], w["truth"]))
                if p.modes is not None:
                    res["multi_rows"] += mode_rows(sc.benchmark_id, m, frame, aid, p, w["steps"], w["truth"])
                if p.policy_probs is not None:
                    res["probs"][m].append(np.asarray(p.policy_probs, dtype=float))
                if p.policy is not None:
                    res["chosen"][m].append(Policy(p.policy))
                if aid not in seen[m]:
                    seen[m].add(aid)
                    res["first"][m].append(pts)
                for s, (xp, yp), (xt, yt) in zip(w["steps"], est, w["truth"]):
                    res["rows"].append((sc.benchmark_id, m, frame, aid, int(s), round(s * FRAME_DT, 6),
                                        float(xp), float(yp), float(xt), float(yt)))
                if progress is not None:
                    progress.update(1)
            prev[m] = new
    res["lights"] = check.report() if check is not None else None
    return res


def summarize_windows(errors: list[np.ndarray], steps: list[np.ndarray], horizon: int, probs=(), chosen=(),
                      modes=()) -> dict:
    """One method's metrics over windows of variable horizon.

    RMSE against look-ahead (sqrt of the mean squared error over the windows reaching that step), ADE (mean
    over windows of the mean error over the window's compared steps), FDE (mean over windows of the error at
    its last compared step), miss rate (that error > MISS_THRESHOLD_M), the same FDE and miss rate over the
    windows reaching the full horizon, and for methods that output policy probabilities their mean
    distribution and the counts of the chosen policy; with `modes` (`mode_errors` items, `run_windows`) the
    multimodal metrics ("multimodal", `summarize_modes`; a window's end is its last compared step).
    """
    if not errors:
        return {"n_windows": 0}
    sq = np.zeros(horizon + 1)
    cnt = np.zeros(horizon + 1, dtype=int)
    for e, s in zip(errors, steps):
        np.add.at(sq, s, e**2)
        np.add.at(cnt, s, 1)
    fde = np.array([e[-1] for e in errors])
    full = np.array([s[-1] == horizon for s in steps])
    out = {
        "n_windows": len(errors),
        "n_full_horizon": int(full.sum()),
        "ade": float(np.mean([e.mean() for e in errors])),
        "fde": float(fde.mean()),
        "miss_rate": float(np.mean(fde > MISS_THRESHOLD_M)),
        "fde_full_horizon": float(fde[full].mean()) if full.any() else None,
        "miss_rate_full_horizon": float(np.mean(fde[full] > MISS_THRESHOLD_M)) if full.any() else None,
        "rmse_by_t": {f"{k * FRAME_DT:.1f}": float(math.sqrt(sq[k] / cnt[k])) for k in range(1, horizon + 1) if cnt[k]},
        "count_by_t": {f"{k * FRAME_DT:.1f}": int(cnt[k]) for k in range(1, horizon + 1) if cnt[k]},
    }
    if len(probs):
        mean = np.mean(np.stack(probs), axis=0)
        out["policy_mean_probs"] = {p.name: float(mean[p]) for p in Policy}
    if len(chosen):
        out["policy_counts"] = {p.name: int(sum(c == p for c in chosen)) for p in Policy}
    if len(modes):
        out["multimodal"] = summarize_modes(list(modes))
    return out


def trajectory_sanity(log: EpisodeLog, lanemap, method: str = "ours") -> dict:
    """Counts over `method`'s scored predictions of one episode: how many reverse (a predicted step of more than
    5 cm against the direction of the step before it) and how many leave the drivable area (a point outside
    every lane and junction polygon). The first step is not judged: a prediction starts at the tracked
    position, which may differ from the true one by the sensor noise."""
    n = reversing = off = 0
    for m, _f, _aid, pts in log.preds:
        if m != method:
            continue
        p = np.asarray(pts, dtype=float)
        steps = np.diff(p, axis=0)
        ref = steps[:-1] / np.maximum(np.linalg.norm(steps[:-1], axis=1, keepdims=True), 1e-9)
        n += 1
        reversing += bool((np.sum(steps[1:] * ref, axis=1) < -0.05).any())
        off += bool((~lanemap.inside_drivable(p)).any())
    return {"predictions": n, "reversing": reversing, "off_drivable": off}
