"""The stop model by hand: which link of a node holds its stop, where on it, and which node a
taxi on a link is at for planning."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from helpers import line_network

from ridepool_sumo.core.stops import StopModel, stop_hosts, stop_links
from ridepool_sumo.network import TravelTimes


def star_network(lengths_m, times_s):
    """Node 0 with one outgoing link to each of nodes 1.. of the given lengths and times, and a
    link back from each."""
    n = len(lengths_m)
    base = line_network(1.0, n + 1)
    e_from = np.r_[np.zeros(n), np.arange(1, n + 1)].astype(np.int32)
    e_to = np.r_[np.arange(1, n + 1), np.zeros(n)].astype(np.int32)
    length = np.r_[lengths_m, lengths_m].astype(float)
    time = np.r_[times_s, times_s].astype(float)
    return dataclasses.replace(
        base,
        edge_id=np.arange(1, 2 * n + 1),
        edge_from=e_from,
        edge_to=e_to,
        length_m=length,
        time_s=time,
        hourly_by_column_s=np.repeat(time[:, None], 24, axis=1),
    )


def test_a_nodes_stop_link_is_its_quickest_link_of_at_least_20_m():
    """Out of node 0: 15 m in 1 s, exactly 20 m in 2 s, 60 m in 3 s: the 20 m link (the 15 m one is
    too short); the stop 10 m into it (25 m, at most half the link)."""
    edge, pos = stop_links(star_network([15.0, 20.0, 60.0], [1.0, 2.0, 3.0]))
    assert edge[0] == 1 and pos[0] == pytest.approx(10.0)
    edge, _ = stop_links(star_network([15.0, 12.0], [1.0, 2.0]))
    assert edge[0] == 0  # none long enough: the longest


def test_positions_on_a_stop_link_are_its_node_until_the_stop():
    """Node 0's stop link is 60 m with the stop 25 m in: up to 25.1 m a taxi is at node 0 (it stands
    at or brakes into the stop), beyond it and on any other link it is at the link's head."""
    net = star_network([60.0, 70.0], [3.0, 4.0])
    model = StopModel.on_stop_links(net, net.time_s, 0.0)
    assert model.stop_edge[0] == 0 and model.stop_pos_m[0] == pytest.approx(25.0)
    nodes = model.position_nodes(net, np.array([0, 0, 0, 0, 1]), np.array([0.0, 25.0, 25.1, 25.2, 3.0]))
    assert nodes.tolist() == [0, 0, 0, 1, 2]


def test_a_node_without_an_outgoing_link_is_named():
    """Nodes 2 and 3 of the star only have a link in (their links back removed): no link can hold
    their stops; the error names the first."""
    net = star_network([30.0, 40.0, 50.0], [1.0, 2.0, 3.0])
    keep = ~np.isin(net.edge_from, [2, 3])
    net = dataclasses.replace(
        net,
        edge_id=net.edge_id[keep],
        edge_from=net.edge_from[keep],
        edge_to=net.edge_to[keep],
        length_m=net.length_m[keep],
        time_s=net.time_s[keep],
        hourly_by_column_s=net.hourly_by_column_s[keep],
    )
    with pytest.raises(ValueError, match=r"^node 2 has no outgoing link for a stop$"):
        stop_links(net)


def test_an_uncalibrated_leg_is_leave_path_approach():
    """No leg term given (the leg calibration's starting model): from node 1's stop (25 m into its
    60 m / 3 s link to node 0) to node 2's stop (25 m into its 70 m / 4 s link): the rest of the
    stop link (35/60 x 3 = 1.75 s) + the path 0 -> 2 (4 s) + the approach (25/70 x 4 s)."""
    net = star_network([60.0, 70.0], [3.0, 4.0])
    model = StopModel.on_stop_links(net, net.time_s)
    leg = model.leg_times(TravelTimes(net), 0.0, np.array([1]), np.array([True]), np.array([2]))
    assert leg[0] == pytest.approx(1.75 + 4.0 + 25.0 / 70.0 * 4.0)


def test_a_node_without_a_link_for_a_stop_has_the_stop_of_the_node_next_door():
    """Nodes 0-1-2-3 on a line; 0 <-> 1 is 1 m (0.05 s), 1 <-> 2 60 m (3 s), 2 <-> 3 40 m (2 s). Node
    0 has no link of 20 m: its stop is node 1's, 25 m into 1 -> 2, reached over 0 -> 1 (approach
    0.05 + 25/60 x 3 s), and a taxi standing there is at node 1. Where the node next door has no
    such link either, a node keeps its own longest link (and without ``next_door`` every node)."""
    net = line_network(1.0, 4)
    length = {(0, 1): 1.0, (1, 0): 1.0, (1, 2): 60.0, (2, 1): 60.0, (2, 3): 40.0, (3, 2): 40.0}
    lengths = np.array([length[(a, b)] for a, b in zip(net.edge_from.tolist(), net.edge_to.tolist())])
    net = dataclasses.replace(net, length_m=lengths, time_s=lengths / 20.0)
    link = {(a, b): k for k, (a, b) in enumerate(zip(net.edge_from.tolist(), net.edge_to.tolist()))}
    model = StopModel.on_stop_links(net, net.time_s)
    assert model.stop_edge[0] == model.stop_edge[1] == link[(1, 2)] and model.stop_pos_m[0] == 25.0
    assert model.approach_s[0] == pytest.approx(0.05 + 25.0 / 60.0 * 3.0)
    assert model.approach_s[1] == pytest.approx(25.0 / 60.0 * 3.0)
    assert model.leave_node[0] == 2 and model.leave_s[0] == pytest.approx(35.0 / 60.0 * 3.0)
    assert model.position_nodes(net, np.array([link[(1, 2)]]), np.array([10.0])).tolist() == [1]
    own = StopModel.on_stop_links(net, net.time_s, next_door=False)
    assert own.stop_edge[0] == link[(0, 1)] and own.approach_s[0] == pytest.approx(0.025)

    short = dataclasses.replace(net, length_m=np.ones(net.n_edges), time_s=np.full(net.n_edges, 0.05))
    assert stop_hosts(short, stop_links(short)[0]).node.tolist() == [0, 1, 2, 3]
