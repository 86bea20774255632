"""Episode datasets (npz, see ARCHITECTURE.md) into training samples: sliding windows, labels, local futures."""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from predictor.features import CONTEXT_FEATURES, N_KIN, map_contexts, to_local, window_features
from predictor.track_filter import filter_track
from predictor.tracking import SensorNoise, noisy_detections
from sim.types import FRAME_DT, Policy

LANE_D = CONTEXT_FEATURES.index("lane_d")  # column of the lateral lane offset in a map context row

if TYPE_CHECKING:
    from sim.lanemap import LaneMap

T_PRED = 40  # frames of future targets (4 s)
COLUMNS = ("frame", "agent_id", "kind", "x", "y", "yaw", "speed", "yaw_rate", "accel", "steer", "lane_id", "label")
KIND_PEDESTRIAN = 3

LanemapFn = Callable[[dict], "LaneMap | None"]


@dataclass(frozen=True)
class Episode:
    """One recorded episode: the per-row columns (R,) sorted by agent then frame, and its meta dict."""

    columns: dict  # name -> (R,) array, names as COLUMNS
    meta: dict
    name: str = ""


@dataclass(frozen=True)
class Samples:
    """Sliding-window samples of many tracks.

    Attributes:
        features: (N, T_obs, F) float32 from `window_features` (F = 7, or 7 + 8 with map context).
        labels: (N,) int64 Policy of the window's last frame.
        futures: (N, T_pred, 2) float32 [m] next positions in the frame of the window's last pose.
        episode: (N,) int index of the episode in the loaded list.
        agent: (N,) int agent id.
        frame: (N,) int frame of the window's last row.
        lane: (N,) int lane id at that frame (-1 off lane).
        has_context: whether features carry the map context columns.
    """

    features: np.ndarray
    labels: np.ndarray
    futures: np.ndarray
    episode: np.ndarray
    agent: np.ndarray
    frame: np.ndarray
    lane: np.ndarray
    has_context: bool

    def __len__(self) -> int:
        return len(self.labels)

    def kinematic_only(self) -> Samples:
        """The same samples without the map-context feature columns."""
        return Samples(self.features[..., :N_KIN], self.labels, self.futures, self.episode, self.agent,
                       self.frame, self.lane, False)


def episode_from_arrays(arrays: dict, name: str = "") -> Episode:
    """Check and wrap the arrays of one episode file; ValueError names the episode and the column."""
    missing = [c for c in (*COLUMNS, "meta") if c not in arrays]
    if missing:
        raise ValueError(f"episode {name!r}: missing arrays {missing}; expected {list(COLUMNS) + ['meta']}")
    cols = {c: np.asarray(arrays[c]) for c in COLUMNS}
    n = len(cols["frame"])
    for c, v in cols.items():
        if v.shape != (n,):
            raise ValueError(f"episode {name!r}: column {c!r} has shape {v.shape}; expected ({n},)")
    try:
        meta = json.loads(str(np.asarray(arrays["meta"])))
    except json.JSONDecodeError as exc:
        raise ValueError(f"episode {name!r}: meta is not valid JSON ({exc})") from None
    return Episode(cols, meta, name)


