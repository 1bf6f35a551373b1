"""The all-pairs oracle against networkx Dijkstra on the real network, cache and refresh; the hourly stack."""

from __future__ import annotations

import concurrent.futures
import dataclasses

import networkx as nx
import numpy as np
import pytest
from helpers import random_network

from ridepool_sumo.core.insertion import InsertionSearch
from ridepool_sumo.network import TravelTimes
from ridepool_sumo.network.hourly import HourlyTravelTimes
from ridepool_sumo.network.travel_times import all_pairs_columns_into, new_table_file
from ridepool_sumo.processes import worker_pool
from ridepool_sumo.sim.sumo.rebuild import Rebuild


def test_times_and_paths_equal_networkx_dijkstra(manhattan):
    net, tt = manhattan.network, manhattan.travel_times
    g = net.to_networkx()
    rng = np.random.default_rng(7)
    for source in rng.integers(0, net.n_nodes, 6):
        times = nx.single_source_dijkstra_path_length(g, int(source), weight="time")
        targets = rng.integers(0, net.n_nodes, 300)
        expect = np.array([times[int(t)] for t in targets])
        assert np.allclose(tt.time_s[source, targets], expect, rtol=1e-6, atol=1e-3)
        for target in targets[:20]:
            path = tt.path(int(source), int(target))
            assert path[0] == source and path[-1] == target
            along = sum(g[a][b]["time"] for a, b in zip(path, path[1:]))
            assert along == pytest.approx(times[int(target)], rel=1e-6)


def test_diagonal_and_connectivity(manhattan):
    tt = manhattan.travel_times
    assert np.all(np.diag(tt.time_s) == 0) and np.all(np.diag(tt.next_hop) == -1)
    assert np.isfinite(tt.time_s).all() and tt.time_s.dtype == np.float32
    assert 2000 < tt.time_s.max() < 3500


def test_cache_roundtrip_and_refresh(tmp_path, monkeypatch):
    monkeypatch.setenv("RIDEPOOL_CACHE", str(tmp_path))
    net = random_network(40, 3)
    first = TravelTimes(net)
    assert len(list((tmp_path / "travel_times").iterdir())) == 1
    again = TravelTimes(net)
    assert np.array_equal(first.time_s, again.time_s) and np.array_equal(first.next_hop, again.next_hop)
    slower = net.time_s * 2.0
    again.refresh(slower)
    assert np.allclose(again.time_s, 2.0 * first.time_s, rtol=1e-6)
    assert again.key != first.key
    assert len(list((tmp_path / "travel_times").iterdir())) == 2
    with pytest.raises(ValueError, match="positive"):
        again.refresh(np.zeros(net.n_edges))


def test_hourly_stack_slides_in_place_to_what_a_fresh_stack_holds():
    """The stack slides hour by hour in place (one stack in memory); each slide must hold what a
    stack built at that hour holds, and the planner's fastest-layer bound must follow it."""
    net = random_network(30, 5)
    rng = np.random.default_rng(3)
    net = dataclasses.replace(net, hourly_by_column_s=net.hourly_by_column_s * rng.uniform(1.0, 3.0, (net.n_edges, 24)))
    stack = HourlyTravelTimes(net, 0.0, use_cache=False)
    search = InsertionSearch(stack, 0.0, 0.0)
    search._row_tables()
    for hour in (1, 2, 5, 6, 23, 24):
        stack.advance(hour * 3600.0 + 10.0)
        fresh = HourlyTravelTimes(net, hour * 3600.0, use_cache=False)
        assert stack.hours == fresh.hours and stack.layer_start_s == fresh.layer_start_s
        assert np.array_equal(stack.time_layers, fresh.time_layers)
        assert np.array_equal(stack.next_hop_layers, fresh.next_hop_layers)
        assert np.shares_memory(stack.time_s, stack.time_layers)
        assert np.array_equal(stack.time_s, fresh.time_s)
        assert np.array_equal(search._row_tables()[0], fresh.time_layers.min(axis=0).T)


@pytest.mark.parametrize("seed", range(8))
def test_compiled_all_pairs_times_equal_scipys_to_the_last_bit(seed, tmp_path):
    """The SUMO refresh's compiled Dijkstra, built in two shares of columns, against scipy's (the
    full build's), on random networks with random link times, float32 for float32; and a
    disconnected network is refused."""
    rng = np.random.default_rng(seed)
    net = random_network(int(rng.integers(5, 60)), seed)
    times = net.time_s * rng.uniform(0.5, 4.0, net.n_edges)
    cut = int(rng.integers(1, net.n_nodes))

    def table(edge_from, edge_to, edge_times):
        path = str(tmp_path / "table.npy")
        new_table_file(path, net.n_nodes)
        for bounds in ((0, cut), (cut, net.n_nodes)):
            all_pairs_columns_into(path, net.n_nodes, edge_from, edge_to, edge_times, *bounds)
        return np.load(path)

    assert np.array_equal(table(net.edge_from, net.edge_to, times), TravelTimes(net, times, use_cache=False).time_s)
    one_way = np.flatnonzero(net.edge_from == net.edge_from[0])
    keep = np.setdiff1d(np.arange(net.n_edges), np.flatnonzero(net.edge_to == net.edge_to[one_way[0]]))
    with pytest.raises(ValueError, match="not strongly connected"):
        table(net.edge_from[keep], net.edge_to[keep], times[keep])


def test_a_rebuild_split_between_worker_and_caller_is_the_full_table(tmp_path):
    """The refresh's rebuild on a worker process: asked for at once (most shares not started: half
    built by the caller, half handed back) and after the worker finished, it is scipy's table;
    its table file is gone after, and a discarded rebuild leaves none."""
    net = random_network(300, 4, extent_m=6000.0)
    times = net.time_s * np.random.default_rng(4).uniform(0.5, 4.0, net.n_edges)
    expect = TravelTimes(net, times, use_cache=False).time_s
    with worker_pool(1) as pool:
        assert np.array_equal(Rebuild(pool, net, times, str(tmp_path / "now")).table(), expect)
        later = Rebuild(pool, net, times, str(tmp_path / "later"))
        concurrent.futures.wait(later._futures)
        assert np.array_equal(later.table(), expect)
        discarded = Rebuild(pool, net, times, str(tmp_path / "gone"))
        discarded.discard()
    assert not list(tmp_path.iterdir())
