"""The planner's forecast: a stack of all-pairs layers, one per profile slot from now to two hours
ahead, each the profile's link times of its slot plus the live deviation, fading with lead time.

A leg is planned with the layer of the time it departs at (the kernel's layer lookup, as with the
static simulator's clock hours). Layer ``k`` starts at ``start_k``; at a refresh at time ``t`` its
link times are

    forecast_k = profile_k + w_k * (measured - profile_now),   w_k = max(0, 1 - max(0, start_k - t) / FADE_S)

floored at :data:`MIN_FACTOR` x ``profile_k``: the deviation a link showed over the last period
(:mod:`ridepool_sumo.forecast.live`) holds now and fades to the profile over :data:`FADE_S`. The deviation is added, not multiplied:
a queue costs seconds whatever the link's typical time, and a ratio from a short link scaled onto a
congested slot's time would overshoot. Without a learned profile the profile is the data's hourly
times; without live correction (``live=False``) ``w`` is 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ridepool_sumo.forecast.profile import TravelTimeProfile
from ridepool_sumo.network.travel_times import TravelTimes

HORIZON_S = 7200.0
"""The stack reaches this far ahead of now: no plan reaches further (latest drop-off <= submission
+ 25 min + the direct ride)."""
FADE_S = 1800.0
"""The live deviation fades to the profile over this lead time."""
MIN_FACTOR = 0.8
"""No link is forecast faster than this x its profile time (as the live measurement's clip)."""


def forecast_edge_times(
    profile: TravelTimeProfile, starts_s: np.ndarray, t: float, deviation_s: np.ndarray | None
) -> np.ndarray:
    """(layers, edges) link times of the layers starting at ``starts_s``, by the module formula
    (``deviation_s``: measured - profile now, None without live correction)."""
    out = np.empty((len(starts_s), profile.network.n_edges))
    for k, start in enumerate(starts_s.tolist()):
        base = profile.edge_times(start)
        weight = 0.0 if deviation_s is None else max(0.0, 1.0 - max(0.0, start - t) / FADE_S)
        out[k] = base if weight == 0.0 else np.maximum(base + weight * deviation_s, MIN_FACTOR * base)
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
