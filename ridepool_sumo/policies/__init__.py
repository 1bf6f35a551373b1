"""Matching policies behind a registry: ``make_policy("myopic", params)``."""

from __future__ import annotations

from collections.abc import Callable

from ridepool_sumo.core.params import ServiceParams
from ridepool_sumo.policies.base import MatchingPolicy
from ridepool_sumo.policies.cost_based import myopic, nm_beta
from ridepool_sumo.policies.nm_rl import NMRLPolicy

POLICIES: dict[str, Callable[..., MatchingPolicy]] = {"myopic": myopic, "nm-beta": nm_beta, "nm-rl": NMRLPolicy}


def make_policy(name: str, params: ServiceParams, **options) -> MatchingPolicy:
    """``options``: ``beta`` for the cost policies; ``values``, ``node_zone``, ``lam`` for nm-rl."""
    try:
        factory = POLICIES[name]
    except KeyError:
        raise ValueError(f"unknown policy {name!r}; available: {', '.join(sorted(POLICIES))}") from None
    return factory(params, **options)


__all__ = ["POLICIES", "MatchingPolicy", "make_policy"]
