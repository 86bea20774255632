"""The observer's per-frame predictor: noisy detections in range, field of view and line of sight, histories, rounds."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from predictor.base import PredictContext, Prediction
from sim.types import FRAME_DT, AgentKind, AgentState, Snapshot

REAR_OVERHANG = 1.0  # [m] rear axle to the rear bumper, to place a body rectangle around the reported pose


@dataclass(frozen=True)
class Detection:
    """One detected vehicle at one frame: noisy pose and speed (world frame)."""

    agent_id: int
    frame: int
    x: float  # [m]
    y: float  # [m]
    yaw: float  # [rad]
    speed: float  # [m/s]


@dataclass(frozen=True)
class RedLightWarning:
    """A vehicle whose optimized prediction crosses a RED stop line at speed (a likely red-light offence)."""

    agent_id: int
    frame: int
    stop_id: int
    distance: float  # [m] current distance before the stop line
    speed: float  # [m/s] detected speed now
    crossing_speed: float  # [m/s] predicted speed at the line
    method: str


def body_corners(a: AgentState) -> np.ndarray:
    """(4, 2) [m] corners of a vehicle's footprint from its rear-axle pose, length and width."""
    c, s = math.cos(a.yaw), math.sin(a.yaw)
    fwd, left = np.array([c, s]), np.array([-s, c])
    back = np.array([a.x, a.y]) - REAR_OVERHANG * fwd
    front = back + a.length * fwd
    hw = 0.5 * a.width * left
    return np.array([back - hw, front - hw, front + hw, back + hw])


def _segments_cross(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """Whether segments p0-p1 (K, 2) properly cross segments q0-q1 (E, 2): (K, E) bool."""

    def orient(a, b, c):
        return (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0])

    P0, P1 = p0[:, None], p1[:, None]
    Q0, Q1 = q0[None], q1[None]
    return (orient(P0, P1, Q0) * orient(P0, P1, Q1) < 0) & (orient(Q0, Q1, P0) * orient(Q0, Q1, P1) < 0)


def visible_agents(snapshot: Snapshot, observer_id: int, sensing_range_m: float, fov_deg: float) -> list[int]:
    """Ids of the vehicles the observer sees: within range, inside the camera's field of view, not occluded.

    A vehicle is occluded when every sight line from the observer to its footprint's corners and
    centre passes through another vehicle's footprint (a 2-D test).
    """
    obs = snapshot.agent(observer_id)
    eye = np.array([obs.x, obs.y]) + (obs.length - REAR_OVERHANG) * 0.5 * np.array([math.cos(obs.yaw), math.sin(obs.yaw)])
    cars = [a for a in snapshot.agents if a.kind != AgentKind.PEDESTRIAN and a.agent_id != observer_id]
    boxes = {a.agent_id: body_corners(a) for a in cars}
    out = []
    for a in cars:
        rel = np.array([a.x, a.y]) - eye
        dist = float(np.hypot(*rel))
        bearing = math.atan2(rel[1], rel[0]) - obs.yaw
        bearing = (bearing + math.pi) % (2 * math.pi) - math.pi
        if dist > sensing_range_m or abs(bearing) > math.radians(fov_deg) / 2:
            continue
        targets = np.concatenate([boxes[a.agent_id], boxes[a.agent_id].mean(axis=0, keepdims=True)])
        blockers = [b for k, b in boxes.items() if k != a.agent_id]
        if not blockers:
            out.append(a.agent_id)
            continue
        edges0 = np.concatenate([b for b in blockers])
        edges1 = np.concatenate([np.roll(b, -1, axis=0) for b in blockers])
        hidden = _segments_cross(np.repeat(eye[None], len(targets), 0), targets, edges0, edges1).any(axis=1)
        if not hidden.all():
            out.append(a.agent_id)
    return sorted(out)


