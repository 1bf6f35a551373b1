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

A search may be told to look only at vehicles whose plans changed (``changed[v] > since``): a
request offered again, where no vehicle whose plan is unchanged can have become able to take it
(:class:`~ridepool_sumo.core.match_step.OfferLog`).

A vehicle's old route (arrival times, slack, cost sums: :class:`RouteCache`) does not depend on the
request, and reading it costs a lookup of the large time table per stop, so it is computed once and
kept until the caller marks it stale (:meth:`~ridepool_sumo.core.insertion.InsertionSearch.open_step`):
within a step every request after the first reads it from the cache, and so does a leg between two
old stops that departs in the hour it was planned in.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from ridepool_sumo.core.state import DROPOFF, PICKUP, RELOCATE
from ridepool_sumo.core.stops import layer_of, leg_from, leg_time, leg_to

EPS = 1e-6
INF = np.inf


@numba.njit(cache=True, inline="always")
def _dwell(prev_node: int, node: int, kind: int, base: float, per_pax: float) -> float:
    return 0.0 if kind == RELOCATE else per_pax + (0.0 if node == prev_node else base)


@numba.njit(cache=True, inline="always")
def _after_node(node: int, kind: int) -> int:
    """The node a vehicle 'stands at' after serving a stop (a relocation is no service)."""
    return -1 if kind == RELOCATE else node


# fields of a vehicle's cached old route: per stop k (``rec[v, k, field]``, k = 0..S; the suffix
# sums also at k = n) and per vehicle (``veh[v, field]``); one record per vehicle keeps what a
# search reads of it on a few cache lines, where an array per field costs a cache miss each
(
    _ARR,
    _DEP,
    _LEG,
    _LEG_LAYER,
    _LOAD_AFTER,
    _PREV_AFTER,
    _CUM,
    _CONTRIB,
    _WEIGHT,
    _SLACK,
    _SUF_SLACK,
    _SUF_W,
    _SUF_C,
) = range(13)
(_COST_OLD, _END_NODE_OLD, _END_TIME_OLD, _LAYER0) = range(4)


class RouteCache(NamedTuple):
    """Each vehicle's old route as the search reads it; ``valid[v]`` says vehicle v's record
    describes its present plan. Per stop k: arrival, departure, the leg into it, load after it,
    the node the vehicle stands at after it (-1: none), cost contributions (its own, of stops
    0..k, its weight d contribution / d arrival), its slack and the suffix minimum and sums; per
    vehicle: c(v, ξ), the end node and time of the plan, the layer of the drive from its position.
    Integers are stored as floats (exact)."""

    valid: np.ndarray  # bool (V,)
    rec: np.ndarray  # (V, S + 1, 13)
    veh: np.ndarray  # (V, 4)


