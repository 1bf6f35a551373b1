"""Rebalancing: Algorithm 2 by hand, the rejection baseline, relocation life cycle, invariants."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from helpers import (
    line_network,
    one_node_zones,
    random_network,
    random_requests,
    requests_frame,
    search_of,
    value_table,
)
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from invariants import check_run_invariants

from ridepool_sumo.core.insertion import Candidates, CostWeights, InsertionSearch, commit_insertion
from ridepool_sumo.core.params import ServiceParams
from ridepool_sumo.core.state import PICKUP, RELOCATE, FleetState, RequestBook
from ridepool_sumo.network import TravelTimes
from ridepool_sumo.policies import make_policy
from ridepool_sumo.policies.base import MatchingPolicy
from ridepool_sumo.policies.rebalancing import RejectionRebalancer, ValueRebalancer, make_rebalancer
from ridepool_sumo.sim.controller import Controller
from ridepool_sumo.sim.static_backend import StaticBackend
from ridepool_sumo.sim.sumo.backend import SumoBackend

PARAMS = ServiceParams()


def test_algorithm_2_on_a_hand_made_case():
    """Line 0-1-2-3-4 (100 s per hop), one zone per node.

    V(t) = [0, 4, 1, 3, 0] -> D = [0, .5, .125, .375, 0]. Vehicles v0, v1 idle at node 0, v2 idle at
    node 4, v3 busy at node 2 -> A = [.5, 0, .25, 0, .25]. Δ = A - D = [.5, -.5, .125, -.375, .25]:
    deficit zones 1 (Δ = -.5) then 3 (-.375); surplus 0, 2, 4 with idle v0, v1, v2.
    Zone 1 first: the pseudo-request 0 -> 1 is cheapest for v0 and v1 (tie: lowest index), v0 goes.
    Zone 3: v1 would ride 0 -> 3 (300 s), v2 rides 4 -> 3 (100 s): v2 goes. v1 stays.
    """
    travel = TravelTimes(line_network(100.0, n=5), use_cache=False)
    fleet = FleetState.create(np.array([0, 0, 4, 2]), 6, 0.0)
    fleet.stop_node[3, 0], fleet.stop_kind[3, 0], fleet.stop_req[3, 0], fleet.n_stops[3] = 3, PICKUP, 0, 1
    reb = ValueRebalancer(
        PARAMS, make_policy("myopic", PARAMS), value_table([0, 4, 1, 3, 0]), one_node_zones(5), seed=0
    )
    assert reb.imbalance(0.0, fleet) == pytest.approx([0.5, -0.5, 0.125, -0.375, 0.25])
    orders = reb.plan(0.0, fleet, None, [], search_of(travel))
    assert [(o.vehicle, o.node, o.reason) for o in orders] == [(0, 1, "rl"), (2, 3, "rl")]


def test_algorithm_2_with_nm_rl_matching_uses_the_values():
    """Two idle vehicles equally far from the deficit zone: NM-RL prefers moving the one whose
    current state is worth less (its loss γ^0 V(S) is smaller)."""
    travel = TravelTimes(line_network(100.0, n=3), use_cache=False)
    fleet = FleetState.create(np.array([0, 2]), 6, 0.0)
    table = value_table([1.0, 6.0, 0.2])  # zone 1 is the deficit; node 0 worth 1.0, node 2 worth 0.2
    policy = make_policy("nm-rl", PARAMS, values=table, node_zone=np.arange(3))
    orders = ValueRebalancer(PARAMS, policy, table, one_node_zones(3), seed=0).plan(
        0.0, fleet, None, [], search_of(travel)
    )
    assert [(o.vehicle, o.node) for o in orders] == [(1, 1)]


def book_of(origins, dests, t_submit, time_s) -> RequestBook:
    df = requests_frame(t_submit, origins, dests)
    return RequestBook.from_requests(df, time_s, PARAMS)


def test_a_zero_demand_zone_with_delta_zero_receives_no_vehicle():
    """Line 0-1-2, zone = node; v0 idle at 0, v1..v3 idle at 2: A = [.25, 0, .75]. V = [1, 2, 1]:
    D = [.25, .5, .25], Δ = [0, -.5, .5]. Only zone 1 is a deficit (Δ < 0): one vehicle moves
    (v0 and v1 are both 100 s away; the lowest index wins), and zone 0 (Δ = 0) gets none."""
    travel = TravelTimes(line_network(100.0, n=3), use_cache=False)
    fleet = FleetState.create(np.array([0, 2, 2, 2]), 6, 0.0)
    reb = ValueRebalancer(
        PARAMS, make_policy("myopic", PARAMS), value_table([1.0, 2.0, 1.0]), one_node_zones(3), seed=0
    )
    assert reb.imbalance(0.0, fleet).tolist() == [0.0, -0.5, 0.5]
    assert [(o.vehicle, o.node) for o in reb.plan(0.0, fleet, None, [], search_of(travel))] == [(0, 1)]


@pytest.mark.parametrize("row", [[0.0, 0.0, 0.0], [-1.0, -2.0, 0.0]])
def test_values_without_a_demand_signal_move_nothing(row):
    travel = TravelTimes(line_network(100.0, n=3), use_cache=False)
    fleet = FleetState.create(np.array([0, 0, 0]), 6, 0.0)
    reb = ValueRebalancer(PARAMS, make_policy("myopic", PARAMS), value_table(row), one_node_zones(3), seed=0)
    assert reb.imbalance(0.0, fleet).tolist() == [0.0, 0.0, 0.0]
    assert reb.plan(0.0, fleet, None, [], search_of(travel)) == []


def test_values_summing_to_one_are_a_demand_signal():
    """V = [.25, .75] sums to 1: D = V; two vehicles at node 0: Δ = [.75, -.75]."""
    fleet = FleetState.create(np.array([0, 0]), 6, 0.0)
    reb = ValueRebalancer(PARAMS, make_policy("myopic", PARAMS), value_table([0.25, 0.75]), one_node_zones(2), seed=0)
    assert reb.imbalance(0.0, fleet).tolist() == [0.75, -0.75]


def test_a_step_with_nothing_to_move_draws_no_random_nodes():
    """Zones of five nodes on a line of ten: a balanced step (no deficit zone) must leave the random
    stream alone, so the next step's relocation equals what a fresh rebalancer decides."""
    travel = TravelTimes(line_network(100.0, n=10), use_cache=False)
    zones = SimpleNamespace(
        n_zones=2, node_zone=np.repeat([0, 1], 5).astype(np.int32), zone_nodes=[np.arange(5), np.arange(5, 10)]
    )
    balanced = FleetState.create(np.array([0, 9]), 6, 0.0)  # A = D = [.5, .5]
    skewed = FleetState.create(np.array([0, 1]), 6, 0.0)  # A = [1, 0]: zone 1 is a deficit
    policy = make_policy("myopic", PARAMS)
    reb = ValueRebalancer(PARAMS, policy, value_table([1.0, 1.0]), zones, seed=3)
    assert reb.plan(0.0, balanced, None, [], search_of(travel)) == []
    after = reb.plan(0.0, skewed, None, [], search_of(travel))
    fresh = ValueRebalancer(PARAMS, policy, value_table([1.0, 1.0]), zones, seed=3).plan(
        0.0, skewed, None, [], search_of(travel)
    )
    assert len(after) == 1 and after == fresh