def load_episode(path: str | Path) -> Episode:
    """Read one `episode_*.npz` (read only; no pickles)."""
    p = Path(path)
    try:
        with np.load(p, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise ValueError(f"{p}: not a readable episode npz ({exc})") from None
    return episode_from_arrays(arrays, str(p))


def episode_paths(data_dir: str | Path) -> list[Path]:
    """Sorted `episode_*.npz` files of a directory; FileNotFoundError when there are none."""
    paths = sorted(Path(data_dir).glob("episode_*.npz"))
    if not paths:
        raise FileNotFoundError(f"no episode_*.npz files in {data_dir}")
    return paths


def split_episodes(items: Sequence, val_fraction: float, seed: int) -> tuple[list, list]:
    """Deterministic split of episodes into (train, val); at least one of each when there are two or more."""
    if not 0.0 < val_fraction < 1.0:
        raise ValueError(f"val_fraction = {val_fraction!r}; expected a number in (0, 1)")
    n = len(items)
    if n < 2:
        raise ValueError(f"{n} episode(s); expected at least 2 to split train/validation by episode")
    order = np.random.default_rng(seed).permutation(n)
    n_val = min(n - 1, max(1, round(val_fraction * n)))
    val = set(order[:n_val].tolist())
    return [items[i] for i in range(n) if i not in val], [items[i] for i in sorted(val)]


def _tracks(ep: Episode) -> list[np.ndarray]:
    """Row indices of each contiguous (consecutive-frame) vehicle track with labels, pedestrians skipped."""
    c = ep.columns
    order = np.lexsort((c["frame"], c["agent_id"]))
    out = []
    for aid in np.unique(c["agent_id"]):
        rows = order[c["agent_id"][order] == aid]
        if c["kind"][rows[0]] == KIND_PEDESTRIAN:
            continue
        breaks = np.flatnonzero(np.diff(c["frame"][rows]) != 1) + 1
        out.extend(r for r in np.split(rows, breaks) if len(r) > 0)
    return out


def build_samples(
    episodes: Sequence[Episode],
    t_obs: int = 40,
    t_pred: int = T_PRED,
    stride: int = 1,
    lanemap_fn: LanemapFn | None = None,
    sensor: SensorNoise | None = None,
    noise_seed: int = 0,
    sensor_periods: Sequence[int] = (1,),
    lane_offset_sigma: float = 0.0,
) -> Samples:
    """Sliding windows of every vehicle track whose last frame is labelled and whose future is recorded.

    Args:
        episodes: loaded episodes.
        t_obs: frames per observation window.
        t_pred: frames of future positions per sample.
        stride: step between window ends, in frames.
        lanemap_fn: meta dict -> LaneMap (or None); with a map, features carry the map context.
        sensor: when given, the histories are what the online predictor sees: detections with this noise
            (seeded by `noise_seed`, the episode and the track) through the tracking filter
            (`predictor.track_filter`); the futures stay the true positions.
        sensor_periods: time-step augmentation (with `sensor`): each track is detected every k frames, k drawn
            from these (e.g. (1, 1, 2, 5): 0.1 s, or 0.2 s / 0.5 s as in real recordings), the filter predicting
            the frames between; the histories stay at 0.1 s, as the online predictor and evaluate-real give them.
        lane_offset_sigma: [m] map-offset augmentation (with a map): each window's `lane_d` context gets a constant
            offset drawn from N(0, sigma^2), seeded like the sensor noise. The scripted drivers hold the lane
            centre within 0.1 m (median); real drivers keep their own line in the lane and real maps are
            registered to the road within decimetres, so a steady offset must not read as a lane change.

    Returns:
        The samples, in episode/track/frame order.
    """
    if t_obs < 2 or stride < 1 or t_pred < 1:
        raise ValueError(f"t_obs = {t_obs}, t_pred = {t_pred}, stride = {stride}; expected t_obs >= 2, others >= 1")
    if not (0.0 <= lane_offset_sigma < 2.0):
        raise ValueError(f"lane_offset_sigma = {lane_offset_sigma!r}; expected a lateral offset in [0, 2) [m]")
    maps = [lanemap_fn(ep.meta) if lanemap_fn is not None else None for ep in episodes]
    use_ctx = len(episodes) > 0 and all(m is not None for m in maps)
    feats, labels, futs, epi, agent, frame, lane = [], [], [], [], [], [], []
    for e, ep in enumerate(episodes):
        c = ep.columns
        for rows in _tracks(ep):
            hist = np.stack([c["x"][rows], c["y"][rows], c["yaw"][rows], c["speed"][rows]], axis=1).astype(float)
            true_xy = hist[:, :2]
            if sensor is not None:
                rng = np.random.default_rng([noise_seed, e, int(c["agent_id"][rows[0]]), int(c["frame"][rows[0]])])
                z, hd = noisy_detections(hist[:, :2], hist[:, 2], rng, sensor)
                period = int(sensor_periods[int(rng.integers(len(sensor_periods)))] if len(sensor_periods) > 1
                             else sensor_periods[0])
                if period > 1:  # a slower sensor: only every period-th frame is detected
                    off = np.arange(len(z)) % period != 0
                    z[off], hd[off] = np.nan, np.nan
                hist = filter_track(z, hd, FRAME_DT)
            lab = c["label"][rows]
            ends = np.arange(t_obs - 1, len(rows) - t_pred, stride)
            ends = ends[lab[ends] >= 0]
            if len(ends) == 0:
                continue
            wins = np.stack([hist[i - t_obs + 1 : i + 1] for i in ends])
            ctx = map_contexts(maps[e], wins[:, -1, :3]) if use_ctx else None
            if ctx is not None and lane_offset_sigma > 0:
                off = np.random.default_rng([noise_seed, e, int(c["agent_id"][rows[0]]), int(c["frame"][rows[0]]), 1])
                ctx[:, LANE_D] += off.normal(0.0, lane_offset_sigma, len(ctx))
            feats.append(window_features(wins, ctx))
            fut = np.stack([true_xy[i + 1 : i + 1 + t_pred] for i in ends])
            futs.append(np.stack([to_local(f, w[-1, :3]) for f, w in zip(fut, wins)]).astype(np.float32))
            labels.append(lab[ends])
            epi.append(np.full(len(ends), e))
            agent.append(c["agent_id"][rows[ends]])
            frame.append(c["frame"][rows[ends]])
            lane.append(c["lane_id"][rows[ends]])
    n_f = N_KIN + (8 if use_ctx else 0)
    if not labels:
        return Samples(np.zeros((0, t_obs, n_f), np.float32), np.zeros(0, np.int64), np.zeros((0, t_pred, 2), np.float32),
                       *(np.zeros(0, np.int64) for _ in range(4)), use_ctx)
    return Samples(
        np.concatenate(feats), np.concatenate(labels).astype(np.int64), np.concatenate(futs),
        *(np.concatenate(v).astype(np.int64) for v in (epi, agent, frame, lane)), use_ctx,
    )


def synthetic_episode(seed: int, n_agents: int = 6, n_frames: int = 160, label_lookahead: int = 5,
                      noise: float = 0.02) -> dict:
    """Arrays of a synthetic episode (episode npz layout) for tests and smoke runs, no simulator needed.

    Each car cruises, then performs one maneuver drawn at random: straight on (FORWARD), a 90 deg
    turn after slowing down (TURN_LEFT/RIGHT), a 3.5 m sinusoidal lateral shift (LANE_CHANGE_*) or a
    deceleration to a stop (YIELD). A frame is labelled with the maneuver when it overlaps the next
    `label_lookahead` frames, else FORWARD; the last 40 frames are -1. lane_id switches 0 -> 1 when a
    turn begins and half-way through a lane change. One pedestrian (label -1) is included.
    """
    rng = np.random.default_rng(seed)
    dt = FRAME_DT
    rows: dict[str, list] = {k: [] for k in COLUMNS}
    for aid in [0, *range(2, n_agents + 1), 100]:
        pol = Policy(int(rng.integers(0, 6)))
        v0 = rng.uniform(6.0, 12.0)
        m0 = int(rng.integers(40, 70))
        v = np.full(n_frames, v0)
        w = np.zeros(n_frames)
        m1 = m0
        lane = np.zeros(n_frames, int)
        if pol in (Policy.TURN_LEFT, Policy.TURN_RIGHT):
            vt = rng.uniform(4.0, 7.0)
            v[m0 - 20 : m0] = np.linspace(v0, vt, 20)
            v[m0:] = vt
            rate = vt / rng.uniform(8.0, 15.0) * (1 if pol == Policy.TURN_LEFT else -1)
            m1 = m0 + int(round(np.pi / 2 / abs(rate) / dt))
            w[m0:m1] = rate
            lane[m0:] = 1
        elif pol in (Policy.LANE_CHANGE_LEFT, Policy.LANE_CHANGE_RIGHT):
            dur = int(rng.integers(30, 45))
            m1 = m0 + dur
            tau = np.arange(dur + 1) / dur
            side = 1 if pol == Policy.LANE_CHANGE_LEFT else -1
            psi = np.arctan(side * 3.5 * np.pi / (2 * v0 * dur * dt) * np.sin(np.pi * tau))
            w[m0:m1] = np.diff(psi) / dt
            lane[m0 + dur // 2 :] = 1
        elif pol == Policy.YIELD:
            a = rng.uniform(1.5, 3.0)
            k = np.arange(n_frames - m0)
            v[m0:] = np.maximum(v0 - a * k * dt, 0.0)
            m1 = n_frames
        x, y, yaw = rng.uniform(-100, 100), rng.uniform(-100, 100), rng.uniform(-np.pi, np.pi)
        xs, ys, yaws = np.empty(n_frames), np.empty(n_frames), np.empty(n_frames)
        for k in range(n_frames):
            xs[k], ys[k], yaws[k] = x, y, yaw
            x += v[k] * np.cos(yaw) * dt
            y += v[k] * np.sin(yaw) * dt
            yaw += w[k] * dt
        f = np.arange(n_frames)
        hit = (np.minimum(f + label_lookahead, n_frames) >= m0) & (f < m1) if pol != Policy.FORWARD else f < 0
        label = np.where(hit, int(pol), int(Policy.FORWARD))
        label[n_frames - 40 :] = -1
        kind = 0 if aid == 0 else (3 if aid >= 100 else 2)
        if kind == 3:
            label[:] = -1
        acc = np.gradient(v, dt)
        cols = {
            "frame": f, "agent_id": np.full(n_frames, aid), "kind": np.full(n_frames, kind),
            "x": xs + rng.normal(0, noise, n_frames), "y": ys + rng.normal(0, noise, n_frames),
            "yaw": yaws + rng.normal(0, noise / 4, n_frames), "speed": v, "yaw_rate": w, "accel": acc,
            "steer": np.arctan(2.7 * w / np.maximum(v, 0.1)), "lane_id": lane, "label": label,
        }
        for k2 in COLUMNS:
            rows[k2].append(cols[k2])
    out = {k: np.concatenate(vs) for k, vs in rows.items()}
    for k in ("frame", "agent_id", "kind", "lane_id", "label"):
        out[k] = out[k].astype(np.int64)
    out["light_phases"] = np.zeros((n_frames, 0), np.int64)
    out["meta"] = np.array(json.dumps({"schema_version": 1, "scenario": "synthetic", "seed": seed,
                                       "town_seed": None, "map": "none", "frame_dt": dt}))
    return out


def scenario_lanemap_fn() -> LanemapFn:
    """meta -> LaneMap through `sim.scenario.scenario_map`, cached per (scenario, seed, town_seed, map)."""
    from sim.scenario import scenario_map

    cache: dict[str, LaneMap] = {}

    def fn(meta: dict) -> LaneMap:
        key = json.dumps({k: meta.get(k) for k in ("scenario", "seed", "town_seed", "map")}, sort_keys=True)
        if key not in cache:
            cache[key] = scenario_map(meta)
        return cache[key]

    return fn