def route_cache(n_vehicles: int, max_stops: int) -> RouteCache:
    """An empty cache (nothing valid) for a fleet of this shape."""
    return RouteCache(
        np.zeros(n_vehicles, np.bool_), np.empty((n_vehicles, max_stops + 1, 13)), np.empty((n_vehicles, 4))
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
    layer0 = (
        0
        if one
        else layer_of(t0 if np.isnan(drive_clock[v]) or n == 0 else drive_clock[v], layer_start, layer_len, n_layers)
    )
    c.veh[v, _LAYER0] = layer0
    rec = c.rec
    node, t, prev, ld = s0, t0, s0 if at_stop0 else -1, load[v]
    for k in range(n):
        nk, kk, r = stop_node[v, k], stop_kind[v, k], stop_req[v, k]
        lk = layer0 if one or k == 0 else layer_of(t, layer_start, layer_len, n_layers)
        leg = leg_time(layers[lk], node, k > 0 or at_stop0, nk, leave_node, leave_s, approach_s, overhead)
        a = t + leg
        rec[v, k, _LEG], rec[v, k, _LEG_LAYER] = leg, lk
        rec[v, k, _ARR] = a
        rec[v, k, _DEP] = a + _dwell(prev, nk, kk, dwell_base, dwell_pax)
        if kk == PICKUP:
            ld += 1
            rec[v, k, _WEIGHT] = alpha - 1.0
            rec[v, k, _CONTRIB] = (alpha - 1.0) * a - alpha * req_submit[r]
            rec[v, k, _SLACK] = max(req_lp[r] - a, 0.0)
        elif kk == DROPOFF:
            ld -= 1
            rec[v, k, _WEIGHT] = 1.0
            p = req_pickup[r]
            if np.isnan(p):
                rec[v, k, _CONTRIB] = a
            else:
                rec[v, k, _CONTRIB] = a - p + alpha * (p - req_submit[r])
            rec[v, k, _SLACK] = max(req_ld[r] - a, 0.0)
        else:
            rec[v, k, _WEIGHT] = 0.0
            rec[v, k, _CONTRIB] = 0.0
            rec[v, k, _SLACK] = INF
        rec[v, k, _LOAD_AFTER] = ld
        prev = _after_node(nk, kk)
        rec[v, k, _PREV_AFTER] = prev
        rec[v, k, _CUM] = rec[v, k, _CONTRIB] + (rec[v, k - 1, _CUM] if k > 0 else 0.0)
        node, t = nk, rec[v, k, _DEP]
    rec[v, n, _SUF_SLACK] = INF
    rec[v, n, _SUF_W] = 0.0
    rec[v, n, _SUF_C] = 0.0
    for k in range(n - 1, -1, -1):
        rec[v, k, _SUF_SLACK] = min(rec[v, k, _SLACK], rec[v, k + 1, _SUF_SLACK])
        rec[v, k, _SUF_W] = rec[v, k, _WEIGHT] + rec[v, k + 1, _SUF_W]
        rec[v, k, _SUF_C] = rec[v, k, _CONTRIB] + rec[v, k + 1, _SUF_C]
    if n > 0:
        t_end_old = rec[v, n - 1, _ARR] - now
        c.veh[v, _COST_OLD] = (
            theta * t_end_old + (1.0 - theta) * rec[v, 0, _SUF_C] + (1.0 - theta) * beta * t_end_old * t_end_old
        )
        c.veh[v, _END_NODE_OLD], c.veh[v, _END_TIME_OLD] = stop_node[v, n - 1], rec[v, n - 1, _ARR]
    else:
        c.veh[v, _COST_OLD] = 0.0
        c.veh[v, _END_NODE_OLD], c.veh[v, _END_TIME_OLD] = s0, now
    c.valid[v] = True


@numba.njit(cache=True)
def _insertion_search(
    now,
    o,
    d,
    t_sub_new,
    lp_new,
    ld_new,
    rows,
    since,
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
    changed,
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
    # one layer (daily or SUMO times): every leg out of or into the new stops from the search's rows
    to_o, to_d, from_o, from_d = rows[0], rows[1], rows[2], rows[3]
    for v in range(n_veh):
        if changed[v] <= since:  # its plan is as it was when it could not take the request
            continue
        s0 = pos_node[v]
        t0 = max(pos_time[v], now)
        at_stop0 = dwell_node[v] == s0  # standing at (or leaving) the stop of s0
        n = n_stops[v]
        if n == 1 and stop_kind[v, 0] == RELOCATE:
            n = 0  # a relocation is dropped when the vehicle is matched
        # through its other stops it may reach o in a faster later hour: to_o holds the fastest hour's times
        reach = leg_to(to_o, s0, at_stop0, o, leave_node, leave_s, approach_s, overhead)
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
        rec = c.rec
        cost_old = c.veh[v, _COST_OLD]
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
                    rec[v, i - 1, _DEP],
                    rec[v, i - 1, _LOAD_AFTER],
                    rec[v, i - 1, _PREV_AFTER],
                    rec[v, i - 1, _CUM],
                )
            if b_load + 1 > cap:
                continue
            if one:
                a_p = b_t + leg_to(to_o, b_node, i > 0 or at_stop0, o, leave_node, leave_s, approach_s, overhead)
            else:
                tt = layers[int(c.veh[v, _LAYER0]) if i == 0 else layer_of(b_t, layer_start, layer_len, n_layers)]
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
                    a_j = d_dep + leg_from(from_d, d, stop_node[v, j], leave_s, approach_s, overhead)
                    delay = a_j - rec[v, j, _ARR]
                    dep_j = a_j + _dwell(d, stop_node[v, j], stop_kind[v, j], dwell_base, dwell_pax)
                    tail_delay = dep_j - rec[v, j, _DEP]
                    if delay > rec[v, j, _SLACK] + EPS or tail_delay > rec[v, j + 1, _SUF_SLACK] + EPS:
                        feasible = False
                    total += (
                        rec[v, j, _CONTRIB]
                        + rec[v, j, _WEIGHT] * delay
                        + rec[v, j + 1, _SUF_C]
                        + rec[v, j + 1, _SUF_W] * tail_delay
                    )
                    t_end = a_j if j == n - 1 else rec[v, n - 1, _ARR] + tail_delay
                    end_node = stop_node[v, n - 1]
                else:  # hourly layers: a delayed leg may depart in another hour, so the tail is driven anew
                    k_node, k_dep, k_prev = d, d_dep, d
                    for k in range(j, n):
                        nk, kk = stop_node[v, k], stop_kind[v, k]
                        lk = layer_of(k_dep, layer_start, layer_len, n_layers)
                        if k > j and lk == rec[v, k, _LEG_LAYER]:  # old stop to old stop in the old leg's hour
                            a_k = k_dep + rec[v, k, _LEG]
                        else:
                            a_k = k_dep + leg_time(
                                layers[lk], k_node, True, nk, leave_node, leave_s, approach_s, overhead
                            )
                        if a_k - rec[v, k, _ARR] > rec[v, k, _SLACK] + EPS:
                            feasible = False
                            break
                        total += rec[v, k, _CONTRIB] + rec[v, k, _WEIGHT] * (a_k - rec[v, k, _ARR])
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
                if rec[v, j, _LOAD_AFTER] + 1 > cap:
                    break
                nj, kj = stop_node[v, j], stop_kind[v, j]
                lj = 0 if one else layer_of(c_dep, layer_start, layer_len, n_layers)
                if j > i and lj == rec[v, j, _LEG_LAYER]:  # old stop j-1 to old stop j in the old leg's hour
                    a = c_dep + rec[v, j, _LEG]
                elif one:  # j == i: from the new pickup
                    a = c_dep + leg_from(from_o, o, nj, leave_s, approach_s, overhead)
                else:
                    a = c_dep + leg_time(layers[lj], c_node, True, nj, leave_node, leave_s, approach_s, overhead)
                if a - rec[v, j, _ARR] > rec[v, j, _SLACK] + EPS:
                    break
                c_cum += rec[v, j, _CONTRIB] + rec[v, j, _WEIGHT] * (a - rec[v, j, _ARR])
                c_dep = a + _dwell(c_prev, nj, kj, dwell_base, dwell_pax)
                c_prev = _after_node(nj, kj)
                c_node = nj
        if best_i >= 0:
            out_v[count] = v
            out_i[count] = best_i
            out_j[count] = best_j
            out_cb[count] = cost_old
            out_ca[count] = cost_old + best
            out_enb[count] = int(c.veh[v, _END_NODE_OLD])
            out_etb[count] = c.veh[v, _END_TIME_OLD]
            out_ena[count] = best_end_node
            out_eta[count] = best_end_time
            count += 1
    return count


@numba.njit(cache=True)
def fill_rows(rows, to_table, layer0, leave_node, o, d, one):
    """The rows a search for ``o`` -> ``d`` reads (why: :meth:`~ridepool_sumo.core.insertion.InsertionSearch._row_tables`)."""
    rows[0, :] = to_table[o]
    if one:
        rows[1, :] = to_table[d]
        rows[2, :] = layer0[leave_node[o]]
        rows[3, :] = layer0[leave_node[d]]


@numba.njit(cache=True)
def _insert_stops(stop_node, stop_kind, stop_req, v, n, i, j, origin, dest, r):
    """Row ``v``'s first ``n`` stops become old[:i] + P + old[i:j] + D + old[j:] in place."""
    for k in range(n - 1, j - 1, -1):
        stop_node[v, k + 2], stop_kind[v, k + 2], stop_req[v, k + 2] = stop_node[v, k], stop_kind[v, k], stop_req[v, k]
    for k in range(j - 1, i - 1, -1):
        stop_node[v, k + 1], stop_kind[v, k + 1], stop_req[v, k + 1] = stop_node[v, k], stop_kind[v, k], stop_req[v, k]
    stop_node[v, i], stop_kind[v, i], stop_req[v, i] = origin, PICKUP, r
    stop_node[v, j + 1], stop_kind[v, j + 1], stop_req[v, j + 1] = dest, DROPOFF, r