class Declining(MatchingPolicy):
    """A policy that leaves every request pending (the contract's -1)."""

    name = "declining"
    weights = make_policy("myopic", PARAMS).weights

    def choose(self, candidates: Candidates, now: float) -> int:
        return -1


def test_rebalancers_respect_a_policy_that_declines():
    travel = TravelTimes(line_network(100.0, n=3), use_cache=False)
    fleet = FleetState.create(np.array([0, 2]), 6, 0.0)
    book = book_of([1], [2], [0.0], travel.time_s)
    assert (
        ValueRebalancer(PARAMS, Declining(), value_table([0.0, 1.0, 0.0]), one_node_zones(3), seed=0).plan(
            0.0, fleet, book, [], search_of(travel)
        )
        == []
    )
    assert RejectionRebalancer(PARAMS, Declining()).plan(0.0, fleet, book, [0], search_of(travel)) == []


def test_make_rebalancer_by_name():
    policy, table, zones = make_policy("myopic", PARAMS), value_table([1.0, 1.0]), one_node_zones(2)
    assert make_rebalancer("none", PARAMS, policy, seed=0) is None
    assert type(make_rebalancer("rejection", PARAMS, policy, seed=0)) is RejectionRebalancer
    assert type(make_rebalancer("rl", PARAMS, policy, values=table, zones=zones, seed=0)) is ValueRebalancer
    for values, zones_ in ((None, zones), (table, None), (None, None)):
        with pytest.raises(ValueError, match="needs a value table"):
            make_rebalancer("rl", PARAMS, policy, values=values, zones=zones_, seed=0)
    for name in ("alonso-mora", "random", "zonal", "RL", ""):  # sorting before and after the known names
        with pytest.raises(ValueError, match="unknown rebalancing"):
            make_rebalancer(name, PARAMS, policy, values=table, zones=zones, seed=0)


