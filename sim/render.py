"""Offscreen rendering: GL backend choice, observer and bird's-eye cameras (RGB, depth, segmentation), projection."""

from __future__ import annotations

import ctypes.util
import math
import os
import sys
from dataclasses import dataclass

import numpy as np

BACKENDS = ("egl", "osmesa", "glfw")
OBSERVER_GROUP = 2  # = sim.world.OBSERVER_GROUP (not imported: importing sim.world imports mujoco)
CAMERAS = ("chase", "observer")  # the main view of a drive's video
# What mujoco itself accepts in MUJOCO_GL on Linux (mujoco/rendering/classic/gl_context.py): the backends, its
# aliases for "on" / "off", and glx; anything else makes `import mujoco` raise.
MUJOCO_GL_VALUES = BACKENDS + ("glx", "enable", "enabled", "on", "true", "1", "disable", "disabled", "off", "false", "0", "")


class GLContextError(RuntimeError):
    """The environment cannot give an offscreen GL context (no display for glfw, no libEGL / libOSMesa, a broken
    driver): not a bug, a missing system package; its message is one line naming MUJOCO_GL and what to install."""


def check_mujoco_gl() -> None:
    """Raise `GLContextError` when MUJOCO_GL holds a value with which `import mujoco` would fail."""
    value = os.environ.get("MUJOCO_GL")
    if value is not None and value.lower().strip() not in MUJOCO_GL_VALUES:
        raise GLContextError(f"MUJOCO_GL={value!r} is not a GL backend; expected one of {', '.join(BACKENDS)}, "
                             "or unset (chosen automatically)")


def _first_line(err: BaseException) -> str:
    lines = [ln.strip() for ln in str(err).splitlines() if ln.strip()]
    return lines[0] if lines else type(err).__name__


def _loaded_backend() -> str | None:
    """The backend mujoco fixed when it was imported (it reads MUJOCO_GL once), or None if not imported yet."""
    mod = sys.modules.get("mujoco.rendering.classic.gl_context")
    if mod is None:
        return None
    return getattr(mod, "_MUJOCO_GL", "") or "glfw"


def _switch_loaded_backend(key: str) -> None:
    """Point mujoco's GL-context class at backend `key` (mujoco picked one at import; contexts come later)."""
    import importlib

    gl = sys.modules["mujoco.rendering.classic.gl_context"]
    platform = os.environ.get("PYOPENGL_PLATFORM", "").lower()
    try:
        if "OpenGL" in sys.modules and platform not in ("", key):
            raise ImportError(f"PyOpenGL is already loaded for {platform!r}")
        gl.GLContext = importlib.import_module(f"mujoco.{key}").GLContext
    except (ImportError, AttributeError, OSError) as err:
        raise RuntimeError(
            f"cannot switch the GL backend to {key!r} after mujoco loaded {_loaded_backend()!r} ({err}); "
            "call select_backend before importing mujoco, or set MUJOCO_GL"
        ) from err
    gl._MUJOCO_GL = key


def choose_backend(requested: str | None = None) -> tuple[str, str]:
    """The GL backend to use and why: (name, reason), without changing anything.

    Order: `requested` (e.g. a CLI flag), then a set MUJOCO_GL, then "egl" when an NVIDIA device exists
    (/dev/nvidia0), else the "osmesa" software fallback when libOSMesa is installed, else "egl" (Mesa's
    EGL renders in software too).

    Raises:
        ValueError: unknown backend name (the message lists egl, osmesa, glfw).
    """
    if requested is not None:
        name, why = requested, "requested"
    elif os.environ.get("MUJOCO_GL"):
        name, why = os.environ["MUJOCO_GL"], "from MUJOCO_GL"
    elif os.path.exists("/dev/nvidia0"):
        name, why = "egl", "NVIDIA device found"
    elif ctypes.util.find_library("OSMesa"):
        name, why = "osmesa", "no GPU: software fallback"
    else:
        name, why = "egl", "no GPU and no libOSMesa: EGL software fallback"
    key = str(name).lower().strip()
    if key not in BACKENDS:
        raise ValueError(f"GL backend {name!r} ({why}) is unknown; expected one of {', '.join(BACKENDS)}")
    return key, why


def select_backend(requested: str | None = None) -> str:
    """Choose the GL backend (`choose_backend`), export it as MUJOCO_GL and return its name; prints nothing.

    Call it before the first GL context is created (`SceneRenderer` calls it and keeps the choice in
    `backend_note` for the CLI to print); if mujoco was imported with another backend, its context class
    is switched.

    Raises:
        ValueError: unknown backend name (the message lists egl, osmesa, glfw).
        RuntimeError: the backend cannot be switched any more (PyOpenGL already loaded for another one).
    """
    key, _ = choose_backend(requested)
    loaded = _loaded_backend()
    if loaded is not None and loaded != key:
        _switch_loaded_backend(key)
    os.environ["MUJOCO_GL"] = key
    return key


