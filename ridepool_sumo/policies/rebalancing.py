"""Rebalancing of idle vehicles (paper section 3.3.3, Algorithm 2, and its baseline).

A rebalancer runs every τ after matching and returns relocation orders (vehicle -> node) for idle
vehicles (no stops). The controller gives such a vehicle a single ``relocate`` stop; it stays
available to matching, and a match replaces the relocation. Which idle vehicle moves is decided by
the *matching policy*: each candidate is scored as if it served a pseudo-request (pickup, drop-off)
with an empty route, exactly as a request would be, and the policy's choice wins.

- ``rl``: D(t, z) = V(t, z) / Σ_z V(t, z), A(t, z) = vehicles in z / fleet size, Δ = A - D; deficit
  zones (Δ < 0) in ascending Δ each get the best idle vehicle of the surplus zones (Δ >= 0); the
  pseudo-request's pickup is a uniformly random node of each surplus zone, its drop-off (and the
  relocation target) a uniformly random node of the deficit zone (seeded).
- ``rejection`` (Alonso-Mora et al. 2017, as the paper implements it): for every request rejected
  in the step, the best idle vehicle for that request is sent to its pickup node; none idle, no move.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from ridepool_sumo.core.insertion import Candidates, InsertionSearch
from ridepool_sumo.core.params import ServiceParams
from ridepool_sumo.core.state import FleetState, RequestBook
from ridepool_sumo.data.zones import ZoneMap
from ridepool_sumo.learning.td import ValueTable
from ridepool_sumo.policies.base import MatchingPolicy


@dataclass(frozen=True)
class Relocation:
    vehicle: int
    node: int
    reason: str


def pseudo_request_candidates(
    vehicles: np.ndarray,
    pickup: np.ndarray,
    dropoff: int,
    now: float,
    fleet: FleetState,
    search: InsertionSearch,
    policy: MatchingPolicy,
) -> Candidates:
    """Idle ``vehicles`` each serving (pickup[i] -> dropoff), submitted now, costed by the policy's weights."""
    return search.empty_routes(vehicles, pickup, dropoff, now, now, fleet, policy.weights)


class Rebalancer(ABC):
    name = ""

    @abstractmethod
    def plan(
        self, now: float, fleet: FleetState, book: RequestBook, rejected: list[int], search: InsertionSearch
    ) -> list[Relocation]:
        """Relocation orders for idle vehicles; ``rejected`` are the requests rejected this step;
        ``search`` times and costs the candidate relocations as the matching does."""


def idle_vehicles(fleet: FleetState) -> np.ndarray:
    return np.flatnonzero(fleet.n_stops == 0)


class RejectionRebalancer(Rebalancer):
    name = "rejection"

    def __init__(self, params: ServiceParams, policy: MatchingPolicy):
        self.params, self.policy = params, policy

    def plan(self, now, fleet, book, rejected, search):
        idle = list(idle_vehicles(fleet))
        orders = []
        for r in rejected:
            if not idle:
                break
            vehicles = np.asarray(idle)
            cand = pseudo_request_candidates(
                vehicles, np.full(len(vehicles), book.origin[r]), int(book.dest[r]), now, fleet, search, self.policy
            )
            k = self.policy.choose(cand, now)
            if k < 0:
                continue
            v = int(cand.vehicle[k])
            orders.append(Relocation(v, int(book.origin[r]), "rejection"))
            idle.remove(v)
        return orders


class ValueRebalancer(Rebalancer):
    """Paper Algorithm 2 with the learned values as relative demand."""

    name = "rl"

    def __init__(self, params: ServiceParams, policy: MatchingPolicy, values: ValueTable, zones: ZoneMap, seed: int):
        self.params, self.policy, self.values, self.zones = params, policy, values, zones
        self.rng = np.random.default_rng([seed, 6])

    def imbalance(self, now: float, fleet: FleetState) -> np.ndarray:
        """Δ(t, z) = A(t, z) - D(t, z) (paper Eqs. 8-10); all zeros when the values sum to zero or
        less (no demand signal: nothing moves)."""
        v = self.values.value[self.values.interval_of(now)]
        if v.sum() <= 0:
            return np.zeros(self.zones.n_zones)
        supply = np.bincount(self.zones.node_zone[fleet.pos_node], minlength=self.zones.n_zones) / fleet.n_vehicles
        return supply - v / v.sum()

    def plan(self, now, fleet, book, rejected, search):
        delta = self.imbalance(now, fleet)
        deficit = np.flatnonzero(delta < 0)
        deficit = deficit[np.argsort(delta[deficit], kind="stable")]
        idle = idle_vehicles(fleet)
        idle = idle[delta[self.zones.node_zone[fleet.pos_node[idle]]] >= 0]
        if not len(idle) or not len(deficit):
            return []
        zone_of = self.zones.node_zone[fleet.pos_node[idle]]
        pick_node = np.full(self.zones.n_zones, -1, np.int64)  # one random node per surplus zone
        for z in np.unique(zone_of).tolist():
            pick_node[z] = int(self.rng.choice(self.zones.zone_nodes[z]))
        rule = self.policy.choice_rule()
        if rule is not None:  # the same rounds, compiled
            targets = np.array([self.rng.choice(self.zones.zone_nodes[z]) for z in deficit[: len(idle)]], np.int64)
            chosen = search.relocation_rounds(idle, pick_node[zone_of], targets, now, fleet, self.policy.weights, rule)
            return [Relocation(int(v), int(t), "rl") for v, t in zip(chosen, targets)]
        free = np.ones(len(idle), np.bool_)
        orders = []
        for z in deficit.tolist():
            if not free.any():
                break
            target = int(self.rng.choice(self.zones.zone_nodes[z]))
            vehicles = idle[free]
            k = self.policy.choose(
                pseudo_request_candidates(vehicles, pick_node[zone_of[free]], target, now, fleet, search, self.policy),
                now,
            )
            if k < 0:
                continue
            orders.append(Relocation(int(vehicles[k]), target, "rl"))
            free[np.flatnonzero(free)[k]] = False
        return orders


REBALANCERS = ("none", "rejection", "rl")


def make_rebalancer(
    name: str,
    params: ServiceParams,
    policy: MatchingPolicy,
    *,
    seed: int,
    values: ValueTable | None = None,
    zones: ZoneMap | None = None,
) -> Rebalancer | None:
    if name == "none":
        return None
    if name == "rejection":
        return RejectionRebalancer(params, policy)
    if name == "rl":
        if values is None or zones is None:
            raise ValueError("rl rebalancing needs a value table and the zone map")
        return ValueRebalancer(params, policy, values, zones, seed)
    raise ValueError(f"unknown rebalancing {name!r}; available: {', '.join(REBALANCERS)}")
