"""The compiled insertion kernel against the brute-force reference and hand-computed cases."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
from helpers import random_travel_times
from reference_insertion import (
    best_insertion,
    first_clock_of,
    hourly_node_stops,
    link_stops,
    node_stops,
    route_cost,
    simulate_route,
)

from ridepool_sumo.core.insertion import CostWeights, InsertionSearch, commit_insertion
from ridepool_sumo.core.params import ServiceParams
from ridepool_sumo.core.state import DROPOFF, PICKUP, RELOCATE, FleetState, RequestBook
from ridepool_sumo.core.stops import StopModel

BASE, PAX = 50.0, 10.0


def one_layer(tt: np.ndarray) -> SimpleNamespace:
    """A bare time matrix with the interface of TravelTimes the kernel reads."""
    return SimpleNamespace(time_s=tt, time_layers=tt[None], layer_start_s=0.0, layer_len_s=np.inf)


def make_book(origins, dests, submits, tt, params=ServiceParams(), pickups=None, stop_model=None) -> RequestBook:
    n = len(origins)
    df = pd.DataFrame(
        {
            "request_id": np.arange(n),
            "t_submit_s": submits,
            "origin_node": origins,
            "dest_node": dests,
            "origin_zone": np.zeros(n),
            "dest_zone": np.zeros(n),
        }
    )
    book = RequestBook.from_requests(df, tt, params)
    if stop_model is not None:  # the direct ride stop to stop, as the controller sets it at submission
        rows = np.arange(n)
        book.set_deadlines(
            rows, stop_model.leg_times(one_layer(tt), book.t_submit, book.origin, True, book.dest), params
        )
    if pickups is not None:
        book.t_pickup[:] = pickups
    return book


def random_case(rng: np.random.Generator, tt: np.ndarray, stop_model=None):
    """One vehicle with a random consistent plan, and one new request (the last row of the book)."""
    n_nodes = tt.shape[0]
    now = 10_000.0
    cap = int(rng.integers(1, 7))
    n_onboard = int(rng.integers(0, cap + 1))
    n_assigned = int(rng.integers(0, 4))
    n_req = n_onboard + n_assigned + 1
    origins = rng.integers(0, n_nodes, n_req)
    dests = rng.integers(0, n_nodes, n_req)
    submits = now - rng.uniform(0, 500, n_req)
    submits[-1] = now - rng.uniform(0, 60)
    pickups = np.full(n_req, np.nan)
    pickups[:n_onboard] = submits[:n_onboard] + rng.uniform(0, 300, n_onboard)
    params = ServiceParams(max_wait_s=float(rng.choice([300, 600, 900])))
    book = make_book(origins, dests, submits, tt, params, pickups, stop_model)
    # random plan: drop-offs of onboard passengers, pickup-before-drop-off of the assigned ones
    events = [(int(dests[r]), DROPOFF, r) for r in range(n_onboard)]
    order = list(rng.permutation(len(events)))
    plan = [events[k] for k in order]
    for r in range(n_onboard, n_onboard + n_assigned):
        i = int(rng.integers(0, len(plan) + 1))
        plan.insert(i, (int(origins[r]), PICKUP, r))
        j = int(rng.integers(i + 1, len(plan) + 1))
        plan.insert(j, (int(dests[r]), DROPOFF, r))
    # keep the plan within capacity: drop assigned pairs that overflow
    load = n_onboard
    ok_plan = []
    dropped = set()
    for s in plan:
        if s[1] == PICKUP and load + 1 > cap:
            dropped.add(s[2])
            continue
        if s[2] in dropped:
            continue
        load += 1 if s[1] == PICKUP else -1
        ok_plan.append(s)
    if rng.random() < 0.1:
        ok_plan = [(int(rng.integers(0, n_nodes)), RELOCATE, -1)]
        n_onboard = 0
    # the stop matrix exactly as wide as the plan: the kernel's buffers must hold a full matrix
    fleet = FleetState.create(
        np.array([int(rng.integers(0, n_nodes))]), cap, now + rng.uniform(-50, 40), max_stops=max(len(ok_plan), 1)
    )
    fleet.capacity[0] = cap
    fleet.load[0] = n_onboard
    fleet.dwell_node[0] = fleet.pos_node[0] if rng.random() < 0.3 else -1
    for k, (node, kind, r) in enumerate(ok_plan):
        fleet.stop_node[0, k], fleet.stop_kind[0, k], fleet.stop_req[0, k] = node, kind, r
    fleet.n_stops[0] = len(ok_plan)
    return now, fleet, book, n_req - 1


def as_reference_vehicle(fleet: FleetState, v: int) -> dict:
    return {
        "pos_node": int(fleet.pos_node[v]),
        "pos_time": float(fleet.pos_time[v]),
        "dwell_node": int(fleet.dwell_node[v]),
        "load": int(fleet.load[v]),
        "capacity": int(fleet.capacity[v]),
        "stops": fleet.stops_of(v),
        "drive_clock": float(fleet.drive_clock_s[v]),
    }


def as_reference_requests(book: RequestBook) -> dict:
    return {
        r: {
            "origin": int(book.origin[r]),
            "dest": int(book.dest[r]),
            "submit": float(book.t_submit[r]),
            "lp": float(book.latest_pickup[r]),
            "ld": float(book.latest_dropoff[r]),
            "pickup": float(book.t_pickup[r]),
        }
        for r in range(len(book))
    }


def stop_models(travel, kind: str):
    """(kernel StopModel, reference leg function) for stops at the nodes or on stop links."""
    tt = travel.time_s
    if kind == "nodes":
        return StopModel.at_nodes(tt.shape[0]), node_stops(tt)
    model = StopModel.on_stop_links(travel.network, travel.edge_times_s, leg_overhead_s=12.0)
    times = travel.edge_times_s[model.stop_edge]
    frac = model.stop_pos_m / travel.network.length_m[model.stop_edge]
    return model, link_stops(tt, travel.network.edge_to[model.stop_edge], times, frac, 12.0)


def agree_with_brute_force(search, leg, tt, rng, n_cases, stop_model=None, clocks=False, fastest_leg=None) -> int:
    """The kernel's best insertion against the reference's on ``n_cases`` random cases; with
    ``clocks``, half the vehicles are on the way since a random earlier time. Feasible cases seen."""
    n_feasible = 0
    for _case in range(n_cases):
        now, fleet, book, r = random_case(rng, tt, stop_model)
        if clocks and fleet.n_stops[0] and rng.random() < 0.5:
            fleet.drive_clock_s[0] = now - rng.uniform(0.0, 600.0)
        beta = float(rng.choice([0.0, 0.005]))
        weights = CostWeights(beta=beta)
        cand = search.for_request(now, r, fleet, book, weights)
        veh = as_reference_vehicle(fleet, 0)
        ref = best_insertion(now, veh, r, as_reference_requests(book), leg, 0.5, 1.4, beta, BASE, PAX, fastest_leg)
        if ref is None:
            assert len(cand) == 0
            continue
        n_feasible += 1
        assert len(cand) == 1
        assert cand.cost_increase[0] == pytest.approx(ref[0], abs=1e-3)
        # the kernel's chosen positions must cost what the reference says the optimum costs
        stops = veh["stops"] if not (len(veh["stops"]) == 1 and veh["stops"][0][1] == RELOCATE) else []
        i, j = int(cand.pickup_pos[0]), int(cand.dropoff_pos[0])
        route = (
            stops[:i] + [(int(book.origin[r]), PICKUP, r)] + stops[i:j] + [(int(book.dest[r]), DROPOFF, r)] + stops[j:]
        )
        arr = simulate_route(
            veh["pos_node"],
            max(veh["pos_time"], now),
            veh["dwell_node"],
            route,
            leg,
            BASE,
            PAX,
            first_clock_of(veh, stops),
        )
        assert cand.end_time_after[0] == pytest.approx(arr[-1], abs=1e-3)
        assert cand.end_node_after[0] == route[-1][0]
        assert cand.cost_after[0] == pytest.approx(
            route_cost(now, route, arr, as_reference_requests(book), 0.5, 1.4, beta), abs=1e-3
        )
    return n_feasible


@pytest.mark.parametrize("stops", ["nodes", "links"])
@pytest.mark.parametrize("graph_seed", [1, 2, 3])
def test_kernel_agrees_with_brute_force(graph_seed, stops):
    travel = random_travel_times(25, graph_seed, extent_m=1500.0)
    tt = travel.time_s
    model, leg = stop_models(travel, stops)
    search = InsertionSearch(one_layer(tt), BASE, PAX, model)
    n_feasible = agree_with_brute_force(search, leg, tt, np.random.default_rng(100 + graph_seed), 1500, model)
    assert n_feasible > 350  # the generator produces enough feasible cases to mean something


@pytest.mark.parametrize("graph_seed", [1, 2])
def test_kernel_agrees_with_brute_force_on_hourly_layers(graph_seed):
    """Three layers of link times (x1, x1.6, x0.7), 300 s each, starting 400 s before now: every
    leg takes the times of the layer it departs in, a vehicle on the way those of the layer it set
    off in, times before the first layer the first's and after the last the last's; a vehicle is
    pruned when its direct drive to the pickup is too late even at the fastest layer (x0.7): a later
    insertion position may arrive earlier than an earlier one (a faster later layer), so none is cut
    short otherwise."""
    travel = random_travel_times(25, graph_seed, extent_m=1500.0)
    tt = travel.time_s
    layers = (tt[None] * np.array([1.0, 1.6, 0.7])[:, None, None]).astype(np.float32)
    now = 10_000.0  # random_case's
    hourly = SimpleNamespace(time_s=tt, time_layers=layers, layer_start_s=now - 400.0, layer_len_s=300.0)
    search = InsertionSearch(hourly, BASE, PAX, StopModel.at_nodes(tt.shape[0]))
    leg = hourly_node_stops(layers, now - 400.0, 300.0)
    fastest = hourly_node_stops(layers[2:], 0.0, 1.0)
    n_feasible = agree_with_brute_force(
        search,
        leg,
        tt,
        np.random.default_rng(200 + graph_seed),
        1500,
        clocks=True,
        fastest_leg=lambda a, s, b: fastest(a, s, b, 0.0),
    )
    assert n_feasible > 350


def line_graph_tt():
    """Nodes 0-1-2-3 on a line, 100 s between neighbours, both directions."""
    pos = np.arange(4) * 100.0
    return np.abs(pos[:, None] - pos[None, :]).astype(np.float32)


def test_hand_computed_three_stop_route():
    """Line 0-1-2-3, 100 s per hop; dwell 50 s + 10 s per passenger, 10 s only at the same node.

    Vehicle at node 0 at t=0, capacity 2, r0 on board (submitted and picked up at 0, to node 3);
    plan P1@1, D1@2, D0@3 with r1 submitted at 0. Old arrivals 100, 260, 420:
    c = 0.5*420 + 0.5*((420 + 160) + 1.4*100) = 570.
    New r2: 2 -> 3, submitted at 0. Insertions by hand:
    - P2 first (i=0): r1's pickup slides past its latest pickup (600 s) unless D2 also precedes P1,
      and then P1 is reached at 620 > 600: infeasible.
    - i=1: three aboard > capacity 2: infeasible.
    - i=2 (after D1, same node 2): P2 at 320 (D1 dwell 60), D2@3 at 430 then D0 at 490 (j=2), or
      D0 at 430 then D2 at 490 (j=3): IVT 490+160+110 = 760 = 430+160+170, wait 100+320,
      c = 0.5*490 + 0.5*(760 + 1.4*420) = 919 for both; the first (j=2) is kept.
    - i=3 (after D0): P2 at 590, D2 at 750: c = 0.5*750 + 0.5*(750 + 1.4*690) = 1233.
    """
    tt = line_graph_tt()
    book = make_book([0, 1, 2], [3, 2, 3], [0.0, 0.0, 0.0], tt, pickups=[0.0, np.nan, np.nan])
    fleet = FleetState.create(np.array([0]), 2, 0.0)
    fleet.load[0] = 1
    plan = [(1, PICKUP, 1), (2, DROPOFF, 1), (3, DROPOFF, 0)]
    for k, (node, kind, r) in enumerate(plan):
        fleet.stop_node[0, k], fleet.stop_kind[0, k], fleet.stop_req[0, k] = node, kind, r
    fleet.n_stops[0] = 3
    cand = InsertionSearch(one_layer(tt), BASE, PAX).for_request(0.0, 2, fleet, book, CostWeights())
    assert len(cand) == 1
    assert cand.cost_before[0] == pytest.approx(570.0)
    assert cand.cost_after[0] == pytest.approx(919.0)
    assert (int(cand.pickup_pos[0]), int(cand.dropoff_pos[0])) == (2, 2)
    assert cand.end_time_before[0] == pytest.approx(420.0) and cand.end_node_before[0] == 3
    assert cand.end_time_after[0] == pytest.approx(490.0) and cand.end_node_after[0] == 3
    # the NM-beta term adds (1-θ)·β·T²: 0.5*0.005*(490² - 420²) more than the myopic increase
    nm = InsertionSearch(one_layer(tt), BASE, PAX).for_request(0.0, 2, fleet, book, CostWeights(beta=0.005))
    assert nm.cost_increase[0] == pytest.approx(349.0 + 0.5 * 0.005 * (490**2 - 420**2))


def test_infeasible_when_origin_unreachable_in_time():
    tt = line_graph_tt() * 5  # 500 s between neighbours
    book = make_book([3], [0], [0.0], tt)
    fleet = FleetState.create(np.array([0]), 6, 0.0)  # 1500 s away, max wait 600 s
    assert len(InsertionSearch(one_layer(tt), BASE, PAX).for_request(0.0, 0, fleet, book, CostWeights())) == 0


def test_capacity_blocks_insertion():
    tt = line_graph_tt()
    book = make_book([0, 3], [3, 0], [0.0, 0.0], tt, pickups=[0.0, np.nan])
    fleet = FleetState.create(np.array([0]), 1, 0.0)
    fleet.load[0] = 1
    fleet.stop_node[0, 0], fleet.stop_kind[0, 0], fleet.stop_req[0, 0] = 3, DROPOFF, 0
    fleet.n_stops[0] = 1
    cand = InsertionSearch(one_layer(tt), BASE, PAX).for_request(0.0, 1, fleet, book, CostWeights())
    # with one seat taken until node 3, the only feasible pickup of r1 (at node 3) is after D0
    assert len(cand) == 1 and int(cand.pickup_pos[0]) == 1


def test_one_search_serves_fleets_of_any_size():
    """A search keeps its output buffers between calls: a larger fleet later must get larger ones
    (the same candidates as a fresh search), not a write past their end."""
    tt = line_graph_tt()
    book = make_book([0], [3], [0.0], tt)
    search = InsertionSearch(one_layer(tt), BASE, PAX)
    search.for_request(0.0, 0, FleetState.create(np.array([0]), 6, 0.0), book, CostWeights())
    fleet = FleetState.create(np.array([0, 1, 2, 3, 0]), 6, 0.0)
    got = search.for_request(0.0, 0, fleet, book, CostWeights())
    fresh = InsertionSearch(one_layer(tt), BASE, PAX).for_request(0.0, 0, fleet, book, CostWeights())
    assert (
        len(got) == 5
        and got.vehicle.tolist() == fresh.vehicle.tolist()
        and np.allclose(got.cost_increase, fresh.cost_increase)
    )


def test_commit_insertion_orders_stops():
    fleet = FleetState.create(np.array([0]), 6, 0.0, max_stops=2)
    fleet.stop_node[0, :2] = [5, 6]
    fleet.stop_kind[0, :2] = [PICKUP, DROPOFF]
    fleet.stop_req[0, :2] = [0, 0]
    fleet.n_stops[0] = 2
    commit_insertion(fleet, 0, 1, 2, 1, origin=7, dest=8)
    assert fleet.stops_of(0) == [(5, PICKUP, 0), (7, PICKUP, 1), (6, DROPOFF, 0), (8, DROPOFF, 1)]
    assert fleet.max_stops >= 4


def test_a_matched_vehicle_drops_its_relocation():
    """A vehicle driving to a relocation target (its only stop) is matched: the relocation goes and
    the plan is the new request's pickup and drop-off alone (as the kernel costed it)."""
    fleet = FleetState.create(np.array([0]), 6, 0.0, max_stops=2)
    fleet.stop_node[0, 0], fleet.stop_kind[0, 0], fleet.stop_req[0, 0], fleet.n_stops[0] = 9, RELOCATE, -1, 1
    commit_insertion(fleet, 0, 0, 0, 3, origin=7, dest=8)
    assert fleet.stops_of(0) == [(7, PICKUP, 3), (8, DROPOFF, 3)]


