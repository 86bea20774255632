"""Multi-object tracking of camera detections: gated Hungarian association, own track ids, births and deaths.

Each frame every track is predicted one step by its `predictor.track_filter.KalmanTrack` (the same
filter and fitted noise the truth path uses) on the footprint's centre, so a front/back flip of a car's
hypothesis does not move the filtered position; detections of the same class are assigned to tracks by
`scipy.optimize.linear_sum_assignment` on a cost of position distance plus a heading term, with a gate
(unassignable pairs cost more than any assignment). A car detection's pose hypotheses (which axis is
the length, which end the front) are resolved against the track: the axis nearest the predicted
heading (mod pi) in the track's direction is the update, and which end is the front is a decaying vote
of the detections' front/back scores and of a velocity against the heading; enough evidence turns the
track round (a car first seen end-on or cut by the border may start backwards). Unassigned detections start tentative tracks, confirmed after `confirm_hits` hits within
their first frames; a track dies after `max_missed` frames without a detection. Track ids count up
from 1 and are never reused. Deterministic: no randomness, detections in the order given.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from predictor.detector import Box, BoxDetection, DetectorParams, detect
from predictor.track_filter import KalmanTrack
from predictor.tracking import TrackerParams
from sim.geometry import wrap_angle
from sim.sensors import PEDESTRIAN
from sim.types import FRAME_DT

_BIG = 1e6
# Measurement noise a little above the detector's on training towns 3, 7, 11 (30 s each, cars within 40 m:
# position median 0.005-0.02 m, p95 0.04-0.26 m; heading p95 0.2-1.6 deg); the process noise is the fitted
# one of the truth path.
CAMERA_FILTER = TrackerParams(pos_sigma=0.05, heading_sigma=math.radians(0.5))


@dataclass(frozen=True)
class MotParams:
    """Association and track management."""

    car_gate: float = 3.0  # [m] largest distance of a car detection from its track's prediction
    ped_gate: float = 1.5  # [m] the same for pedestrians
    heading_weight: float = 1.0  # [m/rad] heading difference cost of a car hypothesis
    confirm_hits: int = 3  # detections before a track is reported
    max_missed: int = 5  # [frames] a track survives this many frames without a detection
    flip_evidence: float = 2.5  # decaying vote (0.8 per frame) at which a car track's front and back swap
    flip_speed: float = 2.0  # [m/s] from this speed a velocity against the heading votes for a swap
    filter: TrackerParams = CAMERA_FILTER  # the Kalman filter's noise

    def __post_init__(self) -> None:
        for name in ("car_gate", "ped_gate"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"MotParams.{name} = {v!r}; expected a finite value > 0 [m]")
        for name in ("confirm_hits", "max_missed"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise ValueError(f"MotParams.{name} = {v!r}; expected an integer >= 1")


@dataclass(frozen=True)
class TrackState:
    """One reported track at one frame (world frame; a car's rear-axle centre, a pedestrian's centre)."""

    track_id: int
    kind: int  # sim.sensors.CAR or PEDESTRIAN
    x: float  # [m]
    y: float  # [m]
    yaw: float  # [rad]
    speed: float  # [m/s]
    length: float  # [m]
    width: float  # [m]
    detected: bool  # a detection updated it this frame


class _Track:
    def __init__(self, tid: int, kind: int, box: Box, frame: int, params: TrackerParams) -> None:
        self.id, self.kind, self.box = tid, kind, box
        self.kf = KalmanTrack(np.array([box.cx, box.cy]), box.yaw, params)
        self.hits, self.missed, self.born = 1, 0, frame
        self.flip = 0.0  # decaying evidence that the front is the back

    def predicted(self, dt: float) -> tuple[np.ndarray, float]:
        x = self.kf.x
        return x[0] + dt * x[1] + 0.5 * dt * dt * x[2], float(self.kf.y[0] + dt * self.kf.y[1])


def _heading_gap(a: float, b: float) -> float:
    if not (math.isfinite(a) and math.isfinite(b)):
        return 0.0
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi)


class MultiObjectTracker:
    """Tracks detections over frames; `step(frame, detections, dt)` returns the confirmed tracks.

    Args:
        params: association and track management.
        rear_offset: [m] a car footprint's centre to its rear axle (length / 2 - rear overhang).
    """

    def __init__(self, params: MotParams | None = None, rear_offset: float = 1.35) -> None:
        self.p = params or MotParams()
        self.rear_offset = float(rear_offset)  # [m] footprint centre to the rear axle (the reported point)
        self._tracks: list[_Track] = []
        self._next_id = 1

    def _match_cost(self, trk: _Track, det: BoxDetection, dt: float) -> tuple[float, Box]:
        if trk.kind != det.kind:
            return _BIG, det.best
        pos, yaw = trk.predicted(dt)
        gate = self.p.ped_gate if det.kind == PEDESTRIAN else self.p.car_gate
        best, best_cost = det.best, _BIG
        for box in det.hypotheses:  # the axis by the heading mod pi; which end is the front is voted on
            d = float(np.hypot(box.cx - pos[0], box.cy - pos[1]))
            gap = _heading_gap(box.yaw, yaw)
            cost = d + self.p.heading_weight * min(gap, math.pi - gap) + 0.1 * box.score
            if d <= gate and cost < best_cost:
                best, best_cost = box, cost
        return best_cost, best

    def _in_direction(self, trk: _Track, det: BoxDetection, box: Box) -> tuple[Box, float]:
        """The box (or its twin of the opposite direction) that runs the track's way, and this frame's
        evidence that the track's front is its back: the detection's preference for the other twin (score
        difference, in [-1, 1]) plus 1 for a velocity against the heading (-1 along it)."""
        yaw = float(trk.kf.y[0])
        twin = next((b for b in det.hypotheses if abs(b.cx - box.cx) < 1e-6 and abs(b.cy - box.cy) < 1e-6
                     and _heading_gap(b.yaw, box.yaw) > 3.0), None)
        if twin is None or not math.isfinite(box.yaw):
            return box, 0.0
        same, other = (box, twin) if _heading_gap(box.yaw, yaw) <= math.pi / 2 else (twin, box)
        vote = float(np.clip(same.score - other.score, -1.0, 1.0))
        v = trk.kf.x[1]
        if float(np.hypot(*v)) > self.p.flip_speed:
            vote += 1.0 if v @ np.array([math.cos(yaw), math.sin(yaw)]) < 0 else -1.0
        trk.flip = 0.8 * trk.flip + vote
        if trk.flip > self.p.flip_evidence:  # the evidence says the track runs backwards: turn it round
            trk.kf.y[0] += math.pi
            trk.flip = 0.0
            same = other
        return same, vote

    def step(self, frame: int, detections: list[BoxDetection], dt: float) -> list[TrackState]:
        """Associate this frame's detections, update, give birth and death; the confirmed tracks (by id)."""
        tracks = self._tracks
        costs = np.full((len(tracks), len(detections)), _BIG)
        boxes: dict[tuple[int, int], Box] = {}
        for i, trk in enumerate(tracks):
            for j, det in enumerate(detections):
                costs[i, j], boxes[i, j] = self._match_cost(trk, det, dt)
        pairs = {}
        if costs.size:
            for i, j in zip(*linear_sum_assignment(costs)):
                if costs[i, j] < _BIG:
                    pairs[int(i)] = int(j)
        used = set(pairs.values())
        survivors = []
        for i, trk in enumerate(tracks):
            j = pairs.get(i)
            if j is None:
                trk.kf.step(dt, np.full(2, np.nan), math.nan)
                trk.missed += 1
                if trk.missed > self.p.max_missed or trk.hits < self.p.confirm_hits:
                    continue  # dead (a tentative track dies at its first miss)
            else:
                box = boxes[i, j]
                if trk.kind != PEDESTRIAN:
                    box, _ = self._in_direction(trk, detections[j], box)
                yaw = box.yaw
                if math.isfinite(yaw):  # continuous with the track (the filter wraps the innovation too)
                    yaw = float(trk.kf.y[0] + (yaw - trk.kf.y[0] + math.pi) % (2 * math.pi) - math.pi)
                trk.kf.step(dt, np.array([box.cx, box.cy]), yaw)
                trk.box, trk.hits, trk.missed = box, trk.hits + 1, 0
            survivors.append(trk)
        for j, det in enumerate(detections):
            if j not in used:
                survivors.append(_Track(self._next_id, det.kind, det.best, frame, self.p.filter))
                self._next_id += 1
        self._tracks = survivors
        out = []
        for trk in sorted(survivors, key=lambda t: t.id):
            if trk.hits < self.p.confirm_hits:
                continue
            cx, cy, yaw, v, _ = trk.kf.state()
            yaw = float(wrap_angle(yaw))
            if trk.kind == PEDESTRIAN:  # no heading is measured: the walking direction and speed of the velocity
                vel = trk.kf.x[1]
                v = float(np.hypot(*vel))
                yaw = math.atan2(vel[1], vel[0]) if v > 1e-9 else 0.0
            back = 0.0 if trk.kind == PEDESTRIAN else self.rear_offset
            x, y = cx - back * math.cos(yaw), cy - back * math.sin(yaw)
            out.append(TrackState(trk.id, trk.kind, x, y, yaw, v, trk.box.length, trk.box.width, trk.missed == 0))
        return out




