"""The background traffic's origin-destination model: where its trips start and end.

A gravity model over network nodes: P(i -> j) ∝ w_i · w_j · exp(-t_ij / τ) for i ≠ j, with t_ij the
shortest free-flow travel time and w a trip-end weight per node. For Manhattan
(:func:`ridepool_sumo.traffic.world.od_model`) the weights mix two parts:

- *internal trip ends* (share 1 - s): the TLC taxi sample's pickups plus drop-offs per taxi zone
  (taxi activity as the proxy for where traffic starts and ends), spread evenly over the zone's nodes;
- *portal trip ends* (share s): the bridges and tunnels of :mod:`ridepool_sumo.traffic.portals`,
  by their weights, so that trips between two portals are the through traffic.

τ (default 900 s) sets how local trips are; s (default 0.25) how much traffic crosses the rivers.
Both are assumptions of the scenario, in its file; the volume per hour is calibrated separately.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ODModel:
    weight: np.ndarray  # (N,) trip-end weight per node, sums to 1
    tau_s: float

    def sampler(self, time_s: np.ndarray, allowed: np.ndarray | None = None) -> ODSampler:
        """The N x N attraction matrix, built once for many draws; ``allowed`` masks nodes that may be trip ends."""
        w = self.weight if allowed is None else np.where(allowed, self.weight, 0.0)
        attraction = w[None, :] * np.exp(-np.asarray(time_s, dtype=np.float64) / self.tau_s)
        np.fill_diagonal(attraction, 0.0)
        row = attraction.sum(axis=1)
        return ODSampler(attraction, row, w * row)

    def sample(
        self, n: int, time_s: np.ndarray, rng: np.random.Generator, allowed: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        return self.sampler(time_s, allowed).draw(n, rng)


@dataclass(frozen=True)
class ODSampler:
    attraction: np.ndarray  # (N, N) w_j exp(-t_ij / τ), zero diagonal
    row: np.ndarray  # (N,) its row sums
    origin_p: np.ndarray  # (N,) w_i x row_i (unnormalised)

    def draw(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """``n`` (origin, destination) node pairs."""
        if n == 0 or self.origin_p.sum() <= 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        size = len(self.row)
        origins = rng.choice(size, size=n, p=self.origin_p / self.origin_p.sum())
        dests = np.empty(n, dtype=np.int64)
        for o in np.unique(origins):  # one draw per origin node, in node order: reproducible
            at = np.flatnonzero(origins == o)
            dests[at] = rng.choice(size, size=len(at), p=self.attraction[o] / self.row[o])
        return origins.astype(np.int64), dests


def even_weights(n_nodes: int) -> np.ndarray:
    return np.full(n_nodes, 1.0 / n_nodes)


def mixed_weights(
    internal: np.ndarray, portal_nodes: np.ndarray, portal_weights: np.ndarray, portal_share: float
) -> np.ndarray:
    """(1 - s) · internal weights + s · portal weights at the portal nodes, normalised."""
    if not 0.0 <= portal_share <= 1.0:
        raise ValueError(f"portal share must be within [0, 1], got {portal_share}")
    w = (1.0 - portal_share) * internal / internal.sum()
    np.add.at(w, portal_nodes, portal_share * portal_weights / portal_weights.sum())
    return w


def zone_activity_weights(pickup_zone: np.ndarray, dropoff_zone: np.ndarray, zone_of_node: np.ndarray) -> np.ndarray:
    """Per node: its zone's trip ends in the TLC sample (pickups + drop-offs, by LocationID) + 1
    (a zone the sample missed keeps some traffic), divided by the zone's node count."""
    zones, node_count = np.unique(zone_of_node, return_counts=True)
    ends = np.ones(len(zones))
    for ids in (pickup_zone, dropoff_zone):
        pos = np.searchsorted(zones, ids)
        hit = (pos < len(zones)) & (zones[np.minimum(pos, len(zones) - 1)] == ids)
        np.add.at(ends, pos[hit], 1.0)
    k = np.searchsorted(zones, zone_of_node)
    return ends[k] / node_count[k]
