"""Slow, obvious insertion search: builds every candidate route and costs it from the definition.

Used only by tests to check the compiled kernel in ``ridepool_sumo.core.insertion``.
"""

from __future__ import annotations

import math

from ridepool_sumo.core.state import DROPOFF, PICKUP, RELOCATE

EPS = 1e-6


def node_stops(tt):
    """The paper's stops: at the nodes, a leg takes the shortest time between them."""
    return lambda a, from_stop, b, t: float(tt[a][b])


def hourly_node_stops(layers, layer_start, layer_len):
    """Stops at the nodes; a leg takes the times of the layer (hour) of its departure time ``t``,
    the first layer before them and the last after them."""

    def leg(a, from_stop, b, t):
        k = min(max(math.floor((t - layer_start) / layer_len), 0), len(layers) - 1)
        return float(layers[k][a][b])

    return leg


def link_stops(tt, stop_edge_head, stop_edge_time, frac, overhead):
    """Stops ``frac`` into each node's stop link (head node, link time), ``overhead`` per driven leg."""

    def leg(a, from_stop, b, t):
        if a == b:
            return 0.0 if from_stop else frac[b] * stop_edge_time[b]
        start = (1 - frac[a]) * stop_edge_time[a] + float(tt[stop_edge_head[a]][b]) if from_stop else float(tt[a][b])
        return start + frac[b] * stop_edge_time[b] + overhead

    return leg


def simulate_route(start_node, start_time, dwell_node, stops, leg, base, per_pax, first_clock=None):
    """Arrival time at each stop of ``stops`` = [(node, kind, req), ...]; ``leg(a, from_stop, b,
    departure)``; the first leg departs at ``first_clock`` for its times when given (a vehicle on
    the way keeps the times of the hour it set off in)."""
    node, t = start_node, start_time
    prev = dwell_node if dwell_node == start_node else -1
    at_stop = dwell_node == start_node
    arrivals = []
    for s_node, kind, _ in stops:
        a = t + leg(node, at_stop, s_node, first_clock if first_clock is not None and not arrivals else t)
        at_stop = True
        arrivals.append(a)
        dwell = 0.0 if kind == RELOCATE else per_pax + (0.0 if s_node == prev else base)
        prev = -1 if kind == RELOCATE else s_node
        node, t = s_node, a + dwell
    return arrivals


def route_cost(now, stops, arrivals, req, theta, alpha, beta):
    """Eq. 1 + NM-beta: θT + (1-θ)(Σ in-vehicle + α Σ wait) + (1-θ)βT² over the route's passengers."""
    pick, drop = {}, {}
    for (_, kind, r), a in zip(stops, arrivals):
        if kind == PICKUP:
            pick[r] = a
        elif kind == DROPOFF:
            drop[r] = a
    ivt = wait = 0.0
    for r, a_drop in drop.items():
        p = pick.get(r, req[r]["pickup"])
        ivt += a_drop - p
        wait += p - req[r]["submit"]
    T = (arrivals[-1] - now) if arrivals else 0.0
    return theta * T + (1 - theta) * (ivt + alpha * wait) + (1 - theta) * beta * T * T


def feasible(stops, arrivals, old_arrival_of, load0, capacity, req):
    load = load0
    for (_, kind, r), a in zip(stops, arrivals):
        if kind == PICKUP:
            load += 1
            limit = req[r]["lp"]
        elif kind == DROPOFF:
            load -= 1
            limit = req[r]["ld"]
        else:
            limit = math.inf
        if load > capacity:
            return False
        old = old_arrival_of.get((kind, r))
        if a > limit + EPS and (old is None or a > old + EPS):
            return False
    return True


def first_clock_of(vehicle, stops):
    """The time the vehicle's current drive set off, if it is on the way to a planned stop."""
    clock = vehicle.get("drive_clock", math.nan)
    return None if not stops or math.isnan(clock) else clock


def best_insertion(now, vehicle, new_r, req, leg, theta, alpha, beta, base, per_pax, fastest_leg=None):
    """(delta, i, j) of the cheapest feasible insertion, or None. ``vehicle``: dict of the state.
    ``fastest_leg(a, from_stop, b)``: with hourly layers, a vehicle that cannot reach the pickup
    directly in time even at the fastest layer's times is no candidate (the kernel's pruning)."""
    stops = list(vehicle["stops"])
    if len(stops) == 1 and stops[0][1] == RELOCATE:
        stops = []
    start_t = max(vehicle["pos_time"], now)
    at_stop = vehicle["dwell_node"] == vehicle["pos_node"]
    if (
        fastest_leg is not None
        and start_t + fastest_leg(vehicle["pos_node"], at_stop, req[new_r]["origin"]) > req[new_r]["lp"] + EPS
    ):
        return None
    args = (vehicle["pos_node"], start_t, vehicle["dwell_node"])
    clock = first_clock_of(vehicle, stops)
    old_arr = simulate_route(*args, stops, leg, base, per_pax, clock)
    old_cost = route_cost(now, stops, old_arr, req, theta, alpha, beta)
    old_arrival_of = {(k, r): a for (_, k, r), a in zip(stops, old_arr)}
    o, d = req[new_r]["origin"], req[new_r]["dest"]
    best = None
    n = len(stops)
    for i in range(n + 1):
        for j in range(i, n + 1):
            route = stops[:i] + [(o, PICKUP, new_r)] + stops[i:j] + [(d, DROPOFF, new_r)] + stops[j:]
            arr = simulate_route(*args, route, leg, base, per_pax, clock)
            if not feasible(route, arr, old_arrival_of, vehicle["load"], vehicle["capacity"], req):
                continue
            delta = route_cost(now, route, arr, req, theta, alpha, beta) - old_cost
            if best is None or delta < best[0] - 1e-9:
                best = (delta, i, j)
    return best
