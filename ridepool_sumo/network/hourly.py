"""Clock-hour travel times as a stack of layers: a leg is planned and driven with the hour it departs in.

With hourly link times a plan made at 16:59 holds legs that depart at 17:05; planned with the
16:00 tables and driven with the 17:00 ones, the promise breaks. So the planner and the static
simulator both read a stack of all-pairs tables, one per clock hour, and pick a leg's layer by its
departure time (:func:`layer_of`). The stack covers the hours ``H-1 .. H+2`` around the current hour
``H``: a leg departed in the previous hour may still be driving, and no plan reaches more than two
hours ahead (latest drop-off <= submission + 25 min + the direct ride). It slides on the hour; each
hour's tables come from :class:`~ridepool_sumo.network.TravelTimes` (cached on disk).
"""

from __future__ import annotations

import numpy as np

from ridepool_sumo.data.roads import RoadNetwork
from ridepool_sumo.network.travel_times import TravelTimes

HOUR_S = 3600.0
HOURS_BEHIND, HOURS_AHEAD = 1, 2


class HourlyTravelTimes:
    """Layers of hourly tables with the interface the kernels read (``time_layers`` etc.)."""

    layer_len_s = HOUR_S

    def __init__(self, network: RoadNetwork, t: float, use_cache: bool = True):
        self.network = network
        self.use_cache = use_cache
        self.hours: range = range(0)
        self.advance(t)

    def advance(self, t: float) -> None:
        """Slide the stack to the clock hour of ``t`` (hours count on past midnight: 24 = 00:00 next
        day). The stack slides in place: hours still in it move down a layer, a new one is read
        from its :class:`~ridepool_sumo.network.TravelTimes` (cached on disk), which is dropped
        at once, so that a day holds one stack and one hour's tables at most."""
        base = int(t // HOUR_S) - HOURS_BEHIND
        hours = range(base, base + HOURS_BEHIND + 1 + HOURS_AHEAD)
        if hours == self.hours:
            return
        if not len(self.hours):
            n = self.network.n_nodes
            self.time_layers = np.empty((len(hours), n, n), np.float32)
            self.next_hop_layers = np.empty((len(hours), n, n), np.int32)
        times, hops = self.time_layers, self.next_hop_layers
        old = self.hours
        layers = list(enumerate(hours))  # a kept hour moves onto a layer already moved (or read)
        for k, h in layers if base >= old.start else layers[::-1]:
            if h in old and h - old.start != k:
                times[k], hops[k] = times[h - old.start], hops[h - old.start]
            elif h not in old:
                table = TravelTimes(self.network, self.network.hourly_time_s(h % 24), use_cache=self.use_cache)
                times[k], hops[k] = table.time_s, table.next_hop
                self.csr_indptr, self.csr_to, self.csr_length_m = table.csr_indptr, table.csr_to, table.csr_length_m
                del table
        self.hours = hours
        self.layer_start_s = base * HOUR_S
        self.time_s, self.next_hop = times[HOURS_BEHIND], hops[HOURS_BEHIND]  # the clock hour's

    def release(self) -> None:
        """Drop the stack (hundreds of MB) when the run has ended; ``advance`` builds it anew."""
        self.hours = range(0)
        del self.time_layers, self.next_hop_layers, self.time_s, self.next_hop

    @property
    def n_nodes(self) -> int:
        return self.network.n_nodes
