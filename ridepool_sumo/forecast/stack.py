"""The planner's forecast: a stack of all-pairs layers, one per profile slot from now to two hours
ahead, each the last measurement of every vehicle held, shrunk towards the layer's profile slot.

A leg is planned with the layer of the time it departs at (the kernel's layer lookup, as with the
static simulator's clock hours). At a refresh layer ``k``'s link times are

    forecast_k = max(profile_k, (measured seconds + PRIOR_TRAVERSALS * profile_k) / (measured traversals + PRIOR_TRAVERSALS))

(:func:`~ridepool_sumo.forecast.profile.shrunk_times`): a link driven slower than its profile in
the last period (:mod:`ridepool_sumo.forecast.live`) keeps what it measured in every layer, a link
nobody drove, or faster, follows its profile (unfloored, the planner's shortest paths pick the
links a short interval happened to measure fast: docs/forecast.md). The measurement is held, not faded and not shifted by the profile's change
from slot to slot: SUMO's link times persist far better than they recur from one day to the next
(docs/forecast.md has the measurement). Without a learned profile the profile is the data's hourly
times; without live correction the layers are the profile's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ridepool_sumo.forecast.profile import TravelTimeProfile, shrunk_times
from ridepool_sumo.network.travel_times import TravelTimes
from ridepool_sumo.sumo_io.outputs import EdgeInterval

HORIZON_S = 7200.0
"""The stack reaches this far ahead of now: no plan reaches further (latest drop-off <= submission
+ 25 min + the direct ride)."""


def forecast_edge_times(profile: TravelTimeProfile, starts_s: np.ndarray, measured: EdgeInterval | None) -> np.ndarray:
    """(layers, edges) link times of the layers starting at ``starts_s``, by the module formula
    (``measured``: the last period's edgeData, None without live correction)."""
    out = np.empty((len(starts_s), profile.network.n_edges))
    if measured is not None:
        traversals, seconds = measured.traversals, measured.traversal_seconds
    for k, start in enumerate(starts_s.tolist()):
        base = profile.edge_times(start)
        out[k] = base if measured is None else np.maximum(shrunk_times(seconds, traversals, base), base)
    return out


@dataclass(eq=False)
class ForecastStack:
    """Layers the kernels read (``time_layers``, ``layer_start_s``, ``layer_len_s``); ``time_s`` is
    the layer of now (the direct times of new requests). Each install is a new array, so that the
    insertion search's per-table buffers see the change."""

    base: TravelTimes  # the network's table: next hops and the graph, for the interface
    layer_len_s: float
    n_layers: int
    layer_start_s: float = np.nan
    time_layers: np.ndarray | None = None  # float32 (n_layers, N, N)
    layer_edge_times: np.ndarray | None = None  # float64 (n_layers, E): what each layer was built from

    @classmethod
    def for_profile(cls, base: TravelTimes, profile: TravelTimeProfile) -> ForecastStack:
        return cls(base, profile.slot_s, int(np.ceil(HORIZON_S / profile.slot_s)) + 1)

    def starts_at(self, t: float) -> np.ndarray:
        """Layer starts of a stack whose first layer holds ``t``."""
        first = np.floor(t / self.layer_len_s) * self.layer_len_s
        return first + self.layer_len_s * np.arange(self.n_layers)

    def install(self, start_s: float, layers: np.ndarray, edge_times: np.ndarray) -> None:
        self.layer_start_s, self.time_layers, self.layer_edge_times = float(start_s), layers, edge_times

    def edge_times_of(self, start_s: float) -> np.ndarray | None:
        """The link times the layer starting at ``start_s`` was built from, if it is in the stack."""
        if self.time_layers is None:
            return None
        k = int(round((start_s - self.layer_start_s) / self.layer_len_s))
        return self.layer_edge_times[k] if 0 <= k < self.n_layers else None

    def layer_of(self, start_s: float) -> np.ndarray | None:
        k = int(round((start_s - self.layer_start_s) / self.layer_len_s))
        return self.time_layers[k] if self.time_layers is not None and 0 <= k < self.n_layers else None

    @property
    def time_s(self) -> np.ndarray:
        """The layer of now; before the first install (the requests' direct times, booked before
        the run starts), the network's table."""
        return self.base.time_s if self.time_layers is None else self.time_layers[0]

    @property
    def next_hop(self) -> np.ndarray:
        return self.base.next_hop

    @property
    def n_nodes(self) -> int:
        return self.base.n_nodes
