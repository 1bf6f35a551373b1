"""Relocations scored as pseudo-requests into empty routes, compiled (paper Algorithm 2's inner loop).

A rebalancer scores an idle vehicle's relocation as the route of a pseudo-request submitted now
(pickup, drop-off) into its empty plan, costed and chosen exactly as matching costs and chooses a
request (:mod:`.insertion_kernel` for the legs, dwell and route cost; :mod:`.choice_rules` for the
choice). :func:`empty_routes` is that score for a set of vehicles; :func:`choose_relocations`
runs a round of the value rebalancer: one relocation per deficit zone, each taking the best of
the vehicles still free.
"""

from __future__ import annotations

import numba
import numpy as np

from ridepool_sumo.core.choice_rules import choose
from ridepool_sumo.core.stops import layer_of, leg_time


@numba.njit(cache=True)
def empty_routes(
    vehicles,
    pickup,
    dropoff,
    t_submit,
    now,
    pos_time,
    pos_node,
    dwell_node,
    layers,
    layer_start,
    layer_len,
    leave_node,
    leave_s,
    approach_s,
    overhead,
    theta,
    alpha,
    beta,
    dwell_base,
    dwell_pax,
    outs,
):
    """Candidates (``outs``, the search's nine arrays) of each of ``vehicles`` serving
    ``pickup[i]`` -> ``dropoff`` from its empty plan, with no deadlines."""
    out_v, out_i, out_j, out_cb, out_ca, out_enb, out_etb, out_ena, out_eta = outs
    n_layers = layers.shape[0]
    for q in range(len(vehicles)):
        v = vehicles[q]
        start = max(pos_time[v], now)
        pos = pos_node[v]
        at_stop = dwell_node[v] == pos
        a_pick = start + leg_time(
            layers[layer_of(start, layer_start, layer_len, n_layers)],
            pos,
            at_stop,
            pickup[q],
            leave_node,
            leave_s,
            approach_s,
            overhead,
        )
        dwell = dwell_pax + (0.0 if at_stop and pos == pickup[q] else dwell_base)
        leave = a_pick + dwell
        a_drop = leave + leg_time(
            layers[layer_of(leave, layer_start, layer_len, n_layers)],
            pickup[q],
            True,
            dropoff,
            leave_node,
            leave_s,
            approach_s,
            overhead,
        )
        te = a_drop - now
        out_v[q], out_i[q], out_j[q] = v, 0, 0
        out_cb[q] = 0.0
        out_ca[q] = (
            theta * te + (1 - theta) * ((a_drop - a_pick) + alpha * (a_pick - t_submit)) + (1 - theta) * beta * te * te
        )
        out_enb[q], out_etb[q], out_ena[q], out_eta[q] = pos, now, dropoff, a_drop


@numba.njit(cache=True)
def choose_relocations(idle, pickup, targets, now, route_args, rule, outs, scratch, record):
    """For each target in turn (a deficit zone's node), the vehicle among the still free ``idle``
    (``pickup``: each one's pseudo-request pickup) that ``rule`` chooses; returns the chosen
    vehicle per target. ``route_args``: :func:`empty_routes`' arguments after ``now``."""
    free = np.ones(len(idle), np.bool_)
    chosen = np.full(len(targets), -1, np.int64)
    for k in range(len(targets)):
        vehicles = idle[free]
        if len(vehicles) == 0:
            break
        empty_routes(vehicles, pickup[free], targets[k], now, now, *route_args, outs)
        best = choose(rule, now, len(vehicles), outs, scratch, record, k)
        chosen[k] = vehicles[best]
        free[np.flatnonzero(free)[best]] = False
    return chosen
