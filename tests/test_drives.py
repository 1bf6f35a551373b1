"""The compiled booking of the taxis' drives against the obvious one, taxi by taxi in numpy."""

from __future__ import annotations

import numpy as np

from ridepool_sumo.sim.sumo.drives import Drives, RouteIndices


def reference_step(drives: dict, moving, edge, lane_pos, route_index, t, served, planned, length, real, seen) -> list:
    """One step as the planner booked it before it was compiled: numpy on each taxi's covered edges."""
    new = []
    for v in moving.tolist():
        prev = drives.get(v)
        if prev is None or served[v] or route_index[v] < prev[1]:
            new.append(v)
            continue
        route, i0, pos0, t0 = prev
        e, index = edge[v], route_index[v]
        if index >= len(route) or route[index] != e:
            drives.pop(v)
            continue
        covered = route[i0 : index + 1]
        share = planned[covered].copy()
        share[0] *= 1.0 - pos0 / length[covered[0]]
        share[-1] -= (1.0 - lane_pos[v] / length[e]) * planned[e]
        share = np.maximum(share, 0.0)
        total = share.sum()
        if total > 0:
            real[covered] += (t - t0) * share / total
            seen[covered] += share
        else:
            real[e] += t - t0
        drives[v] = (route, index, lane_pos[v], t)
    return new


def test_compiled_drives_book_what_numpy_books_bit_for_bit():
    """Random routes (long ones, past numpy's 8-element unrolling and 128-element halving; edges
    visited twice, whose ``a[idx] += x`` keeps the last write), partial progress, standstill,
    served stops, route changes: both accumulators equal to the last bit, and the same taxis start
    new drives."""
    rng = np.random.default_rng(11)
    n_edges, n_taxis = 40, 30
    planned, length = rng.uniform(2.0, 40.0, n_edges), rng.uniform(20.0, 300.0, n_edges)
    fast, slow = Drives(n_taxis), {}
    real_f, seen_f, real_s, seen_s = (np.zeros(n_edges) for _ in range(4))
    edge, lane_pos, index = np.zeros(n_taxis, np.int64), np.zeros(n_taxis), np.zeros(n_taxis, np.int64)
    routes = [rng.integers(0, n_edges, rng.integers(1, 300)) for _ in range(n_taxis)]
    for step in range(60):
        t = 30.0 * (step + 1)
        for v in range(n_taxis):
            if rng.random() < 0.05:  # a new plan: another route from its start
                routes[v], index[v] = rng.integers(0, n_edges, rng.integers(1, 300)), 0
            elif rng.random() < 0.8:
                index[v] = min(index[v] + rng.integers(0, 12), len(routes[v]) - 1)
            edge[v] = routes[v][index[v]] if rng.random() > 0.03 else (routes[v][index[v]] + 1) % n_edges
            lane_pos[v] = rng.uniform(0.0, length[edge[v]])
        moving = np.flatnonzero(rng.random(n_taxis) < 0.9)
        served = rng.random(n_taxis) < 0.05
        started = fast.advance(moving, edge, lane_pos, index, t, served, planned, length, real_f, seen_f)
        expected = reference_step(slow, moving, edge, lane_pos, index, t, served, planned, length, real_s, seen_s)
        assert started.tolist() == expected
        for v in expected:
            fast.begin(v, routes[v], int(index[v]), float(lane_pos[v]), t)
            slow[v] = (routes[v], int(index[v]), float(lane_pos[v]), t)
        assert np.array_equal(real_f, real_s) and np.array_equal(seen_f, seen_s)
    assert real_f.sum() > 0 and (fast.index >= 0).sum() > n_taxis // 2  # drives were followed and booked


def test_a_route_is_converted_again_exactly_when_its_edges_changed():
    """A taxi's route, as edge indices, follows what SUMO says its edges are now: the same edges
    give the conversion kept from before, other edges (of the same length too) a new one."""
    edge_index = {f"e{k}": k for k in range(10)}
    routes = RouteIndices(2, edge_index)
    first = routes.of(0, ("e3", "e4", "e5"))
    assert first.tolist() == [3, 4, 5] and routes.of(1, ("e3", "e4", "e5")) is not first
    assert routes.of(0, ("e3", "e4", "e5")) is first
    assert routes.of(0, ("e3", "e4", "e6")).tolist() == [3, 4, 6]
    assert routes.of(0, ("e9",)).tolist() == [9] and routes.of(1, ("e3", "e4", "e5")).tolist() == [3, 4, 5]
