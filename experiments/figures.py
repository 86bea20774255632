"""The paper's Fig. 5 set as matplotlib figures: sensor image with predictions, RMSE vs look-ahead, error over time."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from predictor.metrics import LookaheadStats  # noqa: E402

# The paper's colours (ours green, fitting red, RNN purple) plus the extra baselines and the ablations.
METHOD_COLORS: dict[str, str] = {
    "ours": "tab:green",
    "poly": "tab:red",
    "rnn": "tab:purple",
    "cv": "tab:gray",
    "ctrv": "tab:blue",
}
PAST_COLOR = "tab:orange"
TRUE_COLOR = "white"
ABLATION_COLORS: dict[str, str] = {
    "ours_no_policy": "tab:olive",
    "ours_no_opt": "tab:pink",
    "ours_no_static": "tab:brown",
    "ours_no_moving": "tab:cyan",
    "ours_no_context": "gold",
    "ours_no_nonholonomic": "black",
    "ours_finetuned": "darkgreen",
}
OBSTACLE_COLOR = "darkorange"


def method_color(method: str) -> str:
    """The plot colour of `method`: fixed for the five methods and the six ablations, grey otherwise."""
    return METHOD_COLORS.get(method) or ABLATION_COLORS.get(method, "0.4")


def _style(method: str) -> dict:
    return {"color": method_color(method), "ls": "-" if method in METHOD_COLORS else "--", "lw": 2.0 if method == "ours" else 1.4}


def draw_sensor(ax, image: np.ndarray, past_uv: np.ndarray, preds_uv: Mapping[str, np.ndarray],
                true_uv: np.ndarray | None = None, title: str = "", legend: bool = True) -> None:
    """Draw the sensor image with past observations and projected predictions into `ax` (see `sensor_figure`)."""
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"image has shape {img.shape}; expected (H, W, 3)")
    h, w = img.shape[:2]
    ax.imshow(img)
    if true_uv is not None and len(true_uv):
        ax.plot(true_uv[:, 0], true_uv[:, 1], ":", color=TRUE_COLOR, lw=1.5, label="ground truth")
    if len(past_uv):
        ax.plot(past_uv[:, 0], past_uv[:, 1], "o", color=PAST_COLOR, ms=3, label="past observations")
    for method, uv in preds_uv.items():
        if len(uv):
            ax.plot(uv[:, 0], uv[:, 1], marker=".", ms=3, **_style(method), label=method)
    ax.set_xlim(0, w)
    ax.set_ylim(h, 0)
    ax.set_axis_off()
    if legend:
        ax.legend(loc="lower right", fontsize=7, framealpha=0.6)
    if title:
        ax.set_title(title, fontsize=9)


def zoom_window(shape: tuple[int, ...], points: Sequence[np.ndarray], min_frac: float = 0.45,
                margin: float = 40.0) -> tuple[int, int, int, int]:
    """A crop (u0, v0, u1, v1) [px] of an image of `shape` around `points` with the image's aspect ratio.

    Args:
        shape: (H, W, ...) of the image.
        points: arrays (K, 2) [px] that should stay inside the crop.
        min_frac: the crop is at least this fraction of the image width.
        margin: extra pixels around the points.
    """
    h, w = shape[:2]
    pts = np.concatenate([np.asarray(p, dtype=float).reshape(-1, 2) for p in points] + [np.zeros((0, 2))])
    if len(pts) == 0:
        return 0, 0, w, h
    lo, hi = pts.min(axis=0) - margin, pts.max(axis=0) + margin
    cw = float(np.clip(max(hi[0] - lo[0], (hi[1] - lo[1]) * w / h, min_frac * w), 1, w))
    ch = cw * h / w
    cu, cv = (lo + hi) / 2
    u0 = int(round(np.clip(cu - cw / 2, 0, w - cw)))
    v0 = int(round(np.clip(cv - ch / 2, 0, h - ch)))
    return u0, v0, u0 + int(round(cw)), v0 + int(round(ch))


def sensor_figure(
    image: np.ndarray,
    past_uv: np.ndarray,
    preds_uv: Mapping[str, np.ndarray],
    true_uv: np.ndarray | None = None,
    title: str = "",
) -> Figure:
    """The observer's camera image with past observations and each method's projected prediction.

    Args:
        image: (H, W, 3) uint8 sensor image (already annotated with boxes, IDs and speeds).
        past_uv: (T, 2) [px] past observed positions, only the visible ones.
        preds_uv: method -> (K, 2) [px] projected predicted points (visible ones only).
        true_uv: (K, 2) [px] the positions that actually followed, or None.
        title: the axes title.

    Returns:
        The figure (the caller saves and closes it).
    """
    h, w = np.shape(image)[:2]
    fig, ax = plt.subplots(figsize=(w / 100, h / 100), dpi=100)
    draw_sensor(ax, image, past_uv, preds_uv, true_uv, title)
    fig.tight_layout(pad=0.2)
    return fig


def birdseye_figure(
    lines: Sequence[np.ndarray],
    past: np.ndarray,
    preds: Mapping[str, np.ndarray],
    true: np.ndarray | None = None,
    title: str = "",
    obstacles: Sequence[np.ndarray] = (),
    vehicles: np.ndarray | None = None,
    pedestrians: np.ndarray | None = None,
) -> Figure:
    """A top view in world metres: map polylines, obstacles, past positions, predictions and ground truth.

    Args:
        lines: map polylines, each (M, 2) [m] (lane boundaries).
        past: (T, 2) [m] observed positions.
        preds: method -> (H, 2) [m] predicted positions.
        true: (H, 2) [m] the positions that followed, or None.
        title: the axes title.
        obstacles: static obstacle footprints, each (K, 2) [m] (cones, barriers).
        vehicles: (V, 2) [m] other vehicles' current positions, or None.
        pedestrians: (P, 2) [m] pedestrians' current positions, or None.
    """
    fig, ax = plt.subplots(figsize=(6, 6), dpi=100)
    pts = [np.asarray(past)] + [np.asarray(p) for p in preds.values()]
    if true is not None:
        pts.append(np.asarray(true))
    allp = np.concatenate([p for p in pts if len(p)])
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    c, r = (lo + hi) / 2, max(float((hi - lo).max()) / 2 + 8.0, 15.0)
    for ln in lines:
        ax.plot(ln[:, 0], ln[:, 1], "-", color="0.6", lw=0.8)
    for ob in obstacles:
        ax.fill(ob[:, 0], ob[:, 1], color=OBSTACLE_COLOR, alpha=0.8, lw=0)
    if vehicles is not None and len(vehicles):
        ax.plot(vehicles[:, 0], vehicles[:, 1], "s", color="0.35", ms=6, label="other vehicles")
    if pedestrians is not None and len(pedestrians):
        ax.plot(pedestrians[:, 0], pedestrians[:, 1], "^", color="black", ms=7, label="pedestrians")
    if true is not None:
        ax.plot(true[:, 0], true[:, 1], "k:", lw=1.5, label="ground truth")
    ax.plot(past[:, 0], past[:, 1], "o", color=PAST_COLOR, ms=3, label="past observations")
    for method, p in preds.items():
        ax.plot(p[:, 0], p[:, 1], **_style(method), label=method)
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(fontsize=7)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return fig


def scene_figure(scenario, predictions: Mapping[str, Sequence[np.ndarray]] | None = None,
                 title: str | None = None) -> Figure:
    """A top view of a whole recorded scene: lanes (solid / broken bounds), stop lines, lights, every recorded
    track, and predictions.

    Args:
        scenario: a `sim.commonroad.CommonRoadScenario`.
        predictions: {method: [(H, 2) [m] world points, ...]}, in the method colours.
        title: figure title (default: the benchmark id).
    """
    from sim.types import BoundaryType

    lm = scenario.lanemap
    span = np.maximum(lm.bounds_max - lm.bounds_min, 1.0)
    w = 10.0
    fig = Figure(figsize=(w, float(np.clip(w * span[1] / span[0], 3.0, 14.0))), dpi=120)
    ax = fig.add_subplot(1, 1, 1)
    for poly in lm.lane_polygons:
        ax.fill(poly[:, 0], poly[:, 1], color="0.9", lw=0, zorder=0)
    styles = {BoundaryType.SOLID: dict(color="0.2", lw=1.0, ls="-"), BoundaryType.BROKEN: dict(color="0.45", lw=0.8, ls=(0, (4, 4)))}
    for bt, st in styles.items():
        for poly in lm.boundary_polylines(bt):
            ax.plot(poly[:, 0], poly[:, 1], zorder=1, **st)
    for sl in lm.stop_lines:
        ax.plot([sl.p0[0], sl.p1[0]], [sl.p0[1], sl.p1[1]], color="tab:red", lw=2.0, zorder=2)
    for lt in lm.lights:
        ax.plot(*lt.position, marker="s", color="k", ms=4, zorder=2)
    for tr in scenario.tracks:
        ax.plot(tr.xy[:, 0], tr.xy[:, 1], color=PAST_COLOR, lw=1.0, alpha=0.8, zorder=3)
        ax.plot(*tr.xy[0], marker="o", color=PAST_COLOR, ms=2.5, zorder=3)
    for method, paths in (predictions or {}).items():
        for i, pts in enumerate(paths):
            pts = np.asarray(pts, dtype=float).reshape(-1, 2)
            ax.plot(pts[:, 0], pts[:, 1], color=method_color(method), lw=1.2, zorder=4, label=method if i == 0 else None)
    ax.plot([], [], color=PAST_COLOR, label="recorded tracks")
    ax.legend(loc="best", fontsize=7)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title if title is not None else scenario.benchmark_id)
    fig.tight_layout()
    return fig


def draw_lookahead(ax, stats: Mapping[str, LookaheadStats], title: str = "", legend: bool = True) -> None:
    """Draw RMSE against look-ahead time per method, with the mean +- 1 std band, into `ax`."""
    for method, s in stats.items():
        st = _style(method)
        ax.plot(s.t_ahead, s.rmse, **st, label=f"{method} (n={s.count})")
        if method in METHOD_COLORS:
            ax.fill_between(s.t_ahead, np.maximum(s.mean - s.std, 0), s.mean + s.std, color=st["color"], alpha=0.12)
    ax.set_xlabel("look-ahead time [s]")
    ax.set_ylabel("RMSE [m]  (band: mean +- 1 std)")
    ax.set_xlim(0, float(max(s.t_ahead[-1] for s in stats.values())) if stats else 4.0)
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    if legend:
        ax.legend(fontsize=6, ncol=2)
    ax.set_title(title, fontsize=9)


def lookahead_figure(stats: Mapping[str, LookaheadStats], title: str = "") -> Figure:
    """RMSE against look-ahead time per method, with the +-1 std spread of the error as a band.

    Args:
        stats: method -> its look-ahead statistics.
        title: the axes title.
    """
    fig, ax = plt.subplots(figsize=(5, 3.4), dpi=100)
    draw_lookahead(ax, stats, title)
    fig.tight_layout()
    return fig


def draw_instantaneous(ax, series: Mapping[str, tuple[np.ndarray, np.ndarray]], event_t: float | None = None,
                       window: tuple[float, float] | None = None, title: str = "", legend: bool = True) -> None:
    """Draw the instantaneous average prediction error over time into `ax` (see `instantaneous_figure`)."""
    for method, (t, e) in series.items():
        order = np.argsort(t)
        ax.plot(np.asarray(t)[order], np.asarray(e)[order], **_style(method), label=method)
    if event_t is not None:
        ax.axvline(event_t, color="k", ls=":", lw=1, label="event")
    if window is not None:
        ax.set_xlim(*window)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("instantaneous avg. error [m]")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    if legend:
        ax.legend(fontsize=6, ncol=2)
    ax.set_title(title, fontsize=9)


def instantaneous_figure(
    series: Mapping[str, tuple[np.ndarray, np.ndarray]],
    event_t: float | None = None,
    window: tuple[float, float] | None = None,
    title: str = "",
) -> Figure:
    """The instantaneous average prediction error (mean over each prediction's horizon) over time.

    Args:
        series: method -> (t (N,) [s] prediction times, err (N,) [m] instantaneous errors).
        event_t: time of the event [s], drawn as a vertical line, or None.
        window: (t0, t1) [s] region of interest to show, or None for all.
        title: the axes title.
    """
    fig, ax = plt.subplots(figsize=(5, 3.4), dpi=100)
    draw_instantaneous(ax, series, event_t, window, title)
    fig.tight_layout()
    return fig


MODE_KS = (1, 3, 6)


def draw_min_fde(ax, multimodal: Mapping[str, Mapping], title: str = "", legend: bool = True) -> None:
    """Bars of minFDE_k (k = 1, 3, 6; lighter for larger k) per method into `ax`; `multimodal` is
    {method: `predictor.evaluation.summarize_modes` output}. minFDE_6 is the last, lightest bar of each."""
    names = [m for m, r in multimodal.items() if r.get("k6")]
    width = 0.8 / len(MODE_KS)
    for i, m in enumerate(names):
        for j, k in enumerate(MODE_KS):
            v = multimodal[m].get(f"k{k}", {}).get("min_fde")
            if v is not None:
                ax.bar(i + (j - 1) * width, v, width, color=method_color(m), alpha=1.0 - 0.3 * j,
                       label=f"minFDE_{k}" if i == 0 else None, edgecolor="k", linewidth=0.3)
        v6 = multimodal[m]["k6"].get("min_fde")
        if v6 is not None:
            ax.annotate(f"{v6:.1f}", (i + width, v6), ha="center", va="bottom", fontsize=6)
    ax.set_xticks(range(len(names)), names, rotation=30, fontsize=7)
    ax.set_ylabel("minFDE_k [m] (k = 1, 3, 6)")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3, axis="y")
    if legend and names:
        ax.legend(fontsize=6)
    ax.set_title(title, fontsize=9)


def min_fde_figure(multimodal: Mapping[str, Mapping], title: str = "") -> Figure:
    """minFDE at k = 1, 3, 6 per method (`draw_min_fde`) as a figure."""
    fig, ax = plt.subplots(figsize=(5, 3.4), dpi=100)
    draw_min_fde(ax, multimodal, title)
    fig.tight_layout()
    return fig


def fig5_grid(columns: Sequence[Mapping]) -> Figure:
    """The paper's Fig. 5 layout: one column per case; sensor image, RMSE vs look-ahead, instantaneous error,
    and a fourth row of minFDE_k bars where a column has "multimodal".

    Args:
        columns: per case a mapping with "title" and optionally "sensor" (kwargs of `draw_sensor` without
            ax), "stats" (for `draw_lookahead`), "series", "event_t", "window" (for `draw_instantaneous`)
            and "multimodal" (for `draw_min_fde`).
    """
    n = len(columns)
    if n == 0:
        raise ValueError("fig5_grid: columns is empty; expected at least one case")
    rows = 4 if any(col.get("multimodal") for col in columns) else 3
    fig, axes = plt.subplots(rows, n, figsize=(3.6 * n, 2.8 * rows), dpi=100, squeeze=False)
    for j, col in enumerate(columns):
        first = j == 0
        if col.get("sensor"):
            draw_sensor(axes[0, j], **col["sensor"], title=col["title"], legend=first)
        else:
            axes[0, j].set_axis_off()
            axes[0, j].set_title(col["title"], fontsize=9)
        if col.get("stats"):
            draw_lookahead(axes[1, j], col["stats"], legend=first)
        else:
            axes[1, j].set_axis_off()
        if col.get("series"):
            draw_instantaneous(axes[2, j], col["series"], col.get("event_t"), col.get("window"), legend=first)
        else:
            axes[2, j].set_axis_off()
        if rows == 4:
            if col.get("multimodal"):
                draw_min_fde(axes[3, j], col["multimodal"], legend=first)
            else:
                axes[3, j].set_axis_off()
    fig.tight_layout()
    return fig


def close(fig: Figure) -> None:
    """Release a figure's memory."""
    plt.close(fig)


def save_png(fig: Figure, path) -> None:
    """Write `fig` as a PNG at `path` atomically and release it."""
    import io

    from experiments.io import atomic_write_bytes

    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    close(fig)
    atomic_write_bytes(path, buf.getvalue())


def rgb255(color: str) -> tuple[int, int, int]:
    """A matplotlib colour name as an (R, G, B) 0-255 tuple (for cv2 drawing on RGB images)."""
    r, g, b = matplotlib.colors.to_rgb(color)
    return (int(round(255 * r)), int(round(255 * g)), int(round(255 * b)))
