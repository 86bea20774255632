"""The replay driver: a `sim.script_spec.Recording` of steer/pedal samples played back through the car's controls.

Drive scripts (timeline events or a recording) are parsed by `sim.script_spec`.
"""

from __future__ import annotations

import math

from sim.control import Observation
from sim.lanemap import LaneMap
from sim.script_spec import Recording
from sim.types import Command


class ReplayDriver:
    """Replays a `Recording` sample-and-hold; after its end the car brakes to a stop, wheel straight."""

    def __init__(self, recording: Recording) -> None:
        self.recording = recording

    def reset(self, lanemap: LaneMap, agent_id: int, seed: int) -> None:
        """Start from the first sample (the map and seed are unused: a replay is deterministic)."""
        self.t0: float | None = None

    def act(self, observation: Observation) -> Command:
        """The recorded command of this frame."""
        if self.t0 is None:
            self.t0 = observation.snapshot.time_s
        k = int(math.floor((observation.snapshot.time_s - self.t0) * self.recording.rate_hz + 1e-6))
        if k >= len(self.recording.steer):
            return Command(steer=0.0, pedal=-1.0)
        return Command(steer=self.recording.steer[k], pedal=self.recording.pedal[k])
