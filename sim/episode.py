"""The closed loop: snapshot -> act -> step per frame, with whatever controllers it is handed.

`Episode` holds a built world, its controllers and the latest snapshot; `run` steps it for a number of
frames. Turning a scenario spec into an episode is `controllers.build`; the CommonRoad replay
(`experiments.replay.replay_commonroad`) runs kinematic cars through the same loop.

Callbacks hang off the loop. A plain callable is called as ``callback(snapshot, world)`` with the initial
snapshot (frame 0) and after every frame; an object may instead have any of the hooks
``on_start(snapshot, world)`` (frame 0), ``on_step(snapshot, world)`` (every later frame) and
``on_end(result)``. The world is the live `sim.world.World` (read it, do not step it). With
`keep_records=False` no per-frame record is kept (a long drive streams through its callbacks).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

from sim.control import Controller, Observation, act_all
from sim.lanemap import LaneMap
from sim.scenario import Scenario
from sim.types import PLAYER_ID, Command, Snapshot
from sim.world import Divergence, World, WorldSpec, build_world, snapshot, step

Callback = Callable[[Snapshot, World], None]
PoseFn = Callable[[int], Mapping[int, tuple[float, float, float, float]]]  # frame -> kinematic rear-axle poses


@dataclass(frozen=True)
class EpisodeResult:
    """What a run produced.

    Attributes:
        scenario: the scenario run (with the duration actually asked for), or None (e.g. a CommonRoad replay).
        lanemap: its lane map (light timings applied).
        snapshots: frame 0 and every frame after it, in order (empty with keep_records=False).
        reason: "duration" when it ran to the end, else "divergence: <what happened>".
        player_commands: the player's command at each step (len(snapshots) - 1), e.g. to save as a recording
            (empty with keep_records=False).
        n_frames: frames stepped after frame 0.
        last: the final snapshot.
        info: what the episode's builder adds (e.g. the replay's obstacle id -> agent id map).
    """

    scenario: Scenario | None
    lanemap: LaneMap
    snapshots: tuple[Snapshot, ...]
    reason: str
    player_commands: tuple[Command, ...]
    n_frames: int = 0
    last: Snapshot | None = None
    info: Mapping = field(default_factory=dict)

    @property
    def completed(self) -> bool:
        """True when the episode ran for its whole duration."""
        return self.reason == "duration"


class Episode:
    """A built world being run: its map, controllers and latest snapshot; `step()` advances one frame.

    Args:
        lanemap: the road network.
        world_spec: what to build (cars, obstacles, pedestrians, physics step).
        controllers: agent id -> controller; each is reset with `seeds[agent id]`.
        seeds: agent id -> seed of its controller (default 0).
        obstacle_points: static points the drivers keep clear of ((x, y), ...) [m].
        kinematic_poses: frame -> poses of the kinematic cars at that frame (replayed traffic), or None.
        visible: frame -> agent ids present at that frame (others are left out of the snapshots), or None.
        scenario: the spec it was built from, if any (carried into the result).
    """

    def __init__(self, lanemap: LaneMap, world_spec: WorldSpec, controllers: Mapping[int, Controller],
                 seeds: Mapping[int, int] | None = None, obstacle_points: tuple[tuple[float, float], ...] = (),
                 kinematic_poses: PoseFn | None = None, visible: Callable[[int], set[int]] | None = None,
                 scenario: Scenario | None = None) -> None:
        self.scenario, self.lanemap, self.world_spec = scenario, lanemap, world_spec
        self.controllers = dict(controllers)
        self.kinematic_poses, self.visible = kinematic_poses, visible
        self.world = build_world(self.lanemap, self.world_spec)
        for aid, c in self.controllers.items():
            c.reset(self.lanemap, aid, (seeds or {}).get(aid, 0))
        self.obstacle_points = obstacle_points
        self.snapshot = self._keep(snapshot(self.world))

    def _keep(self, snap: Snapshot) -> Snapshot:
        if self.visible is None:
            return snap
        live = self.visible(snap.frame)
        return Snapshot(snap.frame, snap.time_s, tuple(a for a in snap.agents if a.agent_id in live), snap.light_phases)

    def commands(self) -> dict[int, Command]:
        """Every controller's command for the current snapshot."""
        snap = self.snapshot
        return act_all(self.controllers, {aid: Observation(snap, aid, self.lanemap, snap.frame, self.obstacle_points)
                                          for aid in self.controllers})

    def step(self, override: Mapping[int, Command] | None = None) -> tuple[Snapshot, dict[int, Command]]:
        """Advance one frame; `override` replaces controllers' commands (e.g. an external player).

        Raises:
            Divergence: the physics diverged (the reason is in the exception).
        """
        cmds = self.commands()
        cmds.update(override or {})
        poses = self.kinematic_poses(self.snapshot.frame + 1) if self.kinematic_poses is not None else None
        self.snapshot = self._keep(step(self.world, cmds, kinematic_poses=poses) if poses is not None
                                   else step(self.world, cmds))
        return self.snapshot, cmds


def _hook(cb, name: str):
    if hasattr(cb, "on_start") or hasattr(cb, "on_step") or hasattr(cb, "on_end"):
        return getattr(cb, name, None)
    return cb if name != "on_end" else None


def run(episode: Episode, frames: int, callbacks: Sequence = (), keep_records: bool = True,
        player_id: int = PLAYER_ID) -> EpisodeResult:
    """Step `episode` for `frames` frames, calling the callbacks' hooks (module docstring).

    A physics divergence ends the episode early with its reason; it does not raise.
    """
    start = [h for h in (_hook(cb, "on_start") for cb in callbacks) if h is not None]
    steps = [h for h in (_hook(cb, "on_step") for cb in callbacks) if h is not None]
    ends = [h for h in (_hook(cb, "on_end") for cb in callbacks) if h is not None]
    snap = episode.snapshot
    snaps, player_cmds = [snap], []
    for h in start:
        h(snap, episode.world)
    reason, n = "duration", 0
    for _ in range(frames):
        try:
            snap, cmds = episode.step()
        except Divergence as exc:
            reason = f"divergence: {exc.reason}"
            break
        n += 1
        if keep_records:
            snaps.append(snap)
            player_cmds.append(cmds.get(player_id, Command(0.0, 0.0)))
        for h in steps:
            h(snap, episode.world)
    result = EpisodeResult(episode.scenario, episode.lanemap, tuple(snaps) if keep_records else (), reason,
                           tuple(player_cmds), n, snap)
    for h in ends:
        h(result)
    return result
