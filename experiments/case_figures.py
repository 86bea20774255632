"""The Fig. 5 set of one `trajpred reproduce` case as PNGs: look-ahead curves, ablations, instantaneous error,
minFDE at k = 1, 3, 6, the sensor view with projected predictions and the top view."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from experiments import figures as figs
from predictor import metrics
from predictor.evaluation import HORIZON, EpisodeLog
from predictor.registry import MAIN_METHODS
from sim.types import FIRST_PEDESTRIAN_ID, FRAME_DT, PLAYER_ID


def agent_positions(log: EpisodeLog, frame: int, which) -> np.ndarray:
    """(K, 2) [m] positions at `frame` of the agents whose id passes `which`."""
    pts = [tr[frame][:2] for aid, tr in log.tracks.items() if which(aid) and frame in tr]
    return np.array(pts).reshape(-1, 2)


def case_figures(out_dir: Path, name: str, title: str, logs: list[EpisodeLog], summary: dict, event: int | None,
                 column: dict | None = None) -> dict:
    """The Fig. 5 set of one case as PNGs; returns their paths relative to `out_dir`.

    When `column` is a dict it is filled with this case's panels for `figures.fig5_grid`.
    """
    column = {} if column is None else column
    column["title"] = title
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
        figs.save_png(figs.lookahead_figure(main, f"{title}: RMSE vs look-ahead"), out_dir / rel / "lookahead.png")
        files["lookahead"] = str(rel / "lookahead.png")
    multi = {m: r for m, r in summary.get("multimodal", {}).items() if m in MAIN_METHODS}
    if multi:
        column["multimodal"] = multi
        figs.save_png(figs.min_fde_figure(multi, f"{title}: minFDE_k"), out_dir / rel / "min_fde.png")
        files["min_fde"] = str(rel / "min_fde.png")
    if len(ablations) > 1:
        figs.save_png(figs.lookahead_figure(ablations, f"{title}: ablations"), out_dir / rel / "ablations.png")
        files["ablations"] = str(rel / "ablations.png")
    if summary["inst_series"]:
        ser = {m: (v["t"], v["err"]) for m, v in summary["inst_series"].items() if m in MAIN_METHODS}
        ev = event * FRAME_DT if event is not None else None
        win = (ev - 4.0, ev + 4.0) if ev is not None else None
        column.update(series=ser, event_t=ev, window=win)
        figs.save_png(
            figs.instantaneous_figure(ser, ev, win, f"{title}: instantaneous error"),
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
        figs.save_png(
            figs.sensor_figure(img, uv["past"], preds_uv, title=f"{title}, t = {f * FRAME_DT:.1f} s"),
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
                f"{title}, t = {f * FRAME_DT:.1f} s (top view)",
                obstacles=lg.media.get("obstacles", ()),
                vehicles=agent_positions(lg, f, lambda a: a != PLAYER_ID and a < FIRST_PEDESTRIAN_ID),
                pedestrians=agent_positions(lg, f, lambda a: a >= FIRST_PEDESTRIAN_ID),
            )
            figs.save_png(fig, out_dir / rel / "birdseye.png")
            files["birdseye"] = str(rel / "birdseye.png")
        files.update(video=lg.media["video"], rrd=lg.media["rrd"])
    return files
