"""Offscreen rendering: backend choice, observer and bird's-eye views that show the scene, projection vs segmentation."""

import ctypes.util
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sim.render import RenderSettings, SceneRenderer, choose_backend, select_backend
from sim.types import AgentKind
from sim.world import CarSpec, PedestrianSpec, WorldSpec, build_world, step
from tests.sim.test_world import W, two_lane_map

AHEAD = (80.0, 0.0)  # [m] rear axle of the car ahead of the observer


@pytest.fixture(scope="module")
def scene():
    cars = (
        CarSpec(1, AgentKind.OBSERVER, 60.0, 0.0, 0.0),
        CarSpec(0, AgentKind.PLAYER, *AHEAD, 0.0),
        CarSpec(2, AgentKind.AGENT, 95.0, W, 0.0),
    )
    peds = (PedestrianSpec(100, ((153.0, -4.0), (153.0, 9.0)), speed=1.3, start_time_s=0.0),)
    world = build_world(two_lane_map(), WorldSpec(cars=cars, pedestrians=peds))
    step(world, {})
    with SceneRenderer(world, RenderSettings()) as renderer:
        yield world, renderer


def test_observer_frame_shows_the_scene(scene):
    world, renderer = scene
    out = renderer.observer(world, depth=True, seg=True)
    h, w = 480, 640
    assert out.rgb.shape == (h, w, 3) and out.rgb.dtype == np.uint8
    assert out.depth.shape == (h, w) and out.depth.dtype == np.float32
    assert out.seg.shape == (h, w) and out.seg.dtype == np.int32
    assert out.rgb.std() > 20, "blank image"
    # Road in the lower half: the bottom-centre patch is grey asphalt (not green ground, not sky).
    patch = out.rgb[int(0.8 * h) :, int(0.4 * w) : int(0.6 * w)].reshape(-1, 3).astype(float)
    r, g, b = patch.mean(axis=0)
    assert max(r, g, b) - min(r, g, b) < 20 and max(r, g, b) < 140, f"bottom centre is not road: {r, g, b}"
    # The sky at the top: blue dominates.
    top = out.rgb[: h // 10].reshape(-1, 3).astype(float).mean(axis=0)
    assert top[2] > top[0] + 20
    # The car ahead is in the segmentation image where it stands, at the right depth.
    centre = np.array([[AHEAD[0] + 1.35, AHEAD[1], 0.6]])
    uv, visible = renderer.project(world, centre)
    assert visible[0]
    u, v = np.round(uv[0]).astype(int)
    assert out.seg[v, u] == 0
    mask = out.seg == 0
    rows, cols = np.nonzero(mask)
    assert mask.sum() > 200 and rows.min() <= v <= rows.max() and cols.min() <= u <= cols.max()
    distance = AHEAD[0] - 0.9 - (60.0 + 1.6)  # rear bumper minus camera position [m]
    assert out.depth[v, u] == pytest.approx(distance, abs=1.0)
    assert 1 not in np.unique(out.seg), "the observer sees its own body"
    assert 2 in np.unique(out.seg)


def test_birdseye_matches_projection(scene):
    world, renderer = scene
    out = renderer.birdseye(world, center=(85.0, 2.0), extent_m=60.0, seg=True)
    assert out.rgb.shape == (480, 640, 3) and out.depth is None
    pts = np.array([[x + 1.35, y, 1.0] for x, y in ((60.0, 0.0), AHEAD, (95.0, W))])
    uv, visible = renderer.project(world, pts, camera="birdseye")
    assert visible.all()
    for (u, v), aid in zip(np.round(uv).astype(int), (1, 0, 2)):
        assert out.seg[v, u] == aid
    # +x to the right, +y up in the image.
    assert uv[1, 0] > uv[0, 0] and uv[2, 1] < uv[1, 1]
    assert out.seg[0, 0] == -1


def test_points_behind_the_camera_are_not_visible(scene):
    world, renderer = scene
    _, visible = renderer.project(world, np.array([[40.0, 0.0, 1.0], [70.0, 0.0, 1.0]]))
    assert visible.tolist() == [False, True]


def test_unknown_backend_is_a_clear_error(monkeypatch):
    with pytest.raises(ValueError, match="'vulkan'.*egl, osmesa, glfw"):
        select_backend("vulkan")
    monkeypatch.setenv("MUJOCO_GL", "nonsense")
    with pytest.raises(ValueError, match="nonsense"):
        select_backend()


def test_backend_honours_mujoco_gl(capsys):
    assert select_backend() == os.environ["MUJOCO_GL"]
    assert choose_backend() == (os.environ["MUJOCO_GL"], "from MUJOCO_GL")
    assert choose_backend("EGL") == ("egl", "requested")
    assert capsys.readouterr().out == ""  # sim/ prints nothing; the CLI prints the renderer's backend_note


def test_backend_auto_choice(monkeypatch):
    loaded = os.environ["MUJOCO_GL"]  # what mujoco was imported with in this session
    monkeypatch.delenv("MUJOCO_GL")
    osmesa = ctypes.util.find_library("OSMesa") and not os.path.exists("/dev/nvidia0")
    expected = "osmesa" if osmesa else "egl"
    if expected == loaded:
        assert select_backend() == expected
    else:
        with pytest.raises(RuntimeError, match="cannot switch"):
            select_backend()


def test_renderer_works_when_mujoco_was_imported_without_mujoco_gl():
    code = (
        "import numpy as np; import sim.world as w; from sim.render import SceneRenderer; "
        "from tests.sim.test_world import two_lane_map; from sim.types import AgentKind; "
        "world = w.build_world(two_lane_map(), w.WorldSpec(cars=(w.CarSpec(0, AgentKind.PLAYER, 10.0, 0.0, 0.0),))); "
        "r = SceneRenderer(world); img = r.observer(world).rgb; r.close(); print(r.backend_note, 'std', float(img.std()))"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=root, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.startswith("MUJOCO_GL=") and float(out.stdout.split("std")[-1]) > 20


def test_bad_render_settings():
    with pytest.raises(ValueError, match="width"):
        RenderSettings(width=0)


def test_bench_sim_reports_its_keys():
    from controllers.bench import bench_sim

    out = bench_sim(n_cars=10, sim_seconds=1.0, render_frames=2, repeats=1)
    for key in ("realtime_factor_10_cars", "render_fps_640x480", "town_build_s", "closed_loop_factor"):
        assert out[key] > 0, key
    assert out["n_cars"] == 10 and out["gl_backend"] == os.environ["MUJOCO_GL"]