@pytest.mark.parametrize("stops", ["nodes", "links"])
def test_empty_route_closed_form_agrees_with_the_kernel(stops):
    """Rebalancing's vectorized pseudo-request costs are the kernel's, for vehicles without stops."""
    travel = random_travel_times(30, 9)
    tt = travel.time_s
    model, _ = stop_models(travel, stops)
    search = InsertionSearch(travel, BASE, PAX, model)
    rng = np.random.default_rng(4)
    fleet = FleetState.create(rng.integers(0, 30, 12), 6, 1000.0)
    fleet.pos_time[:] = 1000.0 + rng.uniform(-100, 100, 12)
    fleet.dwell_node[::3] = fleet.pos_node[::3]  # some vehicles stand where they served a stop
    now = 1000.0
    for beta in (0.0, 0.005):
        weights = CostWeights(beta=beta)
        for origin, dest in rng.integers(0, 30, (20, 2)):
            book = make_book(
                [origin],
                [dest],
                [now],
                tt,
                ServiceParams(max_wait_s=1e6, detour_cap_s=1e6, detour_base_s=1e6),
                stop_model=model,
            )
            kernel = search.for_request(now, 0, fleet, book, weights)
            closed = search.empty_routes(np.arange(12), np.full(12, origin), int(dest), now, now, fleet, weights)
            assert len(kernel) == 12
            for name in ("cost_after", "end_time_after", "end_node_after", "end_node_before", "end_time_before"):
                assert np.allclose(getattr(kernel, name), getattr(closed, name), atol=1e-6), name


