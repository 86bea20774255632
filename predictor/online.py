"""The observer's per-frame predictor: noisy detections in range, field of view and line of sight, histories, rounds."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from predictor.base import PredictContext, Prediction
from predictor.hazards import HazardAges
from predictor.interpreter import measured_accel
from predictor.lights import LightCheck
from predictor.longitudinal import needed_decel
from predictor.track_filter import KalmanTrack
from predictor.tracking import SENSOR_NOISE, SensorNoise
from sim.sensors import PEDESTRIAN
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


def visible_agents(snapshot: Snapshot, observer_id: int, sensing_range_m: float, fov_deg: float,
                   pedestrians: bool = False) -> list[int]:
    """Ids of the vehicles (and with `pedestrians` the pedestrians) the observer sees: within range, inside
    the camera's field of view, not occluded.

    A target is occluded when every sight line from the observer to its footprint's corners and
    centre passes through a vehicle's footprint (a 2-D test; a pedestrian's footprint is a 0.6 m square,
    and pedestrians hide nothing).
    """
    obs = snapshot.agent(observer_id)
    eye = np.array([obs.x, obs.y]) + (obs.length - REAR_OVERHANG) * 0.5 * np.array([math.cos(obs.yaw), math.sin(obs.yaw)])
    cars = [a for a in snapshot.agents if a.kind != AgentKind.PEDESTRIAN and a.agent_id != observer_id]
    boxes = {a.agent_id: body_corners(a) for a in cars}
    targets_of = dict(boxes)
    if pedestrians:
        for a in snapshot.agents:
            if a.kind == AgentKind.PEDESTRIAN:
                targets_of[a.agent_id] = np.array([a.x, a.y]) + 0.3 * np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]])
    out = []
    for a in [a for a in snapshot.agents if a.agent_id in targets_of]:
        rel = np.array([a.x, a.y]) - eye
        dist = float(np.hypot(*rel))
        bearing = math.atan2(rel[1], rel[0]) - obs.yaw
        bearing = (bearing + math.pi) % (2 * math.pi) - math.pi
        if dist > sensing_range_m or abs(bearing) > math.radians(fov_deg) / 2:
            continue
        targets = np.concatenate([targets_of[a.agent_id], targets_of[a.agent_id].mean(axis=0, keepdims=True)])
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


WARN_BRAKING = 0.5  # [m/s^2] no red-light warning for a car measured to brake at least this hard (it is stopping)
WARN_PROBABILITY = 0.5  # a warning needs the modes that cross the RED line to be at least this likely together
# A warning needs its condition in this many consecutive prediction rounds (0.3 s at 10 Hz): a one-round flicker of the
# crossing modes is no warning. Chosen on training towns 3000-3059: 1 / 0 / 0 false warnings of 22 normal red stops at
# 1 / 3 / 5 rounds, 4 of 11 offences warned at each, the first warning 0.2 s later at 3 rounds.
WARN_ROUNDS = 3
# A warning needs the car to be past the point where a comfortable stop is still possible: stopping at the line from
# the detected speed v at the distance d would take at least v^2 / (2 d) >= WARN_DECEL. A car that can still stop
# gently is not yet running the light (the "dilemma zone" of signal design; 2.5 m/s^2 is comfortable braking). Chosen
# on training towns 3000-3179 (71 normal red stops, 23 offences): 2 / 0 false warnings at 0 / 2.5 m/s^2, 14 of 23
# offences warned at both; the first warning of each comes 0-0.6 s later.
WARN_DECEL = 2.5  # [m/s^2]
MAX_MISSED = 5  # [frames] a track survives this many frames without a detection (the tracker bridges them)
PED_STANDING = 0.3  # [m/s] a pedestrian slower than this is predicted to stand


def pedestrian_path(x: float, y: float, vx: float, vy: float, horizon: int, dt: float, lanemap=None) -> np.ndarray:
    """Predicted positions (horizon + 1, 2) [m] of a pedestrian, row 0 now: walking on at its velocity.

    Crosswalk-aware: on a crosswalk (within its width of the centre segment) the walk follows the
    crosswalk's direction (the side of the velocity) and ends at its far end; a slow pedestrian stands.
    """
    p, v = np.array([x, y], dtype=float), np.array([vx, vy], dtype=float)
    speed = float(np.hypot(*v))
    t = np.arange(horizon + 1)[:, None] * dt
    if speed < PED_STANDING:
        return np.repeat(p[None], horizon + 1, axis=0)
    for cw in getattr(lanemap, "crosswalks", ()) if lanemap is not None else ():
        a, b = np.asarray(cw.p0, dtype=float), np.asarray(cw.p1, dtype=float)
        e = b - a
        length = float(np.hypot(*e))
        if length < 1e-6:
            continue
        u = e / length
        along, across = float((p - a) @ u), float(u[0] * (p - a)[1] - u[1] * (p - a)[0])
        if -0.5 <= along <= length + 0.5 and abs(across) <= cw.width:
            sign = 1.0 if v @ u >= 0 else -1.0
            end = length if sign > 0 else 0.0
            s = np.clip(along + sign * speed * t[:, 0], min(along, end), max(along, end))
            return a + s[:, None] * u + across * np.array([-u[1], u[0]])
    return p + t * v


class OnlinePredictor:
    """Each frame: detect, track, predict every tracked vehicle with every method.

    Sensor model (`sensor`, on by default, the same for every method): each visible vehicle and
    pedestrian (range, field of view, 2-D line of sight) is detected with Gaussian position and heading
    noise and a chance of being missed; no speed is measured. The tracking front end
    (`predictor.track_filter.KalmanTrack`, the Kalman filter of `predictor.tracking` run frame by frame)
    turns the detections into the (x, y, yaw, v) history every method gets: its last `t_obs` filtered
    states; a track survives MAX_MISSED frames without a detection. With `sensor=None` detections are
    exact (the simulator's pose and speed).

    The moving-obstacle term of a round uses the previous round's predictions of the other vehicles
    (of the first predictor), shifted one frame so row k is at t + (k + 1) dt; vehicles without one enter
    as constant-velocity extrapolations of their tracked state, the observer as its own plan
    (`update(..., ego_plan=...)`, else constant velocity). Pedestrians are predicted by `pedestrian_path`
    and handed to the predictors in `PredictContext.pedestrians`. The context also carries how long each
    light's stop phase (from AMBER on) and each pedestrian's walk onto the road (its PED_LOOK_S path reaches the
    drivable area) have been observed (`light_ages`, `pedestrian_ages` [s]; inf when the start was not seen), so
    that a driver is not expected to brake for a hazard younger than a reaction time. Deterministic for a given
    seed and snapshot sequence.

    Args:
        lanemap: the road map (or None).
        predictors: the methods to run (each through its `predict_many`: batched for the network).
        sensing_range_m: detection range [m].
        fov_deg: horizontal field of view of the observer's camera [deg], centred on its heading.
        sensor: the detection noise (`predictor.tracking.SensorNoise`), or None for exact detections.
        seed: seed of the noise.
        t_obs: history length [frames] before a vehicle is predicted.
        horizon: predicted points per vehicle.
        obstacles: static obstacle polygons (4, 2) [m] known to the observer.
        warn_speed: a RED line crossed by modes that are together at least WARN_PROBABILITY likely, at a
            weighted mean speed faster than this [m/s], raises a warning, unless the vehicle is measured to
            brake harder than WARN_BRAKING (the offence warning is for cars that keep going) or could still stop at
            the line braking gently (below WARN_DECEL), once that holds in WARN_ROUNDS consecutive rounds.
        perception: a camera front end (`predictor.mot.CameraPerception`: rendered depth and segmentation,
            detector, multi-object tracker) used instead of the simulator's states; then the histories are
            the tracker's states keyed by its own track ids, and `sensor` and `sensing_range_m` are unused.
        check_lights: check each light's phases against the tracked vehicles' stop-line crossings
            (`predictor.lights.LightCheck`; `light_check.report()` says what it saw) and pass a light they
            contradict on as GREEN; off: the phases as the snapshot gives them.
    """

    def __init__(self, lanemap, predictors: list, sensing_range_m: float = 60.0, fov_deg: float = 90.0,
                 sensor: SensorNoise | None = SENSOR_NOISE, seed: int = 0, t_obs: int = 40,
                 horizon: int = 40, obstacles: tuple = (), warn_speed: float = 3.0, perception=None,
                 check_lights: bool = True):
        if not predictors:
            raise ValueError("OnlinePredictor.predictors is empty; expected at least one predictor")
        if not (sensing_range_m > 0):
            raise ValueError(f"OnlinePredictor.sensing_range_m = {sensing_range_m!r}; expected > 0 [m]")
        if not (0 < fov_deg <= 360):
            raise ValueError(f"OnlinePredictor.fov_deg = {fov_deg!r}; expected in (0, 360] [deg]")
        if sensor is not None and not isinstance(sensor, SensorNoise):
            raise ValueError(f"OnlinePredictor.sensor = {sensor!r}; expected a SensorNoise or None")
        if int(t_obs) != t_obs or t_obs < 2:
            raise ValueError(f"OnlinePredictor.t_obs = {t_obs!r}; expected an integer >= 2")
        self.lanemap, self.predictors = lanemap, list(predictors)
        self.sensing_range_m, self.fov_deg = float(sensing_range_m), float(fov_deg)
        self.sensor = sensor
        self.t_obs, self.horizon, self.obstacles = int(t_obs), int(horizon), tuple(obstacles)
        self.warn_speed = float(warn_speed)
        self._rng = np.random.default_rng(seed)
        self._tracks: dict[int, deque] = {}  # id -> (frame, x, y, yaw, speed) states (filtered), newest last
        self._filters: dict[int, KalmanTrack] = {}
        self._seen: dict[int, int] = {}  # id -> frame of its last detection
        self._prev: dict[int, tuple[int, np.ndarray]] = {}
        self.warnings: list[RedLightWarning] = []
        self.last_warnings: list[RedLightWarning] = []
        self._warn_run: dict[tuple[int, int, str], tuple[int, int]] = {}  # (agent, stop, method) -> (frame, rounds)
        self._round_frame: int | None = None  # the previous prediction round's frame
        self.detections: list[Detection] = []
        self.perception = perception
        self._hazards = HazardAges(lanemap)  # how long each light's stop phase and pedestrian's walk have been seen
        self.light_check = LightCheck(lanemap) if lanemap is not None and check_lights else None

    def detect(self, snapshot: Snapshot, observer_id: int) -> list[Detection]:
        """Detections of the visible vehicles and pedestrians (sorted by id, so the noise draws are deterministic).

        With a sensor model the speed is NaN (not measured) and a missed detection is left out.
        """
        out = []
        for aid in visible_agents(snapshot, observer_id, self.sensing_range_m, self.fov_deg, pedestrians=True):
            a = snapshot.agent(aid)
            if self.sensor is None:
                out.append(Detection(aid, snapshot.frame, a.x, a.y, a.yaw, max(0.0, a.speed)))
                continue
            z = self._rng.standard_normal(3)
            if self._rng.random() < self.sensor.drop_prob:
                continue
            sp, sy = self.sensor.pos_sigma, self.sensor.heading_sigma
            out.append(Detection(aid, snapshot.frame, a.x + sp * z[0], a.y + sp * z[1], a.yaw + sy * z[2], math.nan))
        return out

    def _history(self, aid: int) -> np.ndarray:
        """(t_obs, 4) history (x, y, yaw, v) of a track: its last t_obs states, yaw continuous."""
        hist = np.array(self._tracks[aid], dtype=float)[-self.t_obs:, 1:5]
        hist[:, 2] = np.unwrap(hist[:, 2])
        return hist

    def _track(self, f: int, dets: dict[int, Detection], dt: float) -> None:
        """Extend every track by frame f: the detection (exact) or the filter's state (sensor model)."""
        for aid, d in dets.items():
            tr = self._tracks.get(aid)
            if tr is None or (self.sensor is None and tr[-1][0] != f - 1):
                tr = self._tracks[aid] = deque(maxlen=self.t_obs)
                if self.sensor is not None:
                    self._filters[aid] = KalmanTrack(np.array([d.x, d.y]), d.yaw)
            self._seen[aid] = f
        for aid, tr in list(self._tracks.items()):
            if f - self._seen[aid] > (0 if self.sensor is None else MAX_MISSED):
                del self._tracks[aid]
                self._filters.pop(aid, None)
                continue
            if self.sensor is None:
                d = dets[aid]
                tr.append((f, d.x, d.y, d.yaw, d.speed))
                continue
            kf = self._filters[aid]
            if tr:
                d = dets.get(aid)
                kf.step(dt, np.array([d.x, d.y]) if d else np.full(2, np.nan), d.yaw if d else math.nan)
            tr.append((f, *kf.state()[:4]))

    def _perceive(self, snapshot: Snapshot, observer_id: int) -> dict[int, AgentKind]:
        """The camera path: the tracker's confirmed tracks extend the histories (by track id); their kinds."""
        f = snapshot.frame
        states = self.perception.observe(snapshot, observer_id)
        self.detections = [Detection(s.track_id, f, s.x, s.y, s.yaw, s.speed) for s in states]
        for s in states:
            tr = self._tracks.get(s.track_id)
            if tr is None or tr[-1][0] != f - 1:
                tr = self._tracks[s.track_id] = deque(maxlen=self.t_obs)
            tr.append((f, s.x, s.y, s.yaw, s.speed))
        alive = {s.track_id for s in states}
        for tid in [t for t in self._tracks if t not in alive]:
            del self._tracks[tid]
        return {s.track_id: AgentKind.PEDESTRIAN if s.kind == PEDESTRIAN else AgentKind.AGENT for s in states}

    def _ready(self, aid: int) -> bool:
        return len(self._tracks[aid]) >= self.t_obs

    def update(self, snapshot: Snapshot, observer_id: int, ego_plan: np.ndarray | None = None
               ) -> dict[int, dict[str, Prediction]]:
        """Run one round; returns {agent_id: {method: Prediction}} for the vehicles with a full history.

        Args:
            snapshot: the current frame.
            observer_id: the observing car's id.
            ego_plan: the observer's own planned positions (H, 2) [m], row k at t + (k + 1) dt, if known.
        """
        f, dt = snapshot.frame, FRAME_DT
        if self.perception is not None:
            kinds = self._perceive(snapshot, observer_id)
        else:
            dets = {d.agent_id: d for d in self.detect(snapshot, observer_id)}
            self.detections = list(dets.values())
            self._track(f, dets, dt)
            kinds = {a.agent_id: a.kind for a in snapshot.agents}
        live = sorted(aid for aid in self._tracks if len(self._tracks[aid]) >= 3)
        cars = [aid for aid in live if kinds.get(aid) != AgentKind.PEDESTRIAN]
        peds = [aid for aid in live if kinds.get(aid) == AgentKind.PEDESTRIAN]
        hists = {aid: self._history(aid) for aid in cars}
        ready = sorted(aid for aid in hists if self._ready(aid))
        pedestrians = {}
        for aid in peds:
            x, y, yaw, v = self._tracks[aid][-1][1:5]
            pedestrians[aid] = pedestrian_path(x, y, v * math.cos(yaw), v * math.sin(yaw), self.horizon, dt,
                                               self.lanemap)
        others_all = self._others(f, hists, snapshot.agent(observer_id), ego_plan, dt)
        phases = snapshot.light_phases
        if self.light_check is not None:  # a light whose phases the observed traffic contradicts is passed on as GREEN
            phases = self.light_check.update(f, dt, {aid: h[-1, :2] for aid, h in hists.items()}, phases)
        light_ages, ped_ages = self._hazards.update(f, phases, pedestrians, dt)
        ctxs = [PredictContext(lanemap=self.lanemap, frame=f, light_phases=phases,
                               obstacles=self.obstacles, others={k: v for k, v in others_all.items() if k != aid},
                               others_pos={k: h[-1, :2] for k, h in hists.items() if k != aid},
                               pedestrians=pedestrians, dt=dt, light_ages=light_ages, pedestrian_ages=ped_ages,
                               agent_id=aid)
                for aid in ready]
        hist_list = [hists[aid] for aid in ready]
        out: dict[int, dict[str, Prediction]] = {aid: {} for aid in ready}
        for pred in self.predictors:
            preds = pred.predict_many(hist_list, self.horizon, ctxs) if ready else []
            for aid, p in zip(ready, preds):
                out[aid][pred.name] = p
        first = self.predictors[0].name
        self._prev = {aid: (f, out[aid][first].points) for aid in ready if first in out[aid]}
        self.last_warnings = []
        prev_round, self._round_frame = self._round_frame, f
        runs: dict[tuple[int, int, str], tuple[int, int]] = {}
        for aid in ready:
            braking = measured_accel(hists[aid]) < -WARN_BRAKING  # a braking car is taken to be stopping
            speed = float(hists[aid][-1, 3])
            for name, p in out[aid].items():
                for rc in p.info.get("red_crossings", ()):
                    # the longitudinal model's needed deceleration, to the line itself (it keeps a 0.5 m margin)
                    committed = needed_decel(rc.distance + 0.5, speed) >= WARN_DECEL
                    if rc.speed > self.warn_speed and rc.probability >= WARN_PROBABILITY and not braking \
                            and committed:
                        last, count = self._warn_run.get((aid, rc.stop_id, name), (None, 0))
                        count = count + 1 if last is not None and last == prev_round else 1
                        runs[(aid, rc.stop_id, name)] = (f, count)
                        if count >= WARN_ROUNDS:
                            self.last_warnings.append(RedLightWarning(aid, f, rc.stop_id, rc.distance,
                                                                      speed, rc.speed, name))
        self._warn_run = runs
        self.warnings += self.last_warnings
        return out

    def _others(self, frame: int, hists: dict[int, np.ndarray], observer: AgentState, ego_plan, dt: float
                ) -> dict[int, np.ndarray]:
        """Aligned previous-round predictions (or constant-velocity tracks) of every tracked vehicle and the observer."""
        steps = np.arange(1, self.horizon + 1)[:, None] * dt
        out = {}
        for aid, h in hists.items():
            prev = self._prev.get(aid)
            if prev is not None and prev[0] == frame - 1 and len(prev[1]) >= 2:
                p = prev[1]
                out[aid] = np.concatenate([p[1:], p[-1:] + (p[-1] - p[-2])])[: self.horizon]
            else:
                x, y, yaw, v = h[-1]
                out[aid] = np.array([x, y]) + v * steps * np.array([math.cos(yaw), math.sin(yaw)])
        o = observer
        if ego_plan is not None:
            out[o.agent_id] = np.asarray(ego_plan, dtype=float)[: self.horizon]
        else:
            out[o.agent_id] = np.array([o.x, o.y]) + o.speed * steps * np.array([math.cos(o.yaw), math.sin(o.yaw)])
        return out