def _open_renderer(mujoco, model, s: RenderSettings, note: str):
    """`mujoco.Renderer` of `model` at the settings' size; a GL context the environment cannot give is one
    `GLContextError` (the backend's warnings, e.g. GLFW's "Failed to open display", become its reason)."""
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            renderer = mujoco.Renderer(model, s.height, s.width)
            err = None
        except Exception as e:  # mujoco.FatalError, PyOpenGL's ImportError / GLError, EGL's errors
            renderer, err = None, e
    if err is None:
        for w in caught:  # a context that opened: its warnings go on as they came
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        return renderer
    why = "; ".join(dict.fromkeys([str(w.message).strip() for w in caught] + [_first_line(err)]))
    raise GLContextError(f"cannot open an offscreen GL context with {note}: {why}; expected MUJOCO_GL=egl "
                         "(libegl1, libgl1-mesa-dri), osmesa (libosmesa6) or glfw (a display)") from err


@dataclass(frozen=True)
class RenderSettings:
    """Image size and the costly effects (all off by default: about 3x faster on a software renderer)."""

    width: int = 640  # [px]
    height: int = 480  # [px]
    shadows: bool = False
    reflections: bool = False
    multisample: bool = False

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            v = getattr(self, name)
            if not isinstance(v, int) or not (16 <= v <= 4096):
                raise ValueError(f"RenderSettings.{name} = {v!r}; expected an int in [16, 4096] [px]")


@dataclass(frozen=True)
class RenderOutput:
    """One rendered view.

    Attributes:
        rgb: (H, W, 3) uint8.
        depth: (H, W) float32 [m] distance along the optical axis, or None.
        seg: (H, W) int32 agent id of the pixel, -1 for road/scenery/sky, or None.
    """

    rgb: np.ndarray
    depth: np.ndarray | None = None
    seg: np.ndarray | None = None