def test_a_requests_direct_time_is_stop_to_stop():
    """A request's direct time (its deadlines' base) leaves the origin's stop along its stop link
    and ends at the destination's stop: the reference's leg from a stop, for every pair."""
    travel = random_travel_times(25, 5, extent_m=1500.0)
    model, leg = stop_models(travel, "links")
    search = InsertionSearch(one_layer(travel.time_s), BASE, PAX, model)
    o, d = np.meshgrid(np.arange(25), np.arange(25))
    o, d = o.ravel(), d.ravel()
    expected = [leg(int(a), True, int(b), 0.0) for a, b in zip(o, d)]
    assert search.direct_times(0.0, o, d) == pytest.approx(expected, abs=1e-3)
    assert not np.allclose(expected, [leg(int(a), False, int(b), 0.0) for a, b in zip(o, d)])  # from the node differs


def test_a_margin_plans_against_promises_tightened_by_the_time_left_but_rejects_by_the_promise():
    """A vehicle 570 s from a request with 600 s to its latest pickup: feasible without margin and
    with 5 % (600 / 1.05 = 571 s), not with 10 % (545 s). In the compiled step loop that request
    stays pending, not rejected, while its true latest pickup is more than a step away; the
    insertion found without margin has the same cost (the margin is for feasibility only)."""
    from ridepool_sumo.core.choice_rules import least_cost_increase
    from ridepool_sumo.core.match_step import REJECTED_NOW, STILL_PENDING, TAKEN

    tt = line_graph_tt() * 1.9  # node 0 to node 3: 570 s
    book = make_book([3], [0], [0.0], tt)

    def search(margin: float, now: float = 0.0):
        fleet = FleetState.create(np.array([0]), 6, now)
        s = InsertionSearch(one_layer(tt), BASE, PAX, margin=margin)
        return s, fleet, s.for_request(now, 0, fleet, book, CostWeights())

    free, tight = search(0.0)[2], search(0.05)[2]
    assert len(free) == 1 and len(tight) == 1
    assert tight.cost_after[0] == free.cost_after[0]
    assert len(search(0.1)[2]) == 0
    for now, outcome in ((0.0, STILL_PENDING), (580.0, REJECTED_NOW)):
        s, fleet, _ = search(0.1, now)
        s.open_step(now)
        m = s.match_step(now, 30.0, np.array([0]), fleet, book, CostWeights(), least_cost_increase())
        assert int(m.outcome[0]) == outcome != TAKEN
