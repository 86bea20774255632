"""How long each hazard has been seen, for the reaction time of the stop hypotheses: a light's stop phase and a
pedestrian's walk onto the road. One clock per run, shared by the simulator's online predictor and
`evaluate-real`, so both hand ours the same `PredictContext.light_ages` / `pedestrian_ages`."""

from __future__ import annotations

import math

import numpy as np

from predictor.longitudinal import PED_LOOK_S
from sim.types import LightPhase


class HazardAges:
    """Per-run clock of the lights' stop phases (AMBER, then RED) and of pedestrians reaching the road."""

    def __init__(self, lanemap) -> None:
        self.lanemap = lanemap
        self._light_since: dict[int, float | None] = {}  # light id -> frame its stop phase began (-inf: unseen; None: GREEN)
        self._ped_since: dict[int, float | None] = {}  # pedestrian id -> frame its walk reached the road (None: off it)

    def update(self, frame: int, phases, pedestrians: dict, dt: float) -> tuple[tuple, dict]:
        """([s] per light, how long its stop phase has been seen; [s] per pedestrian, how long its PED_LOOK_S path
        (`pedestrians[id]`, (H + 1, 2) [m], row 0 now) has reached the drivable area): inf where the start happened
        before it was observed."""
        since = self._light_since
        for i, ph in enumerate(phases):
            if LightPhase(int(ph)) == LightPhase.GREEN:
                since[i] = None
            elif since.get(i, -math.inf) is None:  # turned from GREEN while observed
                since[i] = frame
            else:
                since.setdefault(i, -math.inf)  # a stop phase already showing when first seen: unseen start
        light_ages = tuple(math.inf if since[i] is None else (frame - since[i]) * dt for i in range(len(phases)))
        ped_ages = {}
        if self.lanemap is not None:
            k = max(1, round(PED_LOOK_S / dt)) + 1
            for aid in sorted(pedestrians):
                on_road = bool(self.lanemap.inside_drivable(np.asarray(pedestrians[aid])[:k]).any())
                prev = self._ped_since.get(aid, -math.inf)  # a pedestrian first seen on the road: unseen start
                self._ped_since[aid] = (frame if prev is None else prev) if on_road else None
                ped_ages[aid] = math.inf if self._ped_since[aid] is None else (frame - self._ped_since[aid]) * dt
        return light_ages, ped_ages
