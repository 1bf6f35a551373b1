"""Insertion of one request into every vehicle's route: feasibility and route cost (compiled).

Route cost (paper Eq. 1 with the NM-beta lookahead term of Hyytiä et al. 2012)::

    c(v, ξ) = θ·T + (1-θ)·(Σ_n J_in-vehicle,n + α·Σ_n J_wait,n) + (1-θ)·β·T²

over the passengers assigned to ``v`` (on board or waiting), T = arrival at the route's last stop
minus now. Pickup time = arrival at the pickup stop, drop-off time = arrival at the drop-off stop.
A stop's contribution is linear in its arrival time ``a``: a pickup adds (α-1)·a - α·t_submit, a
drop-off adds a (minus the pickup time and plus α·wait for a passenger already on board).

Search: for each vehicle that can reach the origin before the latest pickup, every pickup position
i and drop-off position j >= i (new route = old[:i] + P + old[i:j] + D + old[j:]). The old route's
arrival times, loads, cost prefix sums, suffix slack minima and suffix cost weights are computed
once per vehicle; behind the new drop-off the old stops shift by one common delay, so each (i, j) is
checked and costed in O(1) and a vehicle in O(n²) instead of O(n³). Arrival at P and at D never
decreases with i or j (triangle inequality of shortest-path times), which allows early exits.
With hourly travel-time layers (a leg takes the times of the hour it departs in) a common delay
no longer holds, so the tail behind the new drop-off is re-driven stop by stop: O(n³); nor does
the early exit (a later departure may arrive earlier when the next hour is faster), so later
positions are still tried, and a vehicle is passed over only when even the fastest hour's direct
drive misses the latest pickup (a detour through its stops into a much faster hour could, in
principle, still make it: the one approximation).

A stop already late in the current plan (possible when SUMO's traffic delays a vehicle) may not be
delayed further, rather than blocking every insertion.

A vehicle's old route (arrival times, slack, cost sums: :class:`RouteCache`) does not depend on the
request, and reading it costs a lookup of the large time table per stop, so it is computed once and
kept until the caller marks it stale (:meth:`~ridepool_sumo.core.insertion.InsertionSearch.open_step`):
within a step every request after the first reads it from the cache, and the legs between old stops
come from it too.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from ridepool_sumo.core.state import DROPOFF, PICKUP, RELOCATE
from ridepool_sumo.core.stops import layer_of, leg_time, leg_to

EPS = 1e-6
INF = np.inf


@numba.njit(cache=True, inline="always")
def _dwell(prev_node: int, node: int, kind: int, base: float, per_pax: float) -> float:
    if kind == RELOCATE:
        return 0.0
    return per_pax + (0.0 if node == prev_node else base)


@numba.njit(cache=True, inline="always")
def _after_node(node: int, kind: int) -> int:
    """The node a vehicle 'stands at' after serving a stop (a relocation is no service)."""
    return -1 if kind == RELOCATE else node


class RouteCache(NamedTuple):
    """Each vehicle's old route as the search reads it (rows ``[v]``); ``valid[v]`` says row ``v``
    describes the vehicle's present plan."""

    valid: np.ndarray  # bool (V,)
    arr: np.ndarray  # (V, S) arrival at stop k
    dep: np.ndarray  # (V, S) departure from stop k
    leg: np.ndarray  # (V, S) the leg into stop k
    load_after: np.ndarray  # int64 (V, S)
    prev_after: np.ndarray  # int64 (V, S) the node the vehicle stands at after stop k (-1: none)
    cum: np.ndarray  # (V, S) cost contributions of stops 0..k
    contrib: np.ndarray  # (V, S) stop k's cost contribution
    weight: np.ndarray  # (V, S) d contribution / d arrival
    slack: np.ndarray  # (V, S) how much later stop k may be reached
    suf_slack: np.ndarray  # (V, S+1) min slack of stops k..
    suf_w: np.ndarray  # (V, S+1)
    suf_c: np.ndarray  # (V, S+1)
    cost_old: np.ndarray  # (V,) c(v, ξ)
    end_node_old: np.ndarray  # int64 (V,)
    end_time_old: np.ndarray  # (V,)
    layer0: np.ndarray  # int64 (V,) the layer of the drive from the vehicle's position


