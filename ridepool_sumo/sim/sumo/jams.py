"""Applying the jam rules of :mod:`ridepool_sumo.traffic.gridlock` after each SUMO step, and
counting what they did (the run's ``gridlock_*`` statistics)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ridepool_sumo.sim.sumo.session import TAXI_SPACE_M
from ridepool_sumo.traffic.gridlock import BackgroundStalls, clear_for_drain, let_in, release, relieve_gridlock


@dataclass
class JamCounts:
    stopped_short: int = 0
    removed: int = 0
    rerouted: int = 0
    let_in: int = 0
    removed_for_background: int = 0


@dataclass
class DrainCounts:
    """Background trips ended at / after the window's end: not yet entered, standing in the drain."""

    unstarted: int = 0
    standing: int = 0


@dataclass
class JamRelief:
    """Taxis stalled in a gridlock or waiting to pull out get room, and so do background cars (one
    jam rule for every vehicle); after the window the background's jams are ended outright."""

    traci: object
    background: bool
    window_end_s: float
    counts: JamCounts = field(default_factory=JamCounts)
    drained: DrainCounts = field(default_factory=DrainCounts)
    _held: list[str] = field(default_factory=list)  # vehicles holding still this step to let a taxi out
    _stalls: BackgroundStalls = field(default_factory=BackgroundStalls)

    def after_step(self, t: float, unmerged: np.ndarray, gridlocked: np.ndarray) -> None:
        """``unmerged``: taxis waiting to pull out of an ended stop; ``gridlocked``: stalled taxis."""
        traci = self.traci
        release(traci, self._held)
        self._held = [x for x in (let_in(traci, f"v{v}") for v in unmerged.tolist()) if x is not None]
        self.counts.let_in += len(self._held)
        for v in gridlocked.tolist():
            action = relieve_gridlock(traci, f"v{v}", TAXI_SPACE_M)
            if action is not None:
                setattr(self.counts, action, getattr(self.counts, action) + 1)
        if self.background and t < self.window_end_s:
            self.counts.removed_for_background += self._stalls.relieve(traci, TAXI_SPACE_M)
        if self.background and t >= self.window_end_s:
            unstarted, standing = clear_for_drain(traci)
            self.drained.unstarted += unstarted
            self.drained.standing += standing
