"""Where a stop at a node really is, as the insertion kernel sees it (the planner's stop model).

The static simulator serves a stop at the node itself. SUMO cannot stop on a junction: a stop for
node ``n`` sits ``pos`` metres into ``n``'s *stop link* (its quickest outgoing link, see
:func:`stop_links`; for the few nodes with no link long enough, the stop link of the node next
door, reached by a link that ``approach_s`` includes: :func:`stop_hosts`). A taxi reaching the
stop drives from the node into the link (``approach_s``), and one leaving it drives on to the
link's head (``leave_node``, ``leave_s``) before it can turn anywhere. Every driven leg that
ends at a stop also costs ``leg_overhead_s`` (braking into the stop and pulling out of the
previous one, calibrated from SUMO). So the planned time of a leg is

- from a stop at ``a`` to a stop at ``b``: 0 if ``a == b`` (one SUMO stop), else
  ``leave_s[a] + time[leave_node[a], b] + approach_s[b] + leg_overhead_s``;
- from a vehicle passing node ``a`` (not standing at a stop): ``approach_s[b]`` if ``a == b``,
  else ``time[a, b] + approach_s[b] + leg_overhead_s``.

With stops at the nodes (``leave_node[a] = a``, zero times, zero overhead) this is the paper's
``time[a, b]``. ``time`` is the layer of the hour the leg departs in (one layer with daily times,
see :mod:`ridepool_sumo.network.hourly`). Leg times stay a metric (triangle inequality), which the kernel's early exits need:
a detour via a stop at ``y`` drives the whole stop link of ``y``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from ridepool_sumo.data.roads import RoadNetwork

STOP_OFFSET_M = 25.0
"""Stops sit this far into a node's stop link (at most half of it): a taxi arriving at speed can brake."""
SUMO_MIN_STOP_POS_M = 5.0
"""SUMO's taxi device ends a stop no nearer the link start than the taxi's length (5 m)."""
MIN_STOP_LINK_M = 20.0
"""A stop link is at least this long where the node has such a link: on the few-metre links that
split Manhattan's wide junctions, a stopped taxi filled the link, and taxis turning back to reach
such a stop deadlocked each other (seen: 41 taxis stuck for good in a 2,000-taxi peak hour)."""


