"""Benchmark set-ups of the simulator: cars spawned on a map (the closed-loop benchmark is `controllers.bench`)."""

from __future__ import annotations

import numpy as np

from sim.lanemap import LaneMap
from sim.types import AgentKind
from sim.world import CarSpec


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