class CameraPerception:
    """The camera front end of the online predictor: render, detect, track; `observe` once per frame.

    Args:
        sensor: a `sim.sensors.SensorCamera` of `world` (its GL context is reused every frame).
        world: the world the sensor renders (its current state is the snapshot's).
        detector: detection limits and class geometry.
        params: association and track management.
    """

    def __init__(self, sensor, world, detector=None, params: MotParams | None = None) -> None:
        self.sensor, self.world = sensor, world
        self.detector = detector or DetectorParams()
        d = self.detector
        self.tracker = MultiObjectTracker(params, rear_offset=d.car_length / 2 - d.rear_overhang)
        self.last_detections: list[BoxDetection] = []
        self.last_tracks: list[TrackState] = []
        self.last_frame = None  # the last sim.sensors.CameraFrame
        self._frame: int | None = None

    def observe(self, snapshot, observer_id: int) -> list[TrackState]:
        """The confirmed tracks after this frame's image (the observer id is the sensor's car: unused)."""
        dt = FRAME_DT if self._frame is None else (snapshot.frame - self._frame) * FRAME_DT
        self._frame = snapshot.frame
        self.last_frame = self.sensor.capture(self.world)
        self.last_detections = detect(self.last_frame, self.detector)
        self.last_tracks = self.tracker.step(snapshot.frame, self.last_detections, dt)
        return self.last_tracks


__all__ = ["CameraPerception", "MotParams", "MultiObjectTracker", "TrackState"]