def test_rejection_rebalancing_sends_the_preferred_idle_vehicle():
    travel = TravelTimes(line_network(100.0, n=5), use_cache=False)
    book = book_of([3], [4], [0.0], travel.time_s)
    fleet = FleetState.create(np.array([0, 4]), 6, 0.0)
    reb = RejectionRebalancer(PARAMS, make_policy("myopic", PARAMS))
    orders = reb.plan(0.0, fleet, book, [0], search_of(travel))
    assert [(o.vehicle, o.node, o.reason) for o in orders] == [(1, 3, "rejection")]  # node 4 is 100 s from 3
    # nobody idle: no order
    fleet.n_stops[:] = 1
    assert reb.plan(0.0, fleet, book, [0], search_of(travel)) == []


def test_matched_relocating_vehicle_drops_its_relocation():
    travel = TravelTimes(line_network(100.0, n=5), use_cache=False)
    book = book_of([1], [2], [0.0], travel.time_s)
    fleet = FleetState.create(np.array([0]), 6, 0.0)
    fleet.stop_node[0, 0], fleet.stop_kind[0, 0], fleet.stop_req[0, 0], fleet.n_stops[0] = 4, RELOCATE, -1, 1
    cand = InsertionSearch(travel, PARAMS.dwell_base_s, PARAMS.dwell_per_passenger_s).for_request(
        0.0, 0, fleet, book, CostWeights()
    )
    assert len(cand) == 1 and cand.cost_before[0] == 0.0 and cand.end_node_before[0] == 0  # seen as idle
    commit_insertion(fleet, 0, int(cand.pickup_pos[0]), int(cand.dropoff_pos[0]), 0, 1, 2)
    assert [k for _, k, _ in fleet.stops_of(0)] == [PICKUP, 1]


def run_with(travel, requests, initial, rebalancer, end):
    ctl = Controller(
        StaticBackend(travel, PARAMS),
        rebalancer.policy,
        travel,
        PARAMS,
        np.arange(travel.n_nodes, dtype=np.int32) % 3,
        rebalancer,
    )
    return ctl.run(requests, np.asarray(initial), 0.0, end, progress=False).tables


def test_relocation_in_the_event_stream():
    """Line of 5 nodes, 400 s per hop, one taxi at node 0. Request 0 (t=0 at node 4) is 1600 s away:
    rejected at 600, and the rejection rebalancing sends the taxi towards node 4 (arrival 2200)."""
    travel = TravelTimes(line_network(400.0, n=5), use_cache=False)
    reb = RejectionRebalancer(PARAMS, make_policy("myopic", PARAMS))
    tables = run_with(travel, requests_frame([0.0], [4], [3]), [0], reb, 3000.0)
    assert tables["relocations"][["t_s", "vehicle", "to_node", "reason"]].values.tolist() == [
        [600.0, 0, 4, "rejection"]
    ]
    stops = tables["stops"]
    assert stops["kind"].astype(str).tolist() == ["relocate"] and stops["node"].tolist() == [4]
    assert stops["t_s"].iloc[0] == pytest.approx(2200.0) and stops["load_after"].iloc[0] == 0
    assert tables["legs"][["relocation", "load"]].values.tolist() == [[True, 0]]


