"""Benchmark set-ups of the simulator: cars spawned on a map, a car cornering at the limit (the closed-loop
benchmark is `controllers.bench`)."""

from __future__ import annotations

import math

import mujoco
import numpy as np

from sim.car import CarParams
from sim.lanemap import Lane, LaneMap
from sim.types import AgentKind, Command
from sim.world import CarSpec, Divergence, WorldSpec, build_world, step


def spawn_cars(lanemap: LaneMap, n: int, speed: float = 8.0) -> tuple[CarSpec, ...]:
    """`n` cars, one per road lane (longest lanes first), a third of the way along; car 0 player, car 1 observer."""
    lanes = sorted(
        (ln for ln in lanemap.lanes if ln.intersection_id == -1 and ln.length > 30.0),
        key=lambda ln: (-round(ln.length), ln.lane_id),
    )
    if len(lanes) < n:
        raise ValueError(f"spawn_cars: n = {n}; the map has only {len(lanes)} road lanes longer than 30 m")
    cars = []
    for i, ln in enumerate(lanes[:n]):
        s = ln.length / 3
        p = lanemap.frenet_to_xy(ln.lane_id, np.array([s]), np.array([0.0]))[0]
        yaw = float(lanemap.lane_heading(ln.lane_id, np.array([s]))[0])
        kind = AgentKind.PLAYER if i == 0 else AgentKind.OBSERVER if i == 1 else AgentKind.AGENT
        cars.append(CarSpec(i, kind, float(p[0]), float(p[1]), yaw, speed=speed))
    return tuple(cars)


def flat_road(length: float = 400.0) -> LaneMap:
    """One straight lane along +x on flat ground (the ground plane is unbounded for contact)."""
    x = np.linspace(0.0, length, 81)
    c = np.stack([x, np.zeros_like(x)], 1)
    return LaneMap([Lane(0, c, c + [0, 1.75], c - [0, 1.75])], name="flat_road")


def cornering(speed: float, steer: float, seconds: float = 6.0, params: CarParams | None = None) -> dict:
    """One car on flat ground from `speed` [m/s] with constant `steer` [rad] and pedal 0 (driven hard).

    Returns:
        A dict with max_roll_deg and max_pitch_deg (of the body), max_rise_m (the CoM's rise above its resting
        height: a wheel off the ground lifts it), peak_accel (the largest horizontal CoM acceleration averaged
        over 0.5 s [m/s^2]), peak_accel_over_mu_g, and rolled_over (the world raised Divergence: a flipped car).
    """
    params = params or CarParams()
    world = build_world(flat_road(), WorldSpec(cars=(CarSpec(0, AgentKind.PLAYER, 5.0, 0.0, 0.0, speed=speed,
                                                             params=params),)))
    m, d, body = world.model, world.data, world.layout.body[0]
    rest_z = float(d.subtree_com[body][2])
    mujoco.mj_subtreeVel(m, d)
    vel = [d.subtree_linvel[body][:2].copy()]
    roll = pitch = rise = 0.0
    rolled = False
    for _ in range(round(seconds / world.spec.frame_dt)):
        try:
            step(world, {0: Command(steer, 0.0)})
        except Divergence:
            rolled = True
            break
        rot = d.xmat[body].reshape(3, 3)
        roll = max(roll, abs(math.atan2(rot[2, 1], rot[2, 2])))
        pitch = max(pitch, abs(math.asin(max(-1.0, min(1.0, rot[2, 0])))))
        rise = max(rise, float(d.subtree_com[body][2]) - rest_z)
        mujoco.mj_subtreeVel(m, d)
        vel.append(d.subtree_linvel[body][:2].copy())
    v = np.array(vel)
    k = round(0.5 / world.spec.frame_dt)
    accel = float((np.linalg.norm(v[k:] - v[:-k], axis=1) / (k * world.spec.frame_dt)).max()) if len(v) > k else 0.0
    return {
        "max_roll_deg": round(math.degrees(roll), 2),
        "max_pitch_deg": round(math.degrees(pitch), 2),
        "max_rise_m": round(rise, 4),
        "peak_accel": round(accel, 3),
        "peak_accel_over_mu_g": round(accel / (params.friction * 9.81), 3),
        "rolled_over": rolled,
    }
