"""The media of `trajpred drive`: observer (chase or observer camera) and bird's-eye videos and a rerun recording
with the past observations and every method's live predictions drawn, ours with every mode by probability.

`DriveMedia` is the per-frame callback (`media(snapshot, world, predictions)`, as `LiveScoring` calls it);
drawing is `prediction_paths` (what to draw) and `draw_paths` (polylines blended by opacity).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from experiments import figures as figs
from experiments.media import FrameMedia, _focus, annotate, caption, image_boxes
from sim.types import OBSERVER_ID, PLAYER_ID, Policy

PAST_S = 4.0  # [s] of past observations drawn
MIN_ALPHA = 0.15  # opacity of the least probable mode drawn
PATH_Z = 0.3  # [m] height at which ground paths are projected into a camera image
BIRDSEYE_M = 60.0  # [m] ground spanned by the bird's-eye image height


def prediction_paths(predictions: dict | None) -> list[tuple[int, str, np.ndarray, float]]:
    """What to draw of one round: (agent_id, method, points (H, 2) [m], opacity) per path.

    Every method's top-1 prediction is opaque; its modes (`mode_list`: ours', and any method's with modes) are
    drawn too when there are several, each with opacity by its probability (at least MIN_ALPHA).
    """
    out = []
    for aid, by_method in sorted((predictions or {}).items()):
        for m, pred in by_method.items():
            modes = mode_list(pred)
            if len(modes) > 1:
                for prob, pts in modes:
                    out.append((aid, f"{m}_mode", pts, float(np.clip(prob, MIN_ALPHA, 1.0))))
            out.append((aid, m, np.asarray(pred.points, dtype=float), 1.0))
    return out


def mode_list(pred) -> list[tuple[float, np.ndarray]]:
    """(probability, points (H, 2) [m]) of each mode of a prediction: its `modes` (`predictor.base.Modes`) when
    set, else the `info["modes"]` (policy, probability, points) list, else none."""
    modes = getattr(pred, "modes", None)
    if modes is not None:
        return [(float(p), np.asarray(pts, dtype=float)) for p, pts in zip(modes.probs, modes.points)]
    return [(float(p), np.asarray(pts, dtype=float).reshape(-1, 2)) for _, p, pts in pred.info.get("modes") or ()]


def path_colour(method: str) -> tuple[int, int, int]:
    """RGB colour of a method's path (a mode of a method has the method's colour)."""
    if method == "past":
        return figs.rgb255(figs.PAST_COLOR)
    return figs.rgb255(figs.method_color(method.removesuffix("_mode")))


def draw_paths(img: np.ndarray, paths: list[tuple[np.ndarray, tuple[int, int, int], float]], thickness: int = 3
               ) -> np.ndarray:
    """`img` with each (uv (N, 2) [px], RGB, opacity) polyline drawn, blended by opacity (grouped to 0.05);
    opaque paths (top-1 predictions, pasts) `thickness` px wide, the translucent modes 1 px thinner."""
    out = np.ascontiguousarray(img.copy())
    groups: dict[float, list] = {}
    for uv, colour, alpha in paths:
        if len(uv) > 1:
            groups.setdefault(round(alpha * 20) / 20, []).append((uv, colour))
    for alpha in sorted(groups):
        layer = out.copy() if alpha < 1.0 else out
        for uv, colour in groups[alpha]:
            width = thickness if alpha >= 1.0 else max(1, thickness - 1)
            cv2.polylines(layer, [np.round(uv).astype(np.int32)], False, colour, width, cv2.LINE_AA)
        if alpha < 1.0:
            out = cv2.addWeighted(layer, alpha, out, 1.0 - alpha, 0.0)
    return out


def legend(img: np.ndarray, methods: list[str]) -> np.ndarray:
    """`img` with a one-line legend (past and each method in its colour), bottom left."""
    out = np.ascontiguousarray(img.copy())
    x, y = 6, out.shape[0] - 8
    for m in ["past", *methods]:
        (tw, th), _ = cv2.getTextSize(m, cv2.FONT_HERSHEY_SIMPLEX, 0.45, 1)
        cv2.rectangle(out, (x - 2, y - th - 3), (x + tw + 2, y + 3), (0, 0, 0), -1)
        cv2.putText(out, m, (x, y), cv2.FONT_HERSHEY_SIMPLEX, 0.45, path_colour(m), 1, cv2.LINE_AA)
        x += tw + 10
    return out


class DriveMedia(FrameMedia):
    """The drive's frames: the main view (`camera` "chase": behind the player; "observer": the observer car's
    camera) and the bird's-eye view, each with boxes, the past PAST_S of every predicted vehicle and every
    prediction; `inset` puts a small bird's-eye view into the main view. The rerun recording gets the
    predictions as line strips (`predictions/<method>/<agent>`), the policy probabilities as scalar series
    (`policy/<agent>/<POLICY>`) and the red-light warnings as text events (`warnings`).

    Args:
        log: the drive's `EpisodeLog` (ground-truth tracks for the past), or None.
        camera: "chase" or "observer".
        inset: draw the bird's-eye inset into the main view.
        (the rest as `FrameMedia`.)
    """

    def __init__(self, out_dir: Path, title: str, video: bool, rerun: bool, width: int, height: int,
                 camera: str = "chase", inset: bool = False, log=None) -> None:
        from sim.render import CAMERAS

        if camera not in CAMERAS:
            raise ValueError(f"--camera = {camera!r}; expected one of {list(CAMERAS)}")
        super().__init__(out_dir, None, title, video, rerun, width, height, birdseye_extent_m=BIRDSEYE_M)
        self.camera, self.inset, self.log = camera, inset, log
        self.live = None  # the LiveRun whose warnings are shown (set by the caller)
        self._methods: list[str] = []

    def _warnings(self) -> list:
        online = getattr(self.live, "online", None)
        return list(online.last_warnings) if online is not None else []

    def _past(self, aid: int, frame: int) -> np.ndarray:
        tr = (self.log.tracks if self.log is not None else {}).get(aid, {})
        n = int(round(PAST_S * 10))
        return np.array([tr[k][:2] for k in range(frame - n + 1, frame + 1) if k in tr]).reshape(-1, 2)

    def _overlay(self, world, camera: str, snap, paths: list) -> list:
        """The paths projected into `camera`'s image (one projection call): (uv, colour, opacity) each."""
        if not paths:
            return []
        pts = np.concatenate([p for _, _, p, _ in paths])
        uv, vis = self.renderer.project(world, np.c_[pts, np.full(len(pts), PATH_Z)], camera)
        out, k = [], 0
        for _, m, p, alpha in paths:
            sl = slice(k, k + len(p))
            out.append((uv[sl][vis[sl]], path_colour(m), alpha))
            k += len(p)
        return out

    def images(self, snap, world, predictions: dict | None = None) -> dict[str, np.ndarray]:
        """The main view and the bird's-eye view of one frame, with boxes, pasts, predictions and captions."""
        r, f = self.renderer, snap.frame
        size = (self.width, self.height)
        paths = [(aid, "past", self._past(aid, f), 1.0) for aid in sorted(predictions or {})]
        paths += prediction_paths(predictions)
        self._methods = list(dict.fromkeys([*self._methods, *(m for m in _methods(predictions))]))
        if self.camera == "chase" and any(a.agent_id == PLAYER_ID for a in snap.agents):
            me = snap.agent(PLAYER_ID)
            main = r.chase(world, (me.x, me.y, me.yaw), seg=True)
            cam = "chase"
        else:
            main, cam = r.observer(world, seg=True), "observer"
        boxes = image_boxes(snap, lambda p: r.project(world, p, cam), size, exclude=(OBSERVER_ID,), seg_agents=main.seg)
        main_img = draw_paths(annotate(main.rgb, boxes), self._overlay(world, cam, snap, paths))
        centre = _focus(snap)
        bird = r.birdseye(world, center=centre, extent_m=self.extent).rgb
        bird_boxes = image_boxes(snap, lambda p: r.project(world, p, "birdseye"), size, eye=centre,
                                 max_range=self.extent)
        bird_img = draw_paths(annotate(bird, bird_boxes), self._overlay(world, "birdseye", snap, paths))
        text = f"{self.title}  frame {f}  t = {snap.time_s:.1f} s"
        warn = self._warnings()
        if warn:
            text += "  RED-LIGHT WARNING: " + ", ".join(sorted({f"car {w.agent_id}" for w in warn}))
        if self.inset:
            main_img = _inset(main_img, bird_img)
        return {"observer": caption(legend(main_img, self._methods), text),
                "birdseye": caption(legend(bird_img, self._methods), text)}

    def log_extra(self, snap, predictions: dict | None) -> None:
        """Predictions as line strips, policy probabilities as scalars, warnings as text events."""
        import rerun as rr

        rec = self.recorder.rec
        rec.log("predictions", rr.Clear(recursive=True))
        strips: dict[tuple[str, int], list] = {}
        for aid, m, pts, alpha in prediction_paths(predictions):
            strips.setdefault((m, aid), []).append((pts, (*path_colour(m), int(round(255 * alpha)))))
        for (m, aid), items in strips.items():
            rec.log(f"predictions/{m}/{aid}", rr.LineStrips2D([p for p, _ in items], colors=[c for _, c in items],
                                                             radii=0.1 if m.endswith("_mode") else 0.15))
        for aid, by_method in (predictions or {}).items():
            ours = by_method.get("ours")
            if ours is not None and ours.policy_probs is not None:
                for pol, p in zip(Policy, ours.policy_probs):
                    rec.log(f"policy/{aid}/{pol.name}", rr.Scalars([float(p)]))
        for w in self._warnings():
            rec.log("warnings", rr.TextLog(f"red-light warning ({w.method}): car {w.agent_id}, {w.distance:.1f} m "
                                           f"before stop line {w.stop_id}, {w.speed:.1f} m/s", level="WARN"))


def _methods(predictions: dict | None) -> list[str]:
    return list(dict.fromkeys(m for by in (predictions or {}).values() for m in by))


def _inset(main: np.ndarray, bird: np.ndarray, scale: float = 1 / 3) -> np.ndarray:
    """`main` with `bird` scaled by `scale` in its top-right corner, framed."""
    h, w = main.shape[:2]
    iw, ih = max(int(w * scale), 8), max(int(h * scale), 8)
    small = cv2.resize(bird, (iw, ih), interpolation=cv2.INTER_AREA)
    out = np.ascontiguousarray(main.copy())
    x0, y0 = w - iw - 4, 4
    out[y0:y0 + ih, x0:x0 + iw] = small
    cv2.rectangle(out, (x0 - 1, y0 - 1), (x0 + iw, y0 + ih), (255, 255, 255), 1)
    return out