def test_a_match_cancels_the_relocation():
    """As above, plus request 1 at t=700 at node 1, which the relocating taxi reaches at 1000."""
    travel = TravelTimes(line_network(400.0, n=5), use_cache=False)
    reb = RejectionRebalancer(PARAMS, make_policy("myopic", PARAMS))
    tables = run_with(travel, requests_frame([0.0, 700.0], [4, 1], [3, 0]), [0], reb, 3000.0)
    stops = tables["stops"]
    assert stops["kind"].astype(str).tolist() == ["pickup", "dropoff"]  # no relocate stop: cancelled
    assert stops["t_s"].tolist() == pytest.approx([1000.0, 1000.0 + 60.0 + 400.0])
    # the relocation drove from node 0 (at 600) to node 1 (at 1000) before the match took over
    legs = tables["legs"].sort_values("t_depart_s")
    assert legs[["t_depart_s", "t_arrive_s", "from_node", "to_node", "load", "relocation"]].values.tolist() == [
        [600.0, 1000.0, 0, 1, 0, True],
        [1060.0, 1460.0, 1, 0, 1, False],
    ]


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    graph_seed=st.integers(0, 10_000),
    fleet=st.integers(1, 5),
    n_requests=st.integers(1, 50),
    kind=st.sampled_from(["rl", "rejection"]),
    data=st.data(),
)
def test_invariants_hold_with_rebalancing(graph_seed, fleet, n_requests, kind, data):
    net = random_network(20, graph_seed, extent_m=4000.0)
    travel = TravelTimes(net, use_cache=False)
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    req = random_requests(rng, 20, n_requests, 1800)
    policy = make_policy("myopic", PARAMS)
    zones = SimpleNamespace(
        n_zones=3, node_zone=np.arange(20, dtype=np.int32) % 3, zone_nodes=[np.arange(z, 20, 3) for z in range(3)]
    )
    reb = (
        ValueRebalancer(PARAMS, policy, value_table([1.0, 2.0, 3.0]), zones, seed=1)
        if kind == "rl"
        else RejectionRebalancer(PARAMS, policy)
    )
    tables = run_with(travel, req, rng.integers(0, 20, fleet), reb, 1800.0)
    check_run_invariants(tables, PARAMS.capacity)
    # every relocate stop was ordered, at most once per order
    ordered = tables["relocations"].groupby("vehicle").size()
    done = tables["stops"][tables["stops"]["kind"] == "relocate"].groupby("vehicle").size()
    assert (done <= ordered.reindex(done.index).fillna(0)).all()


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(graph_seed=st.integers(0, 10_000), policy=st.sampled_from(["myopic", "nm-rl"]), seed=st.integers(0, 2**32 - 1))
def test_compiled_value_rebalancing_relocates_as_the_loop_in_python(graph_seed, policy, seed):
    """Algorithm 2's rounds run compiled for a policy with a choice rule: every table of a run
    with rebalancing every step (relocations, their stops, the matching after them) equals that of
    the same run choosing each relocation in Python with ``choose``."""
    travel = TravelTimes(random_network(20, graph_seed, extent_m=4000.0), use_cache=False)
    rng = np.random.default_rng(seed)
    n = 40
    req = random_requests(rng, 20, n, 1800)
    initial = rng.integers(0, 20, 6)
    zones = SimpleNamespace(
        n_zones=3, node_zone=np.arange(20, dtype=np.int32) % 3, zone_nodes=[np.arange(z, 20, 3) for z in range(3)]
    )
    values = value_table([1.0, 2.0, 6.0])
    options = {"values": values, "node_zone": zones.node_zone, "lam": 0.005} if policy == "nm-rl" else {}
    runs = []
    for compiled in (True, False):
        matching = make_policy(policy, PARAMS, **options)
        if not compiled:
            matching.choice_rule = lambda: None
        runs.append(run_with(travel, req, initial, ValueRebalancer(PARAMS, matching, values, zones, seed=1), 1800.0))
    assert len(runs[0]["relocations"]) > 0
    for name, table in runs[0].items():
        assert table.equals(runs[1][name]), name


def test_sumo_relocation_drives_the_taxi_to_the_target(grid, tmp_path):
    """A request with a 30 s max wait far from the only taxi is rejected; the rejection
    rebalancing relocates the taxi there through SUMO, and it arrives empty."""
    net = grid.network
    travel = TravelTimes(net, use_cache=False)
    params = ServiceParams(max_wait_s=30.0)
    policy = make_policy("myopic", params)
    far = int(np.argmax(travel.time_s[0]))
    backend = SumoBackend(grid, travel, params, tmp_path, plan_times="static")
    ctl = Controller(
        backend, policy, travel, params, np.zeros(net.n_nodes, np.int32), RejectionRebalancer(params, policy)
    )
    tables = ctl.run(requests_frame([0.0], [far], [0]), np.array([0]), 0.0, 300.0, progress=False).tables
    assert tables["requests"]["status"].astype(str).tolist() == ["rejected"]
    assert tables["relocations"]["to_node"].tolist() == [far]
    stops = tables["stops"]
    assert stops["kind"].astype(str).tolist() == ["relocate"] and stops["node"].tolist() == [far]
    assert stops["load_after"].tolist() == [0] and tables["legs"]["relocation"].tolist() == [True]
    # it drove there: at least the shortest time after the order
    assert stops["t_s"].iloc[0] - tables["relocations"]["t_s"].iloc[0] >= travel.time_s[0, far] - 1.0
