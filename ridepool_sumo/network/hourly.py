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
        self._tables: dict[int, TravelTimes] = {}
        self.base_hour: int | None = None
        self.advance(t)

    def _hour_tables(self, hour: int) -> TravelTimes:
        if hour not in self._tables:
            self._tables[hour] = TravelTimes(
                self.network, self.network.hourly_time_s(hour % 24), use_cache=self.use_cache
            )
        return self._tables[hour]

    def advance(self, t: float) -> None:
        """Slide the stack to the clock hour of ``t`` (hours count on past midnight: 24 = 00:00 next day)."""
        base = int(t // HOUR_S) - HOURS_BEHIND
        if base == self.base_hour:
            return
        hours = range(base, base + HOURS_BEHIND + 1 + HOURS_AHEAD)
        self._tables = {h: self._hour_tables(h) for h in hours}
        self.time_layers = np.stack([self._tables[h].time_s for h in hours])
        self.next_hop_layers = np.stack([self._tables[h].next_hop for h in hours])
        self.layer_start_s = base * HOUR_S
        self.base_hour = base
        now = self._tables[base + HOURS_BEHIND]
        self.time_s, self.next_hop, self.edge_times_s, self.key = now.time_s, now.next_hop, now.edge_times_s, now.key
        self.csr_indptr, self.csr_to, self.csr_length_m = now.csr_indptr, now.csr_to, now.csr_length_m

    @property
    def n_nodes(self) -> int:
        return self.network.n_nodes
