"""Closed links of a what-if scenario: which they are, and that the rest still connects every node.

A closure keeps the links in the SUMO net (so edge indices stay those of the data) and takes them
away from traffic at the start of a run: SUMO disallows every vehicle class on their lanes, and the
planner gives them :data:`CLOSED_TIME_S`, so no planned path, stop or entry link uses them. A
closure may not cut a node off: the fleet and the demand are drawn over all nodes.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from shapely import contains_xy
from shapely.geometry import Polygon

from ridepool_sumo.data.roads import RoadNetwork
from ridepool_sumo.errors import UsageError
from ridepool_sumo.scenario.spec import ClosureSpec

CLOSED_TIME_S = 1.0e6
"""A closed link's planning time: longer than any detour, finite (the all-pairs needs finite times)."""


def closed_edges(
    specs: list[tuple[ClosureSpec, str]], network: RoadNetwork, node_zone_id: np.ndarray | None
) -> np.ndarray:
    """Sorted indices of the links the closures close (each with the file it is from: the scenario's
    own, a run's ``--closures``); ``node_zone_id`` is each node's TLC LocationID."""
    closed = np.zeros(network.n_edges, dtype=bool)
    for spec, where in specs:
        closed |= _closed_by(spec, network, node_zone_id, where)
    _check_connected(network, closed, " and ".join(where for spec, where in specs if spec))
    return np.flatnonzero(closed)


def _closed_by(spec: ClosureSpec, network: RoadNetwork, node_zone_id: np.ndarray | None, where: str) -> np.ndarray:
    closed = np.zeros(network.n_edges, dtype=bool)
    if spec.edge_ids:
        pos = {int(e): k for k, e in enumerate(network.edge_id)}
        missing = [e for e in spec.edge_ids if e not in pos]
        if missing:
            raise UsageError(f"{where}: [closures] edges: no edge with id {missing[0]} in the network")
        closed[[pos[e] for e in spec.edge_ids]] = True
    if spec.zone_ids:
        if node_zone_id is None:
            raise UsageError(f"{where}: [closures] zones needs the TLC zones of the data directory")
        in_zone = np.isin(node_zone_id, spec.zone_ids)
        closed |= in_zone[network.edge_from] & in_zone[network.edge_to]
    if spec.polygon:
        lon, lat = np.array(spec.polygon).T
        inside = contains_xy(Polygon(zip(lon, lat)), network.lon, network.lat)
        closed |= inside[network.edge_from] & inside[network.edge_to]
    if spec and not closed.any():
        raise UsageError(f"{where}: [closures] selects no link of the network")
    return closed


def _check_connected(network: RoadNetwork, closed: np.ndarray, where: str) -> None:
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    keep = ~closed
    graph = csr_matrix(
        (np.ones(int(keep.sum())), (network.edge_from[keep], network.edge_to[keep])),
        shape=(network.n_nodes, network.n_nodes),
    )
    n, label = connected_components(graph, directed=True, connection="strong")
    if n > 1:
        main = np.bincount(label).argmax()
        cut = network.node_id[label != main]
        raise UsageError(
            f"{where}: [closures] cut {len(cut)} node(s) off the rest of the network (node ids {', '.join(map(str, cut[:5].tolist()))}{' ...' if len(cut) > 5 else ''}); close fewer links"
        )


def with_closures(network: RoadNetwork, closed: np.ndarray) -> RoadNetwork:
    """The network as the planner sees it: closed links take :data:`CLOSED_TIME_S` at every hour."""
    if not len(closed):
        return network
    time_s, hourly = network.time_s.copy(), network.hourly_by_column_s.copy()
    time_s[closed], hourly[closed] = CLOSED_TIME_S, CLOSED_TIME_S
    return dataclasses.replace(network, time_s=time_s, hourly_by_column_s=hourly)
