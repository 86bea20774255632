"""Simulator benchmark: real-time factor with 10 cars (open and closed loop), the collection loop's world frames
per second with 14 cars, observer rendering speed, town build and compile time, and the hard-cornering check.
Closed loop: LaneKeeping / the scenario's drivers drive, so it lives above sim/."""

from __future__ import annotations

import os
import time
from dataclasses import replace

from controllers.build import run_episode
from controllers.lane_keeping import LaneKeeping
from sim.bench import cornering, spawn_cars
from sim.car import CarParams
from sim.control import Observation
from sim.sensors import sensor_fps
from sim.types import AgentKind
from sim.world import WorldSpec, build_world, snapshot, step


def bench_sim(
    town_seed: int = 3,
    n_cars: int = 10,
    sim_seconds: float = 20.0,
    render_frames: int = 60,
    repeats: int = 3,
    physics_dt: float | None = None,  # [s] None: the WorldSpec default
    collect_cars: int = 14,
    collect_seconds: float = 20.0,
) -> dict:
    """Measure the simulator on this machine (one core for the physics; rendering on the chosen GL backend).

    Each timing is the best of `repeats` runs (other processes only ever slow a run down).

    Returns:
        A dict with
        realtime_factor_10_cars: simulated s per wall s of `step` (physics substeps, scenery update, snapshot
            with lane ids) for `n_cars` cars replaying recorded lane-keeping commands, no rendering;
        closed_loop_factor: the same with the 10 LaneKeeping controllers run at 10 Hz in the loop;
        physics_only_factor: bare `mj_step` on the same model;
        *_cpu_time: the same per second of this thread's CPU time (what a quiet machine would show when other
            processes share the cores);
        render_fps_640x480: observer RGB frames per second (shadows, reflections, multisampling off);
        sensor_rgb_depth_seg_fps_640x480: the observer's sensor camera, RGB + depth + segmentation per frame
            (`sim.sensors`; only where the benchmark world has an observer car);
        town_build_s: `generate_town` + `build_world` (MjSpec build and compile);
        collection_frames_per_s_per_core: `collection_rate` with `collect_cars` cars (what `trajpred collect`
            reports per core), and collection_cars / collection_seconds;
        cornering_40mps_full_steer: `sim.bench.cornering` at 40 m/s and full steer (roll, rise, rolled_over);
        and the set-up (cars, seconds, physics_dt, backend, model size).
    """
    import mujoco

    from sim.render import RenderSettings, SceneRenderer
    from sim.town import generate_town

    t0 = time.perf_counter()
    lanemap = generate_town(town_seed).lanemap
    cars = spawn_cars(lanemap, n_cars)
    spec = WorldSpec(cars=cars) if physics_dt is None else WorldSpec(cars=cars, physics_dt=physics_dt)
    world = build_world(lanemap, spec)
    town_build_s = time.perf_counter() - t0
    frames = round(sim_seconds / spec.frame_dt)

    drivers = {c.agent_id: LaneKeeping(lanemap, target_speed=8.0) for c in spec.cars}
    for aid, d in drivers.items():
        d.reset(lanemap, aid)
    snap = snapshot(world)
    log = []
    t0 = time.perf_counter()
    for _ in range(frames):
        cmds = {aid: d.act(Observation(snap, aid, lanemap, snap.frame)) for aid, d in drivers.items()}
        snap = step(world, cmds)
        log.append(cmds)
    closed_s = time.perf_counter() - t0

    step_s = physics_s = render_s = step_cpu = physics_cpu = float("inf")
    for _ in range(repeats):
        world = build_world(lanemap, spec)
        t0, c0 = time.perf_counter(), time.thread_time()
        for cmds in log:
            step(world, cmds)
        step_s, step_cpu = min(step_s, time.perf_counter() - t0), min(step_cpu, time.thread_time() - c0)
        t0, c0 = time.perf_counter(), time.thread_time()
        mujoco.mj_step(world.model, world.data, nstep=frames * spec.substeps)
        physics_s, physics_cpu = min(physics_s, time.perf_counter() - t0), min(physics_cpu, time.thread_time() - c0)

    with SceneRenderer(world, RenderSettings()) as renderer:
        renderer.observer(world)
        for _ in range(repeats):
            t0 = time.perf_counter()
            for _ in range(render_frames):
                renderer.observer(world)
            render_s = min(render_s, time.perf_counter() - t0)
    sensor = sensor_fps(world, render_frames, repeats) if world.layout.observer_cameras else {}
    collect = collection_rate(town_seed, collect_cars, collect_seconds, repeats)
    return {
        **sensor,
        "collection_frames_per_s_per_core": collect["frames_per_s_per_core"],
        "collection_cars": collect["cars"],
        "collection_seconds": collect_seconds,
        "cornering_40mps_full_steer": cornering(40.0, CarParams().max_steer),
        "realtime_factor_10_cars": round(sim_seconds / step_s, 2),
        "realtime_factor_10_cars_cpu_time": round(sim_seconds / step_cpu, 2),
        "closed_loop_factor": round(sim_seconds / closed_s, 2),
        "physics_only_factor": round(sim_seconds / physics_s, 2),
        "physics_only_factor_cpu_time": round(sim_seconds / physics_cpu, 2),
        "render_fps_640x480": round(render_frames / render_s, 1),
        "town_build_s": round(town_build_s, 3),
        "n_cars": n_cars,
        "sim_seconds": sim_seconds,
        "repeats": repeats,
        "physics_dt": spec.physics_dt,
        "town_seed": town_seed,
        "gl_backend": os.environ.get("MUJOCO_GL", ""),
        "model_geoms": int(world.model.ngeom),
        "road_triangles": int(world.model.mesh_facenum.sum()),
    }


def collection_rate(town_seed: int = 3, n_cars: int = 14, seconds: float = 20.0, repeats: int = 1) -> dict:
    """World frames per CPU second of the collection loop: a `random_town` episode (player, observer and
    `n_cars - 2` autopilots, the scenario's pedestrians and construction site) run closed loop with records
    kept, as `trajpred collect` runs it (best of `repeats`; map and world build included).

    Returns:
        {"frames_per_s_per_core", "cars" (placed; a full map may take fewer), "frames"}.
    """
    from sim.scenario import get_scenario

    if n_cars < 2:
        raise ValueError(f"collection_rate: n_cars = {n_cars!r}; expected >= 2 (player and observer)")
    sc = replace(get_scenario("random_town", seed=town_seed), traffic=n_cars - 2, duration_s=float(seconds))
    best, res = float("inf"), None
    for _ in range(repeats):
        c0 = time.thread_time()
        res = run_episode(sc)
        best = min(best, time.thread_time() - c0)
    cars = sum(1 for a in res.last.agents if a.kind != AgentKind.PEDESTRIAN)
    return {"frames_per_s_per_core": round(res.n_frames / best, 1), "cars": cars, "frames": res.n_frames}