def route_cache(n_vehicles: int, max_stops: int) -> RouteCache:
    """An empty cache (nothing valid) for a fleet of this shape."""
    v, s = n_vehicles, max_stops
    return RouteCache(
        np.zeros(v, np.bool_),
        *(np.empty((v, s)) for _ in range(3)),
        *(np.empty((v, s), np.int64) for _ in range(2)),
        *(np.empty((v, s)) for _ in range(4)),
        *(np.empty((v, s + 1)) for _ in range(3)),
        np.empty(v),
        np.empty(v, np.int64),
        np.empty(v),
        np.empty(v, np.int64),
    )


@numba.njit(cache=True, inline="always")
def _old_route(
    v,
    now,
    t0,
    at_stop0,
    n,
    pos_node,
    dwell_node,
    drive_clock,
    load,
    stop_node,
    stop_kind,
    stop_req,
    req_submit,
    req_lp,
    req_ld,
    req_pickup,
    layers,
    layer_start,
    layer_len,
    theta,
    alpha,
    beta,
    dwell_base,
    dwell_pax,
    leave_node,
    leave_s,
    approach_s,
    overhead,
    c,
):
    """Row ``v`` of the cache ``c``: vehicle v's old route from its position at ``t0``."""
    n_layers = layers.shape[0]
    one = n_layers == 1
    s0 = pos_node[v]
    # the drive from s0 keeps the link times of the hour it departed in
    c.layer0[v] = (
        0
        if one
        else layer_of(t0 if np.isnan(drive_clock[v]) or n == 0 else drive_clock[v], layer_start, layer_len, n_layers)
    )
    tt0 = layers[c.layer0[v]]
    arr, dep, contrib, weight, slack = c.arr[v], c.dep[v], c.contrib[v], c.weight[v], c.slack[v]
    node, t, prev, ld = s0, t0, s0 if at_stop0 else -1, load[v]
    for k in range(n):
        nk, kk, r = stop_node[v, k], stop_kind[v, k], stop_req[v, k]
        tt = tt0 if one or k == 0 else layers[layer_of(t, layer_start, layer_len, n_layers)]
        leg = leg_time(tt, node, k > 0 or at_stop0, nk, leave_node, leave_s, approach_s, overhead)
        a = t + leg
        c.leg[v, k] = leg
        arr[k] = a
        dep[k] = a + _dwell(prev, nk, kk, dwell_base, dwell_pax)
        if kk == PICKUP:
            ld += 1
            weight[k] = alpha - 1.0
            contrib[k] = (alpha - 1.0) * a - alpha * req_submit[r]
            slack[k] = max(req_lp[r] - a, 0.0)
        elif kk == DROPOFF:
            ld -= 1
            weight[k] = 1.0
            p = req_pickup[r]
            if np.isnan(p):
                contrib[k] = a
            else:
                contrib[k] = a - p + alpha * (p - req_submit[r])
            slack[k] = max(req_ld[r] - a, 0.0)
        else:
            weight[k] = 0.0
            contrib[k] = 0.0
            slack[k] = INF
        c.load_after[v, k] = ld
        prev = _after_node(nk, kk)
        c.prev_after[v, k] = prev
        c.cum[v, k] = contrib[k] + (c.cum[v, k - 1] if k > 0 else 0.0)
        node, t = nk, dep[k]
    c.suf_slack[v, n] = INF
    c.suf_w[v, n] = 0.0
    c.suf_c[v, n] = 0.0
    for k in range(n - 1, -1, -1):
        c.suf_slack[v, k] = min(slack[k], c.suf_slack[v, k + 1])
        c.suf_w[v, k] = weight[k] + c.suf_w[v, k + 1]
        c.suf_c[v, k] = contrib[k] + c.suf_c[v, k + 1]
    if n > 0:
        t_end_old = arr[n - 1] - now
        c.cost_old[v] = theta * t_end_old + (1.0 - theta) * c.suf_c[v, 0] + (1.0 - theta) * beta * t_end_old * t_end_old
        c.end_node_old[v], c.end_time_old[v] = stop_node[v, n - 1], arr[n - 1]
    else:
        c.cost_old[v] = 0.0
        c.end_node_old[v], c.end_time_old[v] = s0, now
    c.valid[v] = True


