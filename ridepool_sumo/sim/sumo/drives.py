"""The taxis' drives between two steps, booked onto the edges they covered in one compiled pass.

Every step, each taxi that drove the whole step adds what it realised to the edges it covered
(see :mod:`ridepool_sumo.sim.sumo.planning_times`). A thousand taxis move at the peak; booked one
by one in Python with numpy's small-array calls that was a third of the state sync. The arithmetic
here is numpy's, operation for operation (the gather-add-scatter of ``a[idx] += x``, whose repeated
indices keep the last write, and numpy's pairwise sum), so the measured times do not change.
"""

from __future__ import annotations

import numba
import numpy as np

from ridepool_sumo.core.choice_rules import pairwise_sum


class Drives:
    """Per taxi: the route (edge indices) of its current drive and where it was at the last step
    (route index, lane position, time); a route index of -1 means no drive is being followed."""

    def __init__(self, n_vehicles: int) -> None:
        self.index = np.full(n_vehicles, -1, np.int64)
        self.lane_pos_m = np.zeros(n_vehicles)
        self.t_s = np.zeros(n_vehicles)
        self.route_len = np.zeros(n_vehicles, np.int64)
        self.routes = np.zeros((n_vehicles, 64), np.int64)

    def forget(self, v: int | np.ndarray) -> None:
        self.index[v] = -1

    def begin(self, v: int, route: np.ndarray, index: int, lane_pos_m: float, t: float) -> None:
        """Taxi v follows ``route`` from ``index`` (at ``lane_pos_m``) since ``t``."""
        if len(route) > self.routes.shape[1]:
            wider = np.zeros((self.routes.shape[0], 2 * len(route)), np.int64)
            wider[:, : self.routes.shape[1]] = self.routes
            self.routes = wider
        self.routes[v, : len(route)] = route
        self.route_len[v] = len(route)
        self.index[v], self.lane_pos_m[v], self.t_s[v] = index, lane_pos_m, t

    def advance(
        self,
        moving: np.ndarray,
        edge: np.ndarray,
        lane_pos_m: np.ndarray,
        route_index: np.ndarray,
        t: float,
        served: np.ndarray,
        planned_s: np.ndarray,
        length_m: np.ndarray,
        seen_real_s: np.ndarray,
        seen_planned_s: np.ndarray,
    ) -> np.ndarray:
        """Book the step of every moving taxi that continues its drive (in taxi order) into the
        accumulators; returns the taxis that start a new drive (the caller reads their routes)."""
        new = np.empty(len(moving), np.int64)
        n_new = _advance(
            np.asarray(moving, np.int64),
            edge,
            lane_pos_m,
            route_index,
            float(t),
            served,
            self.index,
            self.lane_pos_m,
            self.t_s,
            self.route_len,
            self.routes,
            planned_s,
            length_m,
            seen_real_s,
            seen_planned_s,
            new,
        )
        return new[:n_new]


class RouteIndices:
    """Each taxi's SUMO route as edge indices, converted again only when its edges changed: most
    drives begin after a stop, on the route the last dispatch gave. (SUMO reuses route ids for
    new routes, so the id cannot tell.)"""

    def __init__(self, n_vehicles: int, edge_index: dict[str, int]) -> None:
        self._edge_index = edge_index
        self._edges: list[tuple[str, ...]] = [()] * n_vehicles
        self._indices = [np.empty(0, np.int64)] * n_vehicles

    def of(self, v: int, edges: tuple[str, ...]) -> np.ndarray:
        """The indices of ``edges``, taxi v's route now."""
        if edges != self._edges[v]:
            self._indices[v] = np.fromiter(map(self._edge_index.__getitem__, edges), np.int64, len(edges))
            self._edges[v] = edges
        return self._indices[v]


@numba.njit(cache=True)
def _advance(
    moving,
    edge,
    lane_pos,
    route_index,
    t,
    served,
    index,
    pos,
    t_at,
    route_len,
    routes,
    planned,
    length,
    real,
    seen,
    new,
):
    n_new = 0
    share = np.empty(routes.shape[1])
    gathered = np.empty(routes.shape[1])
    for v in moving:
        i0, idx, e = index[v], route_index[v], edge[v]
        if i0 < 0 or served[v] or idx < i0:
            new[n_new] = v
            n_new += 1
            continue
        if idx >= route_len[v] or routes[v, idx] != e:  # the route changed (a gridlock relief, SUMO's taxi device)
            index[v] = -1
            continue
        m = idx - i0 + 1
        for k in range(m):
            share[k] = planned[routes[v, i0 + k]]
        share[0] *= 1.0 - pos[v] / length[routes[v, i0]]
        share[m - 1] -= (1.0 - lane_pos[v] / length[e]) * planned[e]
        for k in range(m):
            share[k] = max(share[k], 0.0)
        total = pairwise_sum(share, 0, m)
        if total > 0:
            dt = t - t_at[v]
            for k in range(m):
                gathered[k] = real[routes[v, i0 + k]] + dt * share[k] / total
            for k in range(m):
                real[routes[v, i0 + k]] = gathered[k]
            for k in range(m):
                gathered[k] = seen[routes[v, i0 + k]] + share[k]
            for k in range(m):
                seen[routes[v, i0 + k]] = gathered[k]
        else:  # no progress at all: the whole step was spent on this edge
            real[e] += t - t_at[v]
        index[v], pos[v], t_at[v] = idx, lane_pos[v], t
    return n_new
