"""Our `LaneMap` and `Track`s as a commonroad-io `Scenario`, written by commonroad-io's 2020a XML writer.

Ids: CommonRoad ids are unique over all elements. Obstacles keep their ids; lanelets keep theirs unless one is
<= 0 or equals an obstacle id (sim maps: lanes 0.., agents 0..), in which case every lanelet id is shifted by
LANELET_ID_SHIFT; lights, signs, intersections and incomings are numbered above both. commonroad-io keeps one
stop line per lanelet: the first of each lane is written.
"""

from __future__ import annotations

import logging
import math
import os
import tempfile
import warnings
from pathlib import Path

import numpy as np

from sim.commonroad_model import Track
from sim.lanemap import LaneMap
from sim.types import BoundaryType, Policy

LANELET_ID_SHIFT = 100_000  # added to lane ids that would clash with obstacle ids
DECIMALS = 30  # [digits after the point] commonroad-io truncates to (its default, 4, would cut positions to 0.1 mm; 30 keeps every float it prints without an exponent exactly)
_MARKING = {BoundaryType.SOLID: "solid", BoundaryType.BROKEN: "dashed", BoundaryType.NONE: "no_marking"}


def _lanelets(lanemap: LaneMap, shift: int, sign_of, light_base: int):
    from commonroad.common.common_lanelet import LaneletType, LineMarking, StopLine
    from commonroad.scenario.lanelet import Lanelet

    preds: dict[int, list[int]] = {}
    for ln in lanemap.lanes:
        for s in ln.successors:
            preds.setdefault(s, []).append(ln.lane_id)
    out = []
    for ln in lanemap.lanes:
        left, right = ln.left, ln.right
        if len(left) != len(right):  # commonroad-io needs equal point counts
            from sim.commonroad_read import _resample

            n = max(len(left), len(right))
            left, right = _resample(left, n), _resample(right, n)
        sls = lanemap.stop_lines_on(ln.lane_id)
        stop, lights = None, set()
        if sls:
            sl = sls[0]
            lights = {light_base + sl.light_id} if sl.light_id != -1 else set()
            stop = StopLine(np.array(sl.p0, dtype=float), np.array(sl.p1, dtype=float), LineMarking.SOLID,
                            traffic_light_ref=set(lights) or None)
        out.append(Lanelet(
            left, 0.5 * (left + right), right, shift + ln.lane_id,
            predecessor=[shift + p for p in preds.get(ln.lane_id, [])], successor=[shift + s for s in ln.successors],
            adjacent_left=None if ln.left_neighbor is None else shift + ln.left_neighbor,
            adjacent_left_same_direction=None if ln.left_neighbor is None else True,
            adjacent_right=None if ln.right_neighbor is None else shift + ln.right_neighbor,
            adjacent_right_same_direction=None if ln.right_neighbor is None else True,
            line_marking_left_vertices=LineMarking(_MARKING[BoundaryType(ln.left_type)]),
            line_marking_right_vertices=LineMarking(_MARKING[BoundaryType(ln.right_type)]),
            stop_line=stop, lanelet_type={LaneletType.URBAN}, traffic_signs={sign_of[ln.speed_limit]},
            traffic_lights=lights,
        ))
    return out, preds


def _obstacle(tr: Track, dt: float):
    from commonroad.geometry.obstacle_shapes.rect_obstacle_shape import RectObstacleShape
    from commonroad.prediction.prediction import TrajectoryPrediction
    from commonroad.scenario.obstacle import DynamicObstacle, ObstacleType
    from commonroad.scenario.state import ExtendedPMState, InitialState
    from commonroad.scenario.trajectory import Trajectory

    shape = RectObstacleShape(width=float(tr.width), length=float(tr.length))
    acc = np.gradient(tr.v, dt) if len(tr.v) > 1 else np.zeros(1)
    ts = [int(t) for t in tr.time_steps]
    init = InitialState(time_step=ts[0], position=tr.xy[0].copy(), orientation=float(tr.yaw[0]),
                        velocity=float(tr.v[0]), acceleration=float(acc[0]), yaw_rate=0.0, slip_angle=0.0)
    pred = None
    if len(ts) > 1:
        states = [ExtendedPMState(time_step=ts[k], position=tr.xy[k].copy(), velocity=float(tr.v[k]),
                                  orientation=float(tr.yaw[k]), acceleration=float(acc[k])) for k in range(1, len(ts))]
        pred = TrajectoryPrediction(Trajectory(ts[1], states), shape)
    return DynamicObstacle(int(tr.obstacle_id), ObstacleType(tr.kind), shape, init, pred)


