"""How well SUMO's realised link times match the data's: SUMO's edgeData against the hourly targets.

Two views, each as (p10, median, p90) of realised / data:

- *edges weighted by flow*: every edge SUMO saw traffic on, weighted by the vehicles that
  entered it (a jammed side street counts for the few cars that used it);
- *routes*: the data's shortest paths between random node pairs, realised time = the sum of the
  edges' realised times (an edge nobody drove takes its free-flow time).

Beside them, the route median that free flow alone gives (an empty network): the floor that no
background volume can go below. At a quiet hour it can exceed 1: the hour's shortest routes pick
the links whose noisy times in the data are faster than at the free-flow hour.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

EDGEDATA_FILE = "edgedata.xml"
"""SUMO's hourly edgeData in a run's (or a round's) SUMO folder."""


@dataclass(frozen=True)
class Match:
    edges: tuple[float, float, float]
    routes: tuple[float, float, float]
    edges_seen: int
    free_flow_route_median: float


def weighted_quantiles(
    values: np.ndarray, weights: np.ndarray, q: tuple[float, ...] = (0.1, 0.5, 0.9)
) -> tuple[float, ...]:
    """Quantiles of ``values`` where each counts ``weights`` times (the lower value at a tie)."""
    order = np.argsort(values, kind="stable")
    cum = np.cumsum(weights[order]) / weights.sum()
    return tuple(float(values[order][min(np.searchsorted(cum, x), len(values) - 1)]) for x in q)


def route_ratios(times_s: np.ndarray, target_s: np.ndarray, routes: list[np.ndarray]) -> np.ndarray:
    """Per route: its time under ``times_s`` over its time under ``target_s``."""
    return np.array([times_s[r].sum() / target_s[r].sum() for r in routes])


def free_flow_route_median(free_flow_s: np.ndarray, target_s: np.ndarray, routes: list[np.ndarray]) -> float:
    """The route median of an empty network (see the module doc)."""
    return float(np.median(route_ratios(free_flow_s, target_s, routes)))


def match_of(
    realised_s: np.ndarray, entered: np.ndarray, target_s: np.ndarray, free_flow_s: np.ndarray, routes: list[np.ndarray]
) -> Match:
    seen = np.isfinite(realised_s) & (entered > 0)
    if not seen.any():
        raise ValueError("SUMO saw no traffic on any edge in the interval")
    ratio = realised_s[seen] / target_s[seen]
    edges = weighted_quantiles(ratio, entered[seen])
    route_ratio = route_ratios(np.where(seen, realised_s, free_flow_s), target_s, routes)
    routes_q = tuple(float(x) for x in np.quantile(route_ratio, [0.1, 0.5, 0.9]))
    return Match(edges, routes_q, int(seen.sum()), free_flow_route_median(free_flow_s, target_s, routes))