class OnlinePredictor:
    """Each frame: detect, extend the per-agent histories, predict every visible vehicle with every method.

    The moving-obstacle term of a round uses the previous round's predictions of the other vehicles
    (of the first predictor), shifted one frame so row k is at t + (k + 1) dt; vehicles without one
    (and the observer itself) enter as constant-velocity extrapolations. Histories restart after a
    frame without a detection. Deterministic for a given seed and snapshot sequence.

    Args:
        lanemap: the road map (or None).
        predictors: the methods to run (each through its `predict_many`: batched for the network).
        sensing_range_m: detection range [m].
        fov_deg: horizontal field of view of the observer's camera [deg], centred on its heading.
        noise_std: Gaussian detection noise (position [m], yaw [rad], speed [m/s]).
        seed: seed of the noise.
        t_obs: history length [frames] before a vehicle is predicted.
        horizon: predicted points per vehicle.
        obstacles: static obstacle polygons (4, 2) [m] known to the observer.
        warn_speed: a predicted RED crossing faster than this [m/s] raises a warning.
    """

    def __init__(self, lanemap, predictors: list, sensing_range_m: float = 60.0, fov_deg: float = 90.0,
                 noise_std: tuple[float, float, float] = (0.0, 0.0, 0.0), seed: int = 0, t_obs: int = 40,
                 horizon: int = 40, obstacles: tuple = (), warn_speed: float = 3.0):
        if not predictors:
            raise ValueError("OnlinePredictor.predictors is empty; expected at least one predictor")
        if not (sensing_range_m > 0):
            raise ValueError(f"OnlinePredictor.sensing_range_m = {sensing_range_m!r}; expected > 0 [m]")
        if not (0 < fov_deg <= 360):
            raise ValueError(f"OnlinePredictor.fov_deg = {fov_deg!r}; expected in (0, 360] [deg]")
        if len(noise_std) != 3 or any(not (s >= 0) for s in noise_std):
            raise ValueError(f"OnlinePredictor.noise_std = {noise_std!r}; expected (pos m, yaw rad, speed m/s) >= 0")
        if int(t_obs) != t_obs or t_obs < 2:
            raise ValueError(f"OnlinePredictor.t_obs = {t_obs!r}; expected an integer >= 2")
        self.lanemap, self.predictors = lanemap, list(predictors)
        self.sensing_range_m, self.fov_deg = float(sensing_range_m), float(fov_deg)
        self.noise_std = tuple(float(s) for s in noise_std)
        self.t_obs, self.horizon, self.obstacles = int(t_obs), int(horizon), tuple(obstacles)
        self.warn_speed = float(warn_speed)
        self._rng = np.random.default_rng(seed)
        self._hist: dict[int, deque] = {}
        self._last_frame: dict[int, int] = {}
        self._prev: dict[int, tuple[int, np.ndarray]] = {}
        self.warnings: list[RedLightWarning] = []
        self.last_warnings: list[RedLightWarning] = []
        self.detections: list[Detection] = []

    def detect(self, snapshot: Snapshot, observer_id: int) -> list[Detection]:
        """Noisy detections of the visible vehicles (sorted by id, so the noise draws are deterministic)."""
        sp, sy, sv = self.noise_std
        out = []
        for aid in visible_agents(snapshot, observer_id, self.sensing_range_m, self.fov_deg):
            a = snapshot.agent(aid)
            n = self._rng.standard_normal(4)
            out.append(Detection(aid, snapshot.frame, a.x + sp * n[0], a.y + sp * n[1], a.yaw + sy * n[2],
                                 max(0.0, a.speed + sv * n[3])))
        return out

    def _others(self, frame: int, dets: dict[int, Detection], observer: AgentState, dt: float) -> dict[int, np.ndarray]:
        """Aligned previous-round predictions (or constant-velocity tracks) of every detected vehicle and the observer."""
        steps = np.arange(1, self.horizon + 1)[:, None] * dt
        out = {}
        for aid, d in dets.items():
            prev = self._prev.get(aid)
            if prev is not None and prev[0] == frame - 1 and len(prev[1]) >= 2:
                p = prev[1]
                out[aid] = np.concatenate([p[1:], p[-1:] + (p[-1] - p[-2])])[: self.horizon]
            else:
                out[aid] = np.array([d.x, d.y]) + d.speed * steps * np.array([math.cos(d.yaw), math.sin(d.yaw)])
        o = observer
        out[o.agent_id] = np.array([o.x, o.y]) + o.speed * steps * np.array([math.cos(o.yaw), math.sin(o.yaw)])
        return out

    def update(self, snapshot: Snapshot, observer_id: int) -> dict[int, dict[str, Prediction]]:
        """Run one round; returns {agent_id: {method: Prediction}} for the vehicles with a full history."""
        dets = {d.agent_id: d for d in self.detect(snapshot, observer_id)}
        self.detections = list(dets.values())
        for aid, d in dets.items():
            if self._last_frame.get(aid) != snapshot.frame - 1:
                self._hist[aid] = deque(maxlen=self.t_obs)
            self._hist[aid].append((d.x, d.y, d.yaw, d.speed))
            self._last_frame[aid] = snapshot.frame
        for aid in [k for k in self._hist if k not in dets]:
            del self._hist[aid]
        ready = sorted(aid for aid in dets if len(self._hist[aid]) >= self.t_obs)
        dt = FRAME_DT
        others_all = self._others(snapshot.frame, dets, snapshot.agent(observer_id), dt)
        hists = [self._unwrap(np.array(self._hist[aid])) for aid in ready]
        ctxs = [PredictContext(lanemap=self.lanemap, frame=snapshot.frame, light_phases=snapshot.light_phases,
                               obstacles=self.obstacles, others={k: v for k, v in others_all.items() if k != aid},
                               others_pos={k: np.array([d.x, d.y]) for k, d in dets.items() if k != aid}, dt=dt)
                for aid in ready]
        out: dict[int, dict[str, Prediction]] = {aid: {} for aid in ready}
        for pred in self.predictors:
            preds = pred.predict_many(hists, self.horizon, ctxs) if ready else []
            for aid, p in zip(ready, preds):
                out[aid][pred.name] = p
        first = self.predictors[0].name
        self._prev = {aid: (snapshot.frame, out[aid][first].points) for aid in ready if first in out[aid]}
        self.last_warnings = []
        for aid in ready:
            for name, p in out[aid].items():
                for rc in p.info.get("red_crossings", ()):
                    if rc.speed > self.warn_speed:
                        self.last_warnings.append(RedLightWarning(aid, snapshot.frame, rc.stop_id, rc.distance,
                                                                  dets[aid].speed, rc.speed, name))
        self.warnings += self.last_warnings
        return out

    @staticmethod
    def _unwrap(hist: np.ndarray) -> np.ndarray:
        """Make the yaw column continuous (detections may wrap at +-pi)."""
        hist = hist.copy()
        hist[:, 2] = np.unwrap(hist[:, 2])
        return hist