class SceneRenderer:
    """Offscreen renderer of one world; create it once per run (start-up takes 0.15-0.4 s).

    `backend_note` says which GL backend it uses and why ("MUJOCO_GL=egl (NVIDIA device found)").
    """

    def __init__(self, world, settings: RenderSettings | None = None) -> None:
        key, why = choose_backend()
        select_backend()
        self.backend_note = f"MUJOCO_GL={key} ({why})"  # one line for the CLI to print
        import mujoco

        self._mj = mujoco
        self.settings = settings or RenderSettings()
        s, m = self.settings, world.model
        m.vis.global_.offwidth = max(m.vis.global_.offwidth, s.width)
        m.vis.global_.offheight = max(m.vis.global_.offheight, s.height)
        m.vis.quality.offsamples = 4 if s.multisample else 0
        self._renderer = _open_renderer(mujoco, m, s, self.backend_note)
        flags = self._renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = s.shadows
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = s.reflections
        self._option = mujoco.MjvOption()
        self._option.geomgroup[3] = 0  # the invisible wheel contact spheres
        self._observer_option = mujoco.MjvOption()
        self._observer_option.geomgroup[3] = 0
        self._observer_option.geomgroup[OBSERVER_GROUP] = 0  # the observer does not see its own body
        self._geom_agent = np.append(world.geom_agent, -1)  # index -1 (background) maps to -1
        cams = world.layout.observer_cameras + world.layout.chase_cameras
        self.observer_camera = cams[0] if cams else -1
        self._observer_is_mounted = bool(world.layout.observer_cameras)
        self._bird = mujoco.MjvCamera()
        self._bird.type = mujoco.mjtCamera.mjCAMERA_FREE
        self._bird.elevation, self._bird.azimuth = -90.0, 90.0  # straight down, +x right, +y up in the image
        self._chase = mujoco.MjvCamera()
        self._chase.type = mujoco.mjtCamera.mjCAMERA_FREE

    def _camera(self, world, camera):
        if camera == "observer":
            if self.observer_camera < 0:
                raise ValueError("the world has no cars, so no observer or chase camera")
            return self.observer_camera
        if camera == "birdseye":
            return self._bird
        if camera == "chase":
            return self._chase
        return camera

    def _scene_option(self, camera):
        own = camera == "observer" and self._observer_is_mounted
        return self._observer_option if own else self._option

    def _render(self, world, camera, depth: bool, seg: bool) -> RenderOutput:
        r = self._renderer
        r.update_scene(world.data, self._camera(world, camera), self._scene_option(camera))
        rgb = r.render()
        out_depth = out_seg = None
        if depth:
            r.enable_depth_rendering()
            out_depth = r.render()
            r.disable_depth_rendering()
        if seg:
            r.enable_segmentation_rendering()
            raw = r.render()
            r.disable_segmentation_rendering()
            ids = np.where(raw[..., 1] == int(self._mj.mjtObj.mjOBJ_GEOM), raw[..., 0], -1)
            out_seg = self._geom_agent[ids].astype(np.int32)
        return RenderOutput(rgb=rgb, depth=out_depth, seg=out_seg)

    def observer(self, world, depth: bool = False, seg: bool = False) -> RenderOutput:
        """The view from the observer car's roof camera (a chase camera behind the player if there is none)."""
        return self._render(world, "observer", depth, seg)

    def birdseye(
        self,
        world,
        center: tuple[float, float] = (0.0, 0.0),
        extent_m: float = 60.0,
        depth: bool = False,
        seg: bool = False,
    ) -> RenderOutput:
        """Top-down view centred on `center` [m]; the image height spans `extent_m` [m] of ground, +x right, +y up."""
        if not (math.isfinite(extent_m) and extent_m > 0):
            raise ValueError(f"birdseye extent_m = {extent_m!r}; expected a finite span > 0 [m]")
        fovy = math.radians(world.model.vis.global_.fovy)
        self._bird.lookat[:] = [center[0], center[1], 0.0]
        self._bird.distance = extent_m / 2 / math.tan(fovy / 2)
        return self._render(world, "birdseye", depth, seg)

    def chase(
        self,
        world,
        pose: tuple[float, float, float],
        distance_m: float = 14.0,
        elevation_deg: float = -12.0,
        lookahead_m: float = 6.0,
        depth: bool = False,
        seg: bool = False,
    ) -> RenderOutput:
        """A chase camera behind and above a car, looking along its heading (the paper's Fig. 5 sensor images).

        Args:
            pose: the car's (x [m], y [m], yaw [rad]).
            distance_m: camera distance from the point it looks at [m].
            elevation_deg: camera pitch [deg] (negative: looking down).
            lookahead_m: the point looked at lies this far ahead of `pose` along the heading, 1 m up [m].
        """
        x, y, yaw = (float(v) for v in pose)
        if not all(math.isfinite(v) for v in (x, y, yaw, distance_m, elevation_deg, lookahead_m)) or distance_m <= 0:
            raise ValueError(f"chase pose = {pose!r}, distance_m = {distance_m!r}; expected finite values, distance > 0 [m]")
        c = self._chase
        c.lookat[:] = [x + lookahead_m * math.cos(yaw), y + lookahead_m * math.sin(yaw), 1.0]
        c.azimuth, c.elevation, c.distance = math.degrees(yaw), float(elevation_deg), float(distance_m)
        return self._render(world, "chase", depth, seg)

    def project(self, world, points_world: np.ndarray, camera: str = "observer") -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates of world points in a camera's image.

        Args:
            points_world: (N, 3) [m] world frame.
            camera: "observer", "birdseye" (the last bird's-eye view), "chase" (the last chase view) or a model
                camera name.

        Returns:
            uv (N, 2) float pixels (column, row; origin top-left), visible (N,) bool (in front and inside the image).
        """
        pts = np.atleast_2d(np.asarray(points_world, dtype=float))
        if pts.shape[1] != 3:
            raise ValueError(f"project: points_world must be (N, 3) [m], got shape {pts.shape}")
        r = self._renderer
        r.update_scene(world.data, self._camera(world, camera), self._scene_option(camera))
        cam = r.scene.camera[0]
        fwd, up = np.array(cam.forward), np.array(cam.up)
        right = np.cross(fwd, up)
        rel = pts - np.array(cam.pos)
        x, y, z = rel @ right, rel @ up, rel @ fwd
        near, top, bottom = cam.frustum_near, cam.frustum_top, cam.frustum_bottom
        w, h = self.settings.width, self.settings.height
        half_w = cam.frustum_width or 0.5 * (top - bottom) * w / h
        left = cam.frustum_center - half_w
        with np.errstate(divide="ignore", invalid="ignore"):
            xn, yn = near * x / z, near * y / z
        uv = np.stack([(xn - left) / (2 * half_w) * w, (top - yn) / (top - bottom) * h], axis=1)
        visible = (z > near) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        return uv, visible

    def close(self) -> None:
        """Free the GL context (idempotent)."""
        if getattr(self, "_renderer", None) is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> SceneRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
