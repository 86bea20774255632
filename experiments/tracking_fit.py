"""Fit the tracking front end's process noise on SIMULATED episodes (never on real recordings).

    trajpred collect --episodes 12 --workers 1 --seconds 60 --seed 11 --out /tmp/trk/sim
    python -m experiments.tracking_fit /tmp/trk/sim

Every car track of the episodes is cut into 20 s segments (at most `--segments`, spread evenly); detections
are simulated with `predictor.tracking.SENSOR_NOISE` and the densities chosen by maximum likelihood
(`predictor.tracking.fit_noise`). Then the fitted tracker and plain finite differences are scored against the
simulator's true speed, acceleration, yaw rate and yaw on fresh noise (another seed), over the last row of
2 s histories (what a predictor sees) and over whole segments.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np

from predictor.dataset import episode_paths, load_episode
from predictor.tracking import SENSOR_NOISE, TrackerParams, fit_noise, noisy_detections, smooth_track
from sim.types import FRAME_DT

SEGMENT_S = 20.0  # [s]
HISTORY_S = 2.0  # [s]


def segments(data_dir: str, max_segments: int) -> list[dict]:
    """True car tracks (t, xy, yaw, v, yaw_rate, accel) of the episodes, cut into SEGMENT_S pieces."""
    out = []
    n = round(SEGMENT_S / FRAME_DT)
    for path in episode_paths(data_dir):
        ep = load_episode(path)
        cols = {k: np.asarray(ep.columns[k]) for k in ("agent_id", "kind", "frame", "x", "y", "yaw", "speed", "yaw_rate", "accel")}
        for aid in np.unique(cols["agent_id"][cols["kind"] != 3]):
            rows = np.flatnonzero(cols["agent_id"] == aid)
            rows = rows[np.argsort(cols["frame"][rows])]
            for s in range(0, len(rows) - n + 1, n):
                r = rows[s:s + n]
                if np.any(np.diff(cols["frame"][r]) != 1):
                    continue
                out.append({"t": cols["frame"][r] * FRAME_DT, "xy": np.column_stack([cols["x"][r], cols["y"][r]]),
                            "yaw": np.unwrap(cols["yaw"][r]), "v": cols["speed"][r], "yaw_rate": cols["yaw_rate"][r],
                            "accel": cols["accel"][r]})
    if len(out) > max_segments:
        out = [out[i] for i in np.linspace(0, len(out) - 1, max_segments).round().astype(int)]
    return out


def _finite_diff(t, z, h):
    """Finite-difference estimates from the detections (missed rows interpolated)."""
    ok = np.isfinite(z[:, 0])
    zi = np.column_stack([np.interp(t, t[ok], z[ok, 0]), np.interp(t, t[ok], z[ok, 1])])
    hi = np.interp(t, t[ok], np.unwrap(h[ok]))
    vel = np.gradient(zi, t, axis=0)
    v = np.linalg.norm(vel, axis=1)
    return hi, v, np.gradient(hi, t), np.gradient(v, t)


def score(segs: list[dict], params: TrackerParams, seed: int) -> dict:
    """RMSE of yaw [deg], speed, yaw rate [deg/s], acceleration: tracker vs finite differences."""
    rng = np.random.default_rng(seed)
    n_hist = round(HISTORY_S / FRAME_DT)
    errs = {m: {q: [] for q in ("yaw", "v", "yaw_rate", "accel")} for m in ("tracker_end", "fd_end", "tracker_all", "fd_all")}
    for sg in segs:
        z, h = noisy_detections(sg["xy"], sg["yaw"], rng)
        est = smooth_track(sg["t"], z, h, params=params)
        fd = _finite_diff(sg["t"], z, h)
        truth = (sg["yaw"], sg["v"], sg["yaw_rate"], sg["accel"])
        for q, a, b, tr in zip(("yaw", "v", "yaw_rate", "accel"), (est.yaw, est.v, est.yaw_rate, est.accel), fd, truth):
            d = a - tr if q != "yaw" else np.remainder(a - tr + math.pi, 2 * math.pi) - math.pi
            errs["tracker_all"][q].append(d)
            errs["fd_all"][q].append(b - tr if q != "yaw" else np.remainder(b - tr + math.pi, 2 * math.pi) - math.pi)
        for end in range(n_hist, len(sg["t"]), n_hist):  # causal: the history window ending at `end`
            w = slice(end - n_hist, end)
            if not np.isfinite(z[w][:, 0]).sum() >= 2:
                continue
            e = smooth_track(sg["t"][w], z[w], h[w], params=params)
            f = _finite_diff(sg["t"][w], z[w], h[w])
            for i, (q, tr) in enumerate(zip(("yaw", "v", "yaw_rate", "accel"), truth)):
                a = (e.yaw, e.v, e.yaw_rate, e.accel)[i][-1] - tr[end - 1]
                b = f[i][-1] - tr[end - 1]
                if q == "yaw":
                    a, b = (math.remainder(x, 2 * math.pi) for x in (a, b))
                errs["tracker_end"][q].append(np.array([a]))
                errs["fd_end"][q].append(np.array([b]))
    out = {}
    for m, qs in errs.items():
        out[m] = {}
        for q, lst in qs.items():
            r = float(np.sqrt(np.mean(np.concatenate(lst) ** 2)))
            out[m][q] = math.degrees(r) if q in ("yaw", "yaw_rate") else r
    return out


def main(argv: list[str] | None = None) -> int:
    """Fit and report (JSON on stdout)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("data", help="folder of simulated episodes (trajpred collect)")
    p.add_argument("--segments", type=int, default=40, help="at most this many 20 s segments (default 40)")
    p.add_argument("--seed", type=int, default=0, help="detection-noise seed of the fit (default 0)")
    args = p.parse_args(argv)
    segs = segments(args.data, args.segments)
    if not segs:
        print(f"{args.data}: no 20 s car track in the episodes; expected trajpred collect output", file=sys.stderr)
        return 2
    jerk, yaw_acc, table = fit_noise([(s["t"], s["xy"], s["yaw"]) for s in segs], seed=args.seed)
    params = TrackerParams(pos_sigma=SENSOR_NOISE.pos_sigma, heading_sigma=SENSOR_NOISE.heading_sigma,
                           jerk_psd=jerk, yaw_acc_psd=yaw_acc)
    res = {"segments": len(segs), "jerk_psd": jerk, "yaw_acc_psd": yaw_acc, "grid": table,
           "validation_rmse (yaw deg, v m/s, yaw_rate deg/s, accel m/s^2)": score(segs, params, args.seed + 1)}
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