def scenario(lanemap: LaneMap, tracks, dt: float, benchmark_id: str):
    """The commonroad-io Scenario of a lane map and tracks (ids: module docstring)."""
    from commonroad.common.common_scenario import ScenarioID
    from commonroad.scenario.intersection import IncomingGroup, Intersection
    from commonroad.scenario.scenario import Scenario
    from commonroad.scenario.traffic_light import (
        TrafficLight,
        TrafficLightCycle,
        TrafficLightCycleElement,
        TrafficLightState,
    )
    from commonroad.scenario.traffic_sign import TrafficSign, TrafficSignElement, TrafficSignIDUsa, TrafficSignIDZamunda

    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"write_commonroad: dt = {dt!r}; expected a positive step [s]")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sid = ScenarioID.from_benchmark_id(benchmark_id, "2020a")
    if str(sid) != benchmark_id:
        raise ValueError(f"write_commonroad: benchmark_id = {benchmark_id!r}; expected a CommonRoad id such as "
                         "'ZAM_Name-1_1_T-1'")
    lane_ids = {ln.lane_id for ln in lanemap.lanes}
    obst_ids = {tr.obstacle_id for tr in tracks}
    shift = 0 if min(lane_ids) > 0 and not lane_ids & obst_ids else LANELET_ID_SHIFT
    if {i + shift for i in lane_ids} & obst_ids or min(lane_ids) + shift <= 0:
        raise ValueError(f"write_commonroad: lane ids {sorted(lane_ids)} clash with obstacle ids {sorted(obst_ids)}")
    light_base = max(max(lane_ids) + shift, max(obst_ids, default=0)) + 1
    limits = sorted({ln.speed_limit for ln in lanemap.lanes})
    sign_base = light_base + len(lanemap.lights)
    sign_of = {lim: sign_base + i for i, lim in enumerate(limits)}
    lanelets, preds = _lanelets(lanemap, shift, sign_of, light_base)
    sc = Scenario(dt, sid)
    sc.add_objects(lanelets)
    sign_el = TrafficSignIDUsa.MAX_SPEED if benchmark_id.startswith("USA") else TrafficSignIDZamunda.MAX_SPEED
    anchor = lanemap.lanes[0].centerline[0]
    for lim in limits:
        users = {shift + ln.lane_id for ln in lanemap.lanes if ln.speed_limit == lim}
        sc.add_objects(TrafficSign(sign_of[lim], [TrafficSignElement(sign_el, [repr(float(lim))])], users,
                                   np.array(anchor, dtype=float), virtual=True), users)
    for lt in lanemap.lights:
        steps = [round(v / dt) for v in (lt.green_s, lt.amber_s, lt.red_s)]
        elems = [TrafficLightCycleElement(st, n) for n, st in zip(steps, (TrafficLightState.GREEN, TrafficLightState.YELLOW,
                                                                           TrafficLightState.RED)) if n > 0]
        cyc = TrafficLightCycle(elems, time_offset=round(-lt.offset_s / dt) % sum(steps))
        users = {shift + ln.lane_id for ln in lanemap.lanes if any(s.light_id == lt.light_id for s in lanemap.stop_lines_on(ln.lane_id))}
        sc.add_objects(TrafficLight(light_base + lt.light_id, np.array(lt.position, dtype=float), cyc), users)
    next_id = sign_base + len(limits)
    by_id = {ln.lane_id: ln for ln in lanemap.lanes}
    for inter in sorted({ln.intersection_id for ln in lanemap.lanes} - {-1}):
        inter_id, incomings = next_id, []
        next_id += 1
        members = [ln.lane_id for ln in lanemap.lanes if ln.intersection_id == inter]
        for inc_id in dict.fromkeys(p for m in members for p in preds.get(m, [])):
            groups = {Policy.TURN_RIGHT: set(), Policy.FORWARD: set(), Policy.TURN_LEFT: set()}
            for sid_, pol in zip(by_id[inc_id].successors, by_id[inc_id].successor_policies):
                if by_id[sid_].intersection_id == inter:
                    groups.get(Policy(pol), groups[Policy.FORWARD]).add(shift + sid_)
            incomings.append(IncomingGroup(next_id, {shift + inc_id}, outgoing_right=groups[Policy.TURN_RIGHT],
                                           outgoing_straight=groups[Policy.FORWARD], outgoing_left=groups[Policy.TURN_LEFT]))
            next_id += 1
        sc.add_objects(Intersection(inter_id, incomings))
    sc.add_objects([_obstacle(tr, dt) for tr in tracks])
    return sc


def commonroad_xml(lanemap: LaneMap, tracks, dt: float, benchmark_id: str) -> bytes:
    """The 2020a XML text of a lane map and tracks, as commonroad-io writes it (see `write_commonroad`)."""
    from commonroad.common.file_writer import CommonRoadFileWriter
    from commonroad.common.util import FileFormat
    from commonroad.common.writer.file_writer_interface import OverwriteExistingFile
    from commonroad.planning.planning_problem import PlanningProblemSet

    sc = scenario(lanemap, tracks, dt, benchmark_id)
    writer = CommonRoadFileWriter(sc, PlanningProblemSet(), "trajpred", "trajpred", "trajpred simulation", set(),
                                  decimal_precision=DECIMALS, file_format=FileFormat.XML)
    log = logging.getLogger("commonroad")
    level = log.level
    log.setLevel(logging.ERROR)  # "successorsRight is replaced by outgoingRight after 2020a": we write 2020a
    try:
        with tempfile.TemporaryDirectory(prefix="trajpred-cr-") as tmp:
            path = os.path.join(tmp, "scenario.xml")
            writer.write_to_file(path, OverwriteExistingFile.ALWAYS)
            return Path(path).read_bytes()
    finally:
        log.setLevel(level)