@numba.njit(cache=True)
def _insertion_search(
    now,
    o,
    d,
    t_sub_new,
    lp_new,
    ld_new,
    pos_node,
    pos_time,
    dwell_node,
    drive_clock,
    load,
    capacity,
    n_stops,
    stop_node,
    stop_kind,
    stop_req,
    req_submit,
    req_lp,
    req_ld,
    req_pickup,
    layers,
    fastest,
    to_o,
    to_d,
    layer_start,
    layer_len,
    theta,
    alpha,
    beta,
    dwell_base,
    dwell_pax,
    leave_node,
    leave_s,
    approach_s,
    overhead,
    c,
    out_v,
    out_i,
    out_j,
    out_cb,
    out_ca,
    out_enb,
    out_etb,
    out_ena,
    out_eta,
):
    n_veh = pos_node.shape[0]
    count = 0
    n_layers = layers.shape[0]
    one = n_layers == 1
    tt1 = layers[0]  # the only layer with daily or SUMO times: no lookup by departure hour
    for v in range(n_veh):
        s0 = pos_node[v]
        t0 = max(pos_time[v], now)
        at_stop0 = dwell_node[v] == s0  # standing at (or leaving) the stop of s0
        n = n_stops[v]
        if n == 1 and stop_kind[v, 0] == RELOCATE:
            n = 0  # a relocation is dropped when the vehicle is matched
        # through its other stops it may reach o in a faster later hour: prune by the fastest hour's times
        if one:  # one layer: the times to o from one contiguous row (the same values)
            reach = leg_to(to_o, s0, at_stop0, o, leave_node, leave_s, approach_s, overhead)
        else:
            reach = leg_time(fastest, s0, at_stop0, o, leave_node, leave_s, approach_s, overhead)
        if t0 + reach > lp_new + EPS:
            continue
        if not c.valid[v]:
            _old_route(
                v,
                now,
                t0,
                at_stop0,
                n,
                pos_node,
                dwell_node,
                drive_clock,
                load,
                stop_node,
                stop_kind,
                stop_req,
                req_submit,
                req_lp,
                req_ld,
                req_pickup,
                layers,
                layer_start,
                layer_len,
                theta,
                alpha,
                beta,
                dwell_base,
                dwell_pax,
                leave_node,
                leave_s,
                approach_s,
                overhead,
                c,
            )
        arr, dep, contrib, weight, slack = c.arr[v], c.dep[v], c.contrib[v], c.weight[v], c.slack[v]
        leg, load_after, prev_after, suf_slack = c.leg[v], c.load_after[v], c.prev_after[v], c.suf_slack[v]
        suf_w, suf_c = c.suf_w[v], c.suf_c[v]
        cost_old = c.cost_old[v]
        tt0 = layers[c.layer0[v]]
        cap = capacity[v]
        pn0 = s0 if at_stop0 else -1

        best = INF
        best_i, best_j = -1, -1
        best_end_node, best_end_time = -1, 0.0
        for i in range(n + 1):
            if i == 0:
                b_node, b_t, b_load, b_prev, b_cum = s0, t0, load[v], pn0, 0.0
            else:
                b_node, b_t, b_load, b_prev, b_cum = (
                    stop_node[v, i - 1],
                    dep[i - 1],
                    load_after[i - 1],
                    prev_after[i - 1],
                    c.cum[v, i - 1],
                )
            if b_load + 1 > cap:
                continue
            if one:
                a_p = b_t + leg_to(to_o, b_node, i > 0 or at_stop0, o, leave_node, leave_s, approach_s, overhead)
            else:
                tt = tt0 if i == 0 else layers[layer_of(b_t, layer_start, layer_len, n_layers)]
                a_p = b_t + leg_time(tt, b_node, i > 0 or at_stop0, o, leave_node, leave_s, approach_s, overhead)
            if a_p > lp_new + EPS:
                if one:
                    break  # later pickup positions arrive no earlier (with hourly layers a later departure may arrive earlier)
                continue
            c_node = o
            c_dep = a_p + _dwell(b_prev, o, PICKUP, dwell_base, dwell_pax)
            c_prev = o
            c_cum = b_cum + (alpha - 1.0) * a_p - alpha * t_sub_new
            for j in range(i, n + 1):
                if one:
                    a_d = c_dep + leg_to(to_d, c_node, True, d, leave_node, leave_s, approach_s, overhead)
                else:
                    tt = layers[layer_of(c_dep, layer_start, layer_len, n_layers)]
                    a_d = c_dep + leg_time(tt, c_node, True, d, leave_node, leave_s, approach_s, overhead)
                if a_d > ld_new + EPS:
                    if one:
                        break  # later drop-off positions arrive no earlier (not so with hourly layers)
                    continue
                d_dep = a_d + _dwell(c_prev, d, DROPOFF, dwell_base, dwell_pax)
                total = c_cum + a_d
                feasible = True
                if j == n:
                    t_end = a_d
                    end_node = d
                elif one:
                    a_j = d_dep + leg_time(tt1, d, True, stop_node[v, j], leave_node, leave_s, approach_s, overhead)
                    delay = a_j - arr[j]
                    dep_j = a_j + _dwell(d, stop_node[v, j], stop_kind[v, j], dwell_base, dwell_pax)
                    tail_delay = dep_j - dep[j]
                    if delay > slack[j] + EPS or tail_delay > suf_slack[j + 1] + EPS:
                        feasible = False
                    total += contrib[j] + weight[j] * delay + suf_c[j + 1] + suf_w[j + 1] * tail_delay
                    t_end = a_j if j == n - 1 else arr[n - 1] + tail_delay
                    end_node = stop_node[v, n - 1]
                else:  # hourly layers: a delayed leg may depart in another hour, so the tail is driven anew
                    k_node, k_dep, k_prev = d, d_dep, d
                    for k in range(j, n):
                        nk, kk = stop_node[v, k], stop_kind[v, k]
                        a_k = k_dep + leg_time(
                            layers[layer_of(k_dep, layer_start, layer_len, n_layers)],
                            k_node,
                            True,
                            nk,
                            leave_node,
                            leave_s,
                            approach_s,
                            overhead,
                        )
                        if a_k - arr[k] > slack[k] + EPS:
                            feasible = False
                            break
                        total += contrib[k] + weight[k] * (a_k - arr[k])
                        k_dep = a_k + _dwell(k_prev, nk, kk, dwell_base, dwell_pax)
                        k_prev = _after_node(nk, kk)
                        k_node = nk
                        t_end = a_k
                    end_node = stop_node[v, n - 1]
                if feasible:
                    te = t_end - now
                    cost_new = theta * te + (1.0 - theta) * total + (1.0 - theta) * beta * te * te
                    if cost_new - cost_old < best:
                        best = cost_new - cost_old
                        best_i, best_j = i, j
                        best_end_node, best_end_time = end_node, t_end
                if j == n:
                    break
                # move old stop j in front of the new drop-off (new passenger still on board)
                if load_after[j] + 1 > cap:
                    break
                nj, kj = stop_node[v, j], stop_kind[v, j]
                if one and j > i:  # from old stop j-1 to old stop j: the old route's leg
                    a = c_dep + leg[j]
                else:
                    tt = tt1 if one else layers[layer_of(c_dep, layer_start, layer_len, n_layers)]
                    a = c_dep + leg_time(tt, c_node, True, nj, leave_node, leave_s, approach_s, overhead)
                if a - arr[j] > slack[j] + EPS:
                    break
                c_cum += contrib[j] + weight[j] * (a - arr[j])
                c_dep = a + _dwell(c_prev, nj, kj, dwell_base, dwell_pax)
                c_prev = _after_node(nj, kj)
                c_node = nj
        if best_i >= 0:
            out_v[count] = v
            out_i[count] = best_i
            out_j[count] = best_j
            out_cb[count] = cost_old
            out_ca[count] = cost_old + best
            out_enb[count] = c.end_node_old[v]
            out_etb[count] = c.end_time_old[v]
            out_ena[count] = best_end_node
            out_eta[count] = best_end_time
            count += 1
    return count


@numba.njit(cache=True)
def _insert_stops(stop_node, stop_kind, stop_req, v, n, i, j, origin, dest, r):
    """Row ``v``'s first ``n`` stops become old[:i] + P + old[i:j] + D + old[j:] in place."""
    for k in range(n - 1, j - 1, -1):
        stop_node[v, k + 2], stop_kind[v, k + 2], stop_req[v, k + 2] = stop_node[v, k], stop_kind[v, k], stop_req[v, k]
    for k in range(j - 1, i - 1, -1):
        stop_node[v, k + 1], stop_kind[v, k + 1], stop_req[v, k + 1] = stop_node[v, k], stop_kind[v, k], stop_req[v, k]
    stop_node[v, i], stop_kind[v, i], stop_req[v, i] = origin, PICKUP, r
    stop_node[v, j + 1], stop_kind[v, j + 1], stop_req[v, j + 1] = dest, DROPOFF, r
