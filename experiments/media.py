"""Viewing: annotated observer frames (2-D boxes, IDs, speeds), bird's-eye frames and a rerun (.rrd) recorder."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from experiments.io import AtomicVideoWriter
from sim.car import CarParams
from sim.lanemap import LaneMap
from sim.types import FRAME_DT, OBSERVER_ID, PLAYER_ID, AgentKind, AgentState, BoundaryType, Snapshot

_WHEELBASE = CarParams().wheelbase  # [m] reported poses are rear-axle centres
BOX_COLOUR = (255, 40, 40)  # RGB
PLAYER_COLOUR = (40, 220, 40)  # RGB

# project(points (N, 3) [m] world) -> (uv (N, 2) [px], visible (N,) bool), e.g. a SceneRenderer camera.
Projector = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


def box_corners(agent: AgentState, height: float = CarParams().height) -> np.ndarray:
    """(8, 3) [m] world corners of a car's 3-D bounding box (pose = rear-axle centre, ground at z = 0)."""
    rear = (agent.length - _WHEELBASE) / 2 if agent.kind != AgentKind.PEDESTRIAN else agent.length / 2
    front = agent.length - rear
    hw = agent.width / 2
    h = height if agent.kind != AgentKind.PEDESTRIAN else 1.75
    local = np.array([[front, hw], [front, -hw], [-rear, -hw], [-rear, hw]])
    c, s = np.cos(agent.yaw), np.sin(agent.yaw)
    xy = local @ np.array([[c, s], [-s, c]]) + np.array([agent.x, agent.y])
    return np.concatenate([np.c_[xy, np.zeros(4)], np.c_[xy, np.full(4, h)]])


def image_boxes(
    snapshot: Snapshot,
    project: Projector,
    image_size: tuple[int, int],
    exclude: tuple[int, ...] = (),
    seg_agents: np.ndarray | None = None,
    min_pixels: int = 30,
    max_range: float = 80.0,
    eye: tuple[float, float] | None = None,
) -> list[tuple[AgentState, tuple[int, int, int, int]]]:
    """2-D boxes (u0, v0, u1, v1) [px] of the agents seen by a camera.

    With a per-pixel agent-id image `seg_agents` (H, W) a box is the extent of the agent's visible pixels
    (at least `min_pixels` of them: occlusion-aware, what a detector would report). Without it, a box is
    the image extent of the agent's projected 3-D box, for agents whose 8 corners are all in view within
    `max_range` of `eye`.
    """
    w, h = image_size
    agents = [a for a in snapshot.agents if a.agent_id not in exclude]
    out = []
    if seg_agents is not None:
        for a in agents:
            rows, cols = np.nonzero(seg_agents == a.agent_id)
            if len(rows) >= min_pixels:
                out.append((a, (int(cols.min()), int(rows.min()), int(cols.max()), int(rows.max()))))
        return out
    if eye is not None:
        agents = [a for a in agents if np.hypot(a.x - eye[0], a.y - eye[1]) <= max_range]
    if not agents:
        return []
    uv, vis = project(np.concatenate([box_corners(a) for a in agents]))
    for k, a in enumerate(agents):
        if not np.all(vis[8 * k : 8 * k + 8]):
            continue
        pts = uv[8 * k : 8 * k + 8]
        u0, v0 = np.floor(pts.min(axis=0)).astype(int)
        u1, v1 = np.ceil(pts.max(axis=0)).astype(int)
        out.append((a, (max(int(u0), 0), max(int(v0), 0), min(int(u1), w - 1), min(int(v1), h - 1))))
    return out


