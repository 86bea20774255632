"""The observer's camera sensor: RGB, depth and instance segmentation at the frame rate from one renderer.

`SensorCamera` wraps one `sim.render.SceneRenderer` (one GL context, created once per run) and returns a
`CameraFrame` per call: the image, the depth along the optical axis, an instance image and the camera's
pinhole model and pose. Instances are MuJoCo's segmentation ids reduced to objects: each pixel's geom is
mapped to the root body that owns it (an anonymous instance label, not the agent id) and each instance
to its class (car or pedestrian), which is what a perfect instance-segmentation network would give.
Depth can carry Gaussian noise (sigma growing with range), drawn from the sensor's own seeded generator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.render import RenderSettings, SceneRenderer
from sim.types import AgentKind

CAR, PEDESTRIAN = 0, 1  # instance classes
CLASS_NAMES = ("car", "pedestrian")


@dataclass(frozen=True)
class CameraSpec:
    """What the sensor renders and how noisy its depth is.

    sigma of a depth pixel = depth_sigma_m + depth_sigma_rel * depth (the same draw for every pixel of the
    frame is not assumed: each pixel is drawn independently).
    """

    width: int = 640  # [px]
    height: int = 480  # [px]
    depth_sigma_m: float = 0.0  # [m] constant part of the depth noise
    depth_sigma_rel: float = 0.0  # [-] range-proportional part (0.01 = 1 % of the depth)
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            v = getattr(self, name)
            if not isinstance(v, int) or not (16 <= v <= 4096):
                raise ValueError(f"CameraSpec.{name} = {v!r}; expected an int in [16, 4096] [px]")
        for name in ("depth_sigma_m", "depth_sigma_rel"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0 <= v <= 10):
                raise ValueError(f"CameraSpec.{name} = {v!r}; expected a finite value in [0, 10]")


@dataclass(frozen=True)
class CameraFrame:
    """One sensor reading.

    Attributes:
        frame: the simulation frame it was taken at.
        rgb: (H, W, 3) uint8.
        depth: (H, W) float32 [m] along the optical axis (noisy if the spec says so; the sky is far).
        instance: (H, W) int32 instance label per pixel, -1 for road, scenery and sky.
        instance_class: {label: CAR or PEDESTRIAN} of every label in the scene.
        focal: [px] focal length (square pixels, principal point at the image centre).
        cam_pos: (3,) [m] world position of the optical centre.
        cam_rot: (3, 3) world-from-camera rotation; camera axes x right, y up, looking along -z.
    """

    frame: int
    rgb: np.ndarray
    depth: np.ndarray
    instance: np.ndarray
    instance_class: dict
    focal: float
    cam_pos: np.ndarray
    cam_rot: np.ndarray

    def points_world(self, rows: np.ndarray, cols: np.ndarray, depth: np.ndarray | None = None) -> np.ndarray:
        """(N, 3) [m] world points of pixels (rows, cols) from their depth (or the given depths (N,) [m])."""
        d = (self.depth[rows, cols] if depth is None else depth).astype(float)
        h, w = self.depth.shape
        cam = np.stack([(cols + 0.5 - w / 2) / self.focal * d, -(rows + 0.5 - h / 2) / self.focal * d, -d], axis=1)
        return cam @ self.cam_rot.T + self.cam_pos


class SensorCamera:
    """The observer's roof camera as a sensor; create once per run (one GL context, reused every frame).

    Args:
        world: a built `sim.world.World` with an OBSERVER car (its mounted camera is used).
        spec: image size and depth noise.
    """

    def __init__(self, world, spec: CameraSpec | None = None) -> None:
        if not world.layout.observer_cameras:
            raise ValueError("SensorCamera: the world has no OBSERVER car, so no sensor camera")
        self.spec = spec or CameraSpec()
        self.renderer = SceneRenderer(world, RenderSettings(width=self.spec.width, height=self.spec.height))
        self.camera_id = world.layout.observer_cameras[0]
        m = world.model
        self.focal = 0.5 * self.spec.height / math.tan(math.radians(float(m.cam_fovy[self.camera_id])) / 2)
        kinds = {c.agent_id: c.kind for c in world.spec.cars} | {p.agent_id: AgentKind.PEDESTRIAN
                                                                 for p in world.spec.pedestrians}
        roots = m.body_rootid[m.geom_bodyid]
        agent_of = np.asarray(world.geom_agent)
        n = int(max(kinds, default=0)) + 2
        self._label = np.full(n + 1, -1, np.int32)  # agent id -> instance label (index -1: background)
        self.instance_class: dict[int, int] = {}
        for aid, kind in kinds.items():
            own = roots[agent_of == aid]
            if len(own):
                label = int(own[0])  # the MuJoCo id of the object's root body
                self._label[aid] = label
                self.instance_class[label] = PEDESTRIAN if kind == AgentKind.PEDESTRIAN else CAR
        self._rng = np.random.default_rng(self.spec.seed)
        import mujoco

        self._mj = mujoco
        self._geom_agent = np.asarray(world.geom_agent)
        self._near, self._far = m.vis.map.znear * m.stat.extent, m.vis.map.zfar * m.stat.extent

    def label_of(self, agent_id: int) -> int:
        """The instance label of an agent (for scoring against the ground truth; -1 if it has no geometry)."""
        return int(self._label[agent_id]) if 0 <= agent_id < len(self._label) - 1 else -1

    def _depth_and_agents(self) -> tuple[np.ndarray, np.ndarray]:
        """Depth [m] and agent ids (-1 background) of the scene last updated, from ONE segmentation pass.

        `SceneRenderer` renders depth and segmentation in two passes of the same segment-coloured scene;
        one pass gives both buffers (the same depth: mujoco linearises it from that pass too). This reads
        the `mujoco.Renderer` that `SceneRenderer` keeps (its context, viewport and scene).
        """
        mj, r = self._mj, self.renderer._renderer
        scene, flags = r.scene, r.scene.flags
        saved = flags.copy()
        flags[mj.mjtRndFlag.mjRND_SEGMENT] = flags[mj.mjtRndFlag.mjRND_IDCOLOR] = True
        try:
            if r._gl_context:
                r._gl_context.make_current()
            mj.mjr_render(r._rect, scene, r._mjr_context)
            colour = np.empty((r.height, r.width, 3), np.uint8)
            z = np.empty((r.height, r.width), np.float32)
            mj.mjr_readPixels(colour, z, r._rect, r._mjr_context)
        finally:
            np.copyto(flags, saved)
        far, near = np.float32(self._far), np.float32(self._near)  # reversed-Z perspective, as mujoco.Renderer
        c = np.float32(-0.5) * (-(far + near) / (far - near)) - np.float32(0.5)
        d = np.float32(-0.5) * (-(np.float32(2) * far * near) / (far - near))
        depth = (d / (z.astype(np.float64) + c)).astype(np.float32)[::-1]
        segid = (colour[..., 0].astype(np.int32) | colour[..., 1].astype(np.int32) << 8
                 | colour[..., 2].astype(np.int32) << 16)[::-1]
        lut = np.full(scene.ngeom + 1, -1, np.int32)  # segment id + 1 -> agent id (0: background)
        geom = int(mj.mjtObj.mjOBJ_GEOM)
        for g in scene.geoms[: scene.ngeom]:
            if g.segid != -1 and g.objtype == geom:
                lut[g.segid + 1] = self._geom_agent[g.objid]
        return depth, lut[np.minimum(segid, scene.ngeom)]

    def capture(self, world) -> CameraFrame:
        """Render the current world state: RGB, depth (with the spec's noise) and instances (two passes)."""
        rgb = self.renderer.observer(world).rgb  # also updates the scene from the observer camera
        depth, seg = self._depth_and_agents()
        s = self.spec
        if s.depth_sigma_m > 0 or s.depth_sigma_rel > 0:
            noise = self._rng.standard_normal(depth.shape).astype(np.float32)
            depth = depth + noise * (s.depth_sigma_m + s.depth_sigma_rel * depth)
        instance = self._label[seg]  # -1 (background) picks the last entry, -1
        d = world.data
        return CameraFrame(frame=int(world.frame), rgb=rgb, depth=depth, instance=instance,
                           instance_class=self.instance_class, focal=self.focal,
                           cam_pos=np.array(d.cam_xpos[self.camera_id]),
                           cam_rot=np.array(d.cam_xmat[self.camera_id]).reshape(3, 3))

    def close(self) -> None:
        """Free the GL context (idempotent)."""
        self.renderer.close()

    def __enter__(self) -> SensorCamera:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def sensor_fps(world, frames: int = 60, repeats: int = 3, spec: CameraSpec | None = None) -> dict:
    """Frames per second of the sensor (RGB + depth + segmentation, one context), best of `repeats` runs.

    Returns:
        {"sensor_rgb_depth_seg_fps_<W>x<H>": frames per wall second, "..._cpu_time": per second of this
        process's CPU time (all threads: software GL renders in its own threads; with LP_NUM_THREADS=1 it is
        the one-core rate a quiet machine shows when other processes share the cores)}.
    """
    import time

    with SensorCamera(world, spec) as cam:
        cam.capture(world)
        best = best_cpu = float("inf")
        for _ in range(repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            for _ in range(frames):
                cam.capture(world)
            best, best_cpu = min(best, time.perf_counter() - t0), min(best_cpu, time.process_time() - c0)
    key = f"sensor_rgb_depth_seg_fps_{cam.spec.width}x{cam.spec.height}"
    return {key: round(frames / best, 1), f"{key}_cpu_time": round(frames / max(best_cpu, 1e-9), 1)}


__all__ = ["CAR", "CLASS_NAMES", "PEDESTRIAN", "CameraFrame", "CameraSpec", "SensorCamera", "sensor_fps"]
