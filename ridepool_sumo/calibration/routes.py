"""Probe routes: shortest paths between random nodes, completed so that every edge is driven.

An edge counts as covered when it is an inner edge of some route (neither the first nor the last,
see :mod:`ridepool_sumo.calibration.probes`). Random OD paths leave about a third of Manhattan's
edges uncovered (links that shortest paths avoid); each gets a short route of its own.
"""

from __future__ import annotations

import numpy as np

from ridepool_sumo.network import TravelTimes


def edge_of_pair(travel_times: TravelTimes) -> dict[tuple[int, int], int]:
    """(from node, to node) -> index of the quickest edge between them."""
    net = travel_times.network
    best: dict[tuple[int, int], int] = {}
    for k in np.argsort(-travel_times.edge_times_s, kind="stable").tolist():
        best[(int(net.edge_from[k]), int(net.edge_to[k]))] = k  # quickest written last
    return best


def path_edges(travel_times: TravelTimes, a: int, b: int, pair_edge: dict[tuple[int, int], int]) -> list[int]:
    nodes = travel_times.path(a, b)
    return [pair_edge[(u, v)] for u, v in zip(nodes[:-1], nodes[1:])]


def random_od_routes(
    travel_times: TravelTimes, n: int, rng: np.random.Generator, turns: set[tuple[int, int]], min_edges: int = 3
) -> list[np.ndarray]:
    """``n`` shortest-path routes between random distinct nodes, each of at least ``min_edges`` edges
    and only through ``turns`` (the SUMO net's connections, as pairs of edge indices)."""
    pair_edge = edge_of_pair(travel_times)
    n_nodes = travel_times.n_nodes
    routes: list[np.ndarray] = []
    while len(routes) < n:
        a, b = (int(x) for x in rng.integers(0, n_nodes, 2))
        if a != b:
            edges = path_edges(travel_times, a, b, pair_edge)
            if len(edges) >= min_edges and all(pair in turns for pair in zip(edges[:-1], edges[1:])):
                routes.append(np.asarray(edges, dtype=np.int64))
    return routes


def covering_routes(
    travel_times: TravelTimes, routes: list[np.ndarray], rng: np.random.Generator, turns: set[tuple[int, int]]
) -> list[np.ndarray]:
    """Three-edge routes (an edge into the tail, the edge, an edge out of the head, through SUMO
    connections ``turns``) for every edge that is no inner edge of ``routes``; turnarounds are
    avoided where the junction has another link. Edges without such a route stay uncovered."""
    net = travel_times.network
    covered = np.zeros(net.n_edges, dtype=bool)
    for r in routes:
        covered[r[1:-1]] = True
    into = [[] for _ in range(net.n_nodes)]
    out = [[] for _ in range(net.n_nodes)]
    for k, (u, w) in enumerate(zip(net.edge_from.tolist(), net.edge_to.tolist())):
        into[w].append(k)
        out[u].append(k)
    extra = []
    for e in np.flatnonzero(~covered).tolist():
        u, w = int(net.edge_from[e]), int(net.edge_to[e])
        before = [k for k in into[u] if (k, e) in turns]
        after = [k for k in out[w] if (e, k) in turns]
        if not before or not after:
            continue
        before = [k for k in before if net.edge_from[k] != w] or before
        after = [k for k in after if net.edge_to[k] != u] or after
        extra.append(np.array([before[rng.integers(len(before))], e, after[rng.integers(len(after))]], dtype=np.int64))
    return extra