@dataclass(eq=False)
class StopModel:
    leave_node: np.ndarray  # int32 (N,)
    leave_s: np.ndarray  # float64 (N,)
    approach_s: np.ndarray  # float64 (N,)
    leg_overhead_s: float = 0.0
    stop_edge: np.ndarray | None = None  # int64 (N,) stop link per node (None: stops at nodes)
    stop_pos_m: np.ndarray | None = None  # float64 (N,)
    via_edge: np.ndarray | None = None  # int64 (N,) the link to the node hosting the stop, -1: none

    @classmethod
    def at_nodes(cls, n_nodes: int, leg_overhead_s: float = 0.0) -> StopModel:
        return cls(np.arange(n_nodes, dtype=np.int32), np.zeros(n_nodes), np.zeros(n_nodes), float(leg_overhead_s))

    @classmethod
    def on_stop_links(
        cls, network: RoadNetwork, edge_times_s: np.ndarray, leg_overhead_s: float = 0.0, next_door: bool = True
    ) -> StopModel:
        """Stops on each node's stop link (:func:`stop_links`); with ``next_door``, a node without a
        link long enough for a stop has the stop of the node next door (:func:`stop_hosts`)."""
        edge, pos = stop_links(network)
        via = None
        if next_door:
            hosts = stop_hosts(network, edge)
            edge, pos, via = edge[hosts.node], pos[hosts.node], hosts.via
        model = cls(
            network.edge_to[edge].astype(np.int32),
            np.zeros(network.n_nodes),
            np.zeros(network.n_nodes),
            float(leg_overhead_s),
            edge,
            pos,
            via,
        )
        model.set_edge_times(network, edge_times_s)
        return model

    def set_edge_times(self, network: RoadNetwork, edge_times_s: np.ndarray) -> None:
        """Stop-link times from new planning edge times (in place: the kernel reads them each search)."""
        if self.stop_edge is None:
            return
        frac = self.stop_pos_m / network.length_m[self.stop_edge]
        times = np.asarray(edge_times_s, dtype=np.float64)
        t = times[self.stop_edge]
        self.approach_s[:] = frac * t
        if self.via_edge is not None:
            self.approach_s[:] += np.where(self.via_edge >= 0, times[np.maximum(self.via_edge, 0)], 0.0)
        self.leave_s[:] = (1.0 - frac) * t

    def position_nodes(self, network: RoadNetwork, edge: np.ndarray, pos_m: np.ndarray) -> np.ndarray:
        """The node a vehicle at ``pos_m`` on ``edge`` is at for planning: the node whose stop it stands
        at or brakes into (on that node's stop link, up to the stop), else the edge's head, which it
        reaches next. One rule for the live fleet state and for SUMO's FCD (learning)."""
        edge = np.asarray(edge, dtype=np.int64)
        tail = network.edge_from[edge]
        at_stop = (self.stop_edge[tail] == edge) & (
            np.asarray(pos_m) <= np.maximum(self.stop_pos_m[tail], SUMO_MIN_STOP_POS_M) + 0.1
        )
        return np.where(at_stop, tail, network.edge_to[edge]).astype(np.int32)

    def leg_times(self, times, depart_s: np.ndarray, a: np.ndarray, from_stop: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Planned leg times (vectorized): departing at ``depart_s`` from ``a`` (a stop where
        ``from_stop``) to stops ``b``; ``times`` has ``time_layers``, ``layer_start_s``, ``layer_len_s``
        (a :class:`~ridepool_sumo.network.TravelTimes` or its hourly stack)."""
        arrays = np.broadcast_arrays(
            np.asarray(depart_s, np.float64),
            np.asarray(a, np.int64),
            np.asarray(b, np.int64),
            np.asarray(from_stop, np.bool_),
        )
        shape = arrays[0].shape
        depart_s, a, b, from_stop = (np.array(x).ravel() for x in arrays)  # writeable copies for numba
        out = _legs(
            times.time_layers,
            float(times.layer_start_s),
            float(times.layer_len_s),
            depart_s,
            a,
            from_stop,
            b,
            self.leave_node,
            self.leave_s,
            self.approach_s,
            self.leg_overhead_s,
        )
        return out.reshape(shape)


def stop_links(network: RoadNetwork) -> tuple[np.ndarray, np.ndarray]:
    """Per node its stop link (the quickest outgoing link by daily-mean time of those at least
    ``MIN_STOP_LINK_M`` long, else the longest) and the stop's position on it (``STOP_OFFSET_M``,
    at most half the link).

    A stop near the start of an outgoing link can be reached from every direction, as the planner
    assumes for a node, and one link per node lets consecutive stops at a node merge into one SUMO
    stop. (Measured on a 5x5 grid: stops at the end of incoming links make taxis loop around
    blocks, +44 % vehicle km; stops on each passenger's own first link make a drop-off and a pickup
    at one node sit on different links, +70 %.)
    """
    too_short = network.length_m < MIN_STOP_LINK_M
    order = np.lexsort(
        (network.time_s, np.where(too_short, -network.length_m, 0.0), too_short, network.edge_from)
    )  # by node, long enough first, quickest first
    first = np.r_[True, network.edge_from[order][1:] != network.edge_from[order][:-1]]
    edge = np.full(network.n_nodes, -1, dtype=np.int64)
    edge[network.edge_from[order][first]] = order[first]
    if (edge < 0).any():
        raise ValueError(f"node {int(np.flatnonzero(edge < 0)[0])} has no outgoing link for a stop")
    return edge, np.minimum(STOP_OFFSET_M, 0.5 * network.length_m[edge])


@dataclass(frozen=True)
class StopHosts:
    """Per node the node whose stop link holds its stop (``node``) and the link that leads there
    from it (``via``; -1 where a node hosts its own stop)."""

    node: np.ndarray
    via: np.ndarray


def stop_hosts(network: RoadNetwork, stop_edge: np.ndarray) -> StopHosts:
    """A node hosts its own stop, unless none of its outgoing links is ``MIN_STOP_LINK_M`` long
    and one leads to a node whose stop link is: then that node (by the quickest such link) hosts
    it. Such nodes are wide junctions split into nodes a metre apart: a taxi stopped on a link of
    1 m filled it and could not pull out again, and the queue behind it spilled back over the
    links before it (``results/congestion/findings.md``)."""
    long_enough = network.length_m[stop_edge] >= MIN_STOP_LINK_M
    node, via = np.arange(network.n_nodes), np.full(network.n_nodes, -1, np.int64)
    for n in np.flatnonzero(~long_enough).tolist():
        out = np.flatnonzero(network.edge_from == n)
        nextdoor = out[long_enough[network.edge_to[out]]]
        if len(nextdoor):
            via[n] = nextdoor[np.argmin(network.time_s[nextdoor])]
            node[n] = network.edge_to[via[n]]
    return StopHosts(node, via)


@numba.njit(cache=True, inline="always")
def layer_of(t, layer_start, layer_len, n_layers):
    """The travel-time layer of departure time ``t`` (one layer: always 0)."""
    k = int(np.floor((t - layer_start) / layer_len))
    return min(max(k, 0), n_layers - 1)


@numba.njit(cache=True, inline="always")
def leg_time(time_s, a, from_stop, b, leave_node, leave_s, approach_s, overhead):
    """Planned time of one leg (see the module docstring) on one layer ``time_s``; compiled into the
    kernels. (The rare case a == b is tested first: numba compiles this shape into a few times
    faster code than the same branches nested under ``from_stop``.)"""
    if a == b:
        return 0.0 if from_stop else approach_s[b]
    if from_stop:
        return leave_s[a] + time_s[leave_node[a], b] + approach_s[b] + overhead
    return time_s[a, b] + approach_s[b] + overhead


@numba.njit(cache=True, inline="always")
def leg_to(col, a, from_stop, b, leave_node, leave_s, approach_s, overhead):
    """:func:`leg_time` to ``b`` read from ``col``, the times of one layer to ``b`` (``col[x] ==
    time_s[x, b]``): the same values from one contiguous row instead of a column."""
    if a == b:
        return 0.0 if from_stop else approach_s[b]
    if from_stop:
        return leave_s[a] + col[leave_node[a]] + approach_s[b] + overhead
    return col[a] + approach_s[b] + overhead


@numba.njit(cache=True, inline="always")
def leg_from(row, a, b, leave_s, approach_s, overhead):
    """:func:`leg_time` from the stop ``a`` (``from_stop``) read from ``row``, the times of one layer
    from ``leave_node[a]`` (``row[x] == time_s[leave_node[a], x]``)."""
    if a == b:
        return 0.0
    return leave_s[a] + row[b] + approach_s[b] + overhead


@numba.njit(cache=True)
def _legs(layers, layer_start, layer_len, depart, a, from_stop, b, leave_node, leave_s, approach_s, overhead):
    out = np.empty(len(a))
    n_layers = layers.shape[0]
    for k in range(len(a)):
        tt = layers[layer_of(depart[k], layer_start, layer_len, n_layers)]
        out[k] = leg_time(tt, a[k], from_stop[k], b[k], leave_node, leave_s, approach_s, overhead)
    return out