def annotate(
    rgb: np.ndarray, boxes: list[tuple[AgentState, tuple[int, int, int, int]]], player_id: int = PLAYER_ID
) -> np.ndarray:
    """A copy of `rgb` with each box, the agent ID and its speed drawn (as in the paper's Fig. 5, top row)."""
    img = np.ascontiguousarray(rgb.copy())
    for a, (u0, v0, u1, v1) in boxes:
        colour = PLAYER_COLOUR if a.agent_id == player_id else BOX_COLOUR
        cv2.rectangle(img, (u0, v0), (u1, v1), colour, 2)
        text = f"ID {a.agent_id}  {a.speed:.1f} m/s"
        (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.45, 1)
        ty = max(v0 - 4, th + 2)
        cv2.rectangle(img, (u0, ty - th - 3), (u0 + tw + 4, ty + 2), colour, -1)
        cv2.putText(img, text, (u0 + 2, ty - 1), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def caption(rgb: np.ndarray, text: str) -> np.ndarray:
    """A copy of `rgb` with a caption (frame, time, scenario) in white on a dark box, top left."""
    img = np.ascontiguousarray(rgb.copy())
    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.55, 1)
    cv2.rectangle(img, (4, 4), (12 + tw, 12 + th + base), (0, 0, 0), -1)
    cv2.putText(img, text, (8, 8 + th), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
    return img


class RerunRecorder:
    """Writes a rerun recording (.rrd): the map once, then per frame the agents and images.

    The file is written under a temporary name and renamed into place by `close()`; `abort()` drops it.
    Entities: `map/solid`, `map/broken`, `map/center` (LineStrips2D), `agents` (Points2D with labels),
    `agents/boxes` (LineStrips2D footprints), `camera/<name>` (JPEG-compressed images).
    """

    def __init__(self, path: str | os.PathLike, lanemap: LaneMap, app: str = "trajpred") -> None:
        import rerun as rr

        self._rr = rr
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        self.rec = rr.RecordingStream(app)
        self.rec.save(str(self._tmp))
        self.rec.log(
            "map/solid",
            rr.LineStrips2D(lanemap.boundary_polylines(BoundaryType.SOLID), colors=(230, 230, 230), radii=0.12),
            static=True,
        )
        self.rec.log(
            "map/broken",
            rr.LineStrips2D(lanemap.boundary_polylines(BoundaryType.BROKEN), colors=(200, 200, 60), radii=0.08),
            static=True,
        )
        self.rec.log(
            "map/center",
            rr.LineStrips2D([ln.centerline for ln in lanemap.lanes], colors=(90, 90, 140), radii=0.04),
            static=True,
        )
        self.frames = 0

    def log_frame(self, snapshot: Snapshot, images: dict[str, np.ndarray] | None = None) -> None:
        """Log one frame: agent positions, ids and speeds, footprints, and the given RGB images."""
        rr, rec = self._rr, self.rec
        rec.set_time("frame", sequence=snapshot.frame)
        rec.set_time("sim_time", duration=snapshot.time_s)
        pos = [(a.x, a.y) for a in snapshot.agents]
        labels = [f"{a.agent_id} {a.kind.value} {a.speed:.1f} m/s" for a in snapshot.agents]
        colours = [
            PLAYER_COLOUR
            if a.kind == AgentKind.PLAYER
            else (80, 160, 255)
            if a.kind == AgentKind.OBSERVER
            else (255, 160, 40)
            if a.kind == AgentKind.PEDESTRIAN
            else BOX_COLOUR
            for a in snapshot.agents
        ]
        rec.log("agents", rr.Points2D(pos, labels=labels, colors=colours, radii=0.5))
        rec.log(
            "agents/boxes",
            rr.LineStrips2D([box_corners(a)[[0, 1, 2, 3, 0], :2] for a in snapshot.agents], colors=colours, radii=0.08),
        )
        for name, img in (images or {}).items():
            rec.log(f"camera/{name}", rr.Image(img).compress(jpeg_quality=85))
        self.frames += 1

    def close(self) -> Path:
        """Flush, close and move the recording into place; returns the final path."""
        self.rec.disconnect()
        os.replace(self._tmp, self.path)
        return self.path

    def abort(self) -> None:
        """Close and delete the partial recording."""
        self.rec.disconnect()
        self._tmp.unlink(missing_ok=True)


class FrameMedia:
    """Episode callback rendering frames headless into videos and/or a rerun recording in `out_dir`.

    By default each frame gives an annotated observer image and a bird's-eye image, written to
    `observer.mp4` / `birdseye.mp4` and/or `episode.rrd`. Subclasses change what a frame shows by overriding
    `images` (and `log_extra` for more rerun entities); `files` names the outputs (view -> mp4 name, and
    "rrd"). Every `stride`-th frame is rendered. The renderer and files open on the first frame; `close()`
    moves the files into place, `abort()` drops them.
    """

    def __init__(
        self,
        out_dir: Path,
        lanemap,
        title: str,
        video: bool,
        rerun: bool,
        width: int = 640,
        height: int = 480,
        birdseye_extent_m: float = 80.0,
        stride: int = 1,
        files: dict[str, str] | None = None,
    ) -> None:
        self.out_dir, self.lanemap, self.title = Path(out_dir), lanemap, title
        self.video, self.rerun = video, rerun
        self.width, self.height, self.extent, self.stride = width, height, birdseye_extent_m, int(stride)
        self.files = files or {"observer": "observer.mp4", "birdseye": "birdseye.mp4", "rrd": "episode.rrd"}
        self.app = "trajpred"  # the rerun application id
        self.renderer = None
        self.writers: dict[str, AtomicVideoWriter] = {}
        self.recorder: RerunRecorder | None = None
        self.frames = 0

    def _open(self, world) -> None:
        from sim.render import RenderSettings, SceneRenderer

        self.renderer = SceneRenderer(world, RenderSettings(width=self.width, height=self.height))
        self.lanemap = self.lanemap or world.lanemap
        if self.video:
            for name, file in self.files.items():
                if name != "rrd":
                    self.writers[name] = AtomicVideoWriter(
                        self.out_dir / file, 1.0 / (FRAME_DT * self.stride), (self.width, self.height)
                    )
        if self.rerun:
            self.recorder = RerunRecorder(self.out_dir / self.files["rrd"], self.lanemap, app=self.app)

    def images(self, snap: Snapshot, world, predictions: dict | None = None) -> dict[str, np.ndarray]:
        """The RGB images of one frame by view name: the observer camera with occlusion-aware boxes, and a
        bird's-eye view around the player, both captioned."""
        r = self.renderer
        size = (self.width, self.height)
        obs = r.observer(world, seg=True)
        boxes = image_boxes(
            snap, lambda p: r.project(world, p, "observer"), size, exclude=(OBSERVER_ID,), seg_agents=obs.seg
        )
        text = f"{self.title}  frame {snap.frame}  t = {snap.time_s:.1f} s"
        observer = caption(annotate(obs.rgb, boxes), text)
        centre = _focus(snap)
        bird_rgb = r.birdseye(world, center=centre, extent_m=self.extent).rgb
        bird_boxes = image_boxes(
            snap, lambda p: r.project(world, p, "birdseye"), size, eye=centre, max_range=self.extent
        )
        return {"observer": observer, "birdseye": caption(annotate(bird_rgb, bird_boxes), text)}

    def log_extra(self, snap: Snapshot, predictions: dict | None) -> None:
        """More rerun entities of one frame (none here)."""

    def __call__(self, snap: Snapshot, world, predictions: dict | None = None) -> None:
        """Render and write one frame (`predictions`: agent_id -> method -> Prediction, for subclasses)."""
        if snap.frame % self.stride:
            return
        if self.renderer is None:
            self._open(world)
        imgs = self.images(snap, world, predictions)
        for name, w in self.writers.items():
            w.write(imgs[name])
        if self.recorder is not None:
            self.recorder.log_frame(snap, imgs)
            self.log_extra(snap, predictions)
        self.frames += 1

    def close(self) -> list[Path]:
        """Finish every file (atomic renames); returns the paths written."""
        out = [w.close() for w in self.writers.values()]
        if self.recorder is not None:
            out.append(self.recorder.close())
        if self.renderer is not None:
            self.renderer.close()
        return out

    def abort(self) -> None:
        """Drop every partial file."""
        for w in self.writers.values():
            w.abort()
        if self.recorder is not None:
            self.recorder.abort()
        if self.renderer is not None:
            self.renderer.close()


def _focus(snap: Snapshot) -> tuple[float, float]:
    for a in snap.agents:
        if a.agent_id == PLAYER_ID:
            return (a.x, a.y)
    return (snap.agents[0].x, snap.agents[0].y) if snap.agents else (0.0, 0.0)
