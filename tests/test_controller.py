"""The dispatch loop on the static simulator: invariants on random cases and hand-made scenarios."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from helpers import line_network, random_network, random_requests, requests_frame
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from invariants import check_run_invariants

from ridepool_sumo.core.insertion import Candidates, InsertionSearch
from ridepool_sumo.core.params import ServiceParams
from ridepool_sumo.core.state import RELOCATE, FleetState
from ridepool_sumo.data.roads import HOURLY_COLUMN_OFFSET
from ridepool_sumo.learning.td import ValueTable
from ridepool_sumo.metrics import plan_end_errors
from ridepool_sumo.network import TravelTimes
from ridepool_sumo.network.hourly import HourlyTravelTimes
from ridepool_sumo.policies import make_policy
from ridepool_sumo.policies.rebalancing import RejectionRebalancer
from ridepool_sumo.sim.controller import Controller
from ridepool_sumo.sim.static_backend import StaticBackend


def run_static(travel, requests, initial, start, end, params=ServiceParams(), policy="myopic", hourly=False):
    backend = StaticBackend(HourlyTravelTimes(travel.network, start, use_cache=False) if hourly else travel, params)
    node_zone = np.zeros(travel.n_nodes, dtype=np.int32)
    ctl = Controller(backend, make_policy(policy, params), backend.travel_times, params, node_zone)
    return ctl.run(requests, np.asarray(initial, np.int32), start, end, progress=False).tables


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    graph_seed=st.integers(0, 10_000),
    n_nodes=st.integers(4, 30),
    fleet=st.integers(1, 6),
    capacity=st.integers(1, 6),
    n_requests=st.integers(1, 60),
    policy=st.sampled_from(["myopic", "nm-beta"]),
    data=st.data(),
)
def test_invariants_on_random_cases(graph_seed, n_nodes, fleet, capacity, n_requests, policy, data):
    travel = TravelTimes(random_network(n_nodes, graph_seed, extent_m=2000.0), use_cache=False)
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    t_submit = np.sort(rng.uniform(0, 1800, n_requests))
    origins = rng.integers(0, n_nodes, n_requests)
    dests = (origins + rng.integers(1, n_nodes, n_requests)) % n_nodes
    params = ServiceParams(capacity=capacity)
    tables = run_static(
        travel, requests_frame(t_submit, origins, dests), rng.integers(0, n_nodes, fleet), 0.0, 1800.0, params, policy
    )
    check_run_invariants(tables, capacity)
    # the static simulator keeps every plan: a plan with no later insertion ends exactly when planned
    assert np.allclose(plan_end_errors(tables), 0.0, atol=1e-6)
    # static legs: a drive between two stops takes at least its shortest time
    legs = tables["legs"]
    shortest = travel.time_s[legs["from_node"], legs["to_node"]]
    assert (legs["t_arrive_s"] - legs["t_depart_s"] >= shortest - 1e-3).all()


class FreshlyCheckedSearch(InsertionSearch):
    """Each search compared with the same search by a fresh instance (no old route kept)."""

    searches = 0

    def search(self, now, *args):
        kept = super().search(now, *args)
        fresh = InsertionSearch(self.travel_times, self.dwell_base_s, self.dwell_per_passenger_s, self.stop_model)
        again = fresh.search(now, *args)
        for f in dataclasses.fields(Candidates):
            assert np.array_equal(getattr(kept, f.name), getattr(again, f.name)), (now, f.name)
        FreshlyCheckedSearch.searches += 1
        return kept


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(graph_seed=st.integers(0, 10_000), hourly=st.booleans(), seed=st.integers(0, 2**32 - 1))
def test_old_routes_kept_within_a_step_give_the_searches_of_fresh_ones(graph_seed, hourly, seed):
    """Dense demand (many requests a step, several to one vehicle): the controller's search keeps
    each vehicle's old route within a step and forgets a vehicle it inserted into; every search
    equals the exhaustive one from scratch."""
    travel = TravelTimes(random_network(20, graph_seed, extent_m=2000.0), use_cache=False)
    rng = np.random.default_rng(seed)
    n = 120
    requests = random_requests(rng, 20, n, 900)
    params = ServiceParams(capacity=4)
    backend = StaticBackend(HourlyTravelTimes(travel.network, 0.0, use_cache=False) if hourly else travel, params)
    ctl = Controller(backend, make_policy("myopic", params), backend.travel_times, params, np.zeros(20, np.int32))
    ctl.policy.choice_rule = lambda: None  # the loop in Python, where each search can be checked
    s = ctl.search
    ctl.search = FreshlyCheckedSearch(s.travel_times, s.dwell_base_s, s.dwell_per_passenger_s, s.stop_model)
    before = FreshlyCheckedSearch.searches
    ctl.run(requests, rng.integers(0, 20, 4).astype(np.int32), 0.0, 900.0, progress=False)
    assert FreshlyCheckedSearch.searches - before >= n


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    graph_seed=st.integers(0, 10_000),
    policy=st.sampled_from(["myopic", "nm-beta", "nm-rl"]),
    hourly=st.booleans(),
    seed=st.integers(0, 2**32 - 1),
)
def test_the_compiled_matching_loop_decides_as_the_loop_in_python(graph_seed, policy, hourly, seed):
    """Policies with a choice rule match a step's requests in one compiled loop: every table of the
    run (NM-RL's decision records too) equals the one of the same run through the Python loop
    (search, ``choose``, commit, book), rejections and the widening of full stop lists (two stops
    wide at the start) included. NM-RL on a random value table over three zones, ties included."""
    travel = TravelTimes(random_network(15, graph_seed, extent_m=2500.0), use_cache=False)
    rng = np.random.default_rng(seed)
    n = 90
    requests = random_requests(rng, 15, n, 900)
    initial = rng.integers(0, 15, 3).astype(np.int32)
    params = ServiceParams(capacity=int(rng.integers(2, 7)))
    node_zone = np.arange(15) % 3
    values = ValueTable.zeros(3)
    values.value[:] = rng.choice([0.0, 50.0, 120.0], values.value.shape)  # equal scores happen
    options = {"values": values, "node_zone": node_zone, "lam": 0.005} if policy == "nm-rl" else {}
    create = FleetState.create.__func__
    tables = []
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(FleetState, "create", classmethod(lambda cls, *a: create(cls, *a, max_stops=2)))
        for compiled in (True, False):
            backend = StaticBackend(
                HourlyTravelTimes(travel.network, 0.0, use_cache=False) if hourly else travel, params
            )
            matching = make_policy(policy, params, **options)
            assert matching.choice_rule() is not None
            if not compiled:
                matching.choice_rule = lambda: None
            ctl = Controller(backend, matching, backend.travel_times, params, node_zone.astype(np.int32))
            tables.append(ctl.run(requests, initial, 0.0, 900.0, progress=False).tables)
    assert tables[0].keys() == tables[1].keys()
    for name, table in tables[0].items():
        assert table.equals(tables[1][name]), name
    assert (tables[0]["requests"]["status"] == "rejected").any() or len(tables[0]["assignments"]) == n
    assert policy != "nm-rl" or "candidates_future_gain_sum" in tables[0]["assignments"]


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    graph_seed=st.integers(0, 10_000),
    policy=st.sampled_from(["myopic", "nm-beta"]),
    capacity=st.integers(1, 4),
    seed=st.integers(0, 2**32 - 1),
)
def test_a_request_offered_again_is_searched_among_changed_plans_only(graph_seed, policy, capacity, seed):
    """On the static simulator with one layer of times a request no vehicle could take is offered
    again to the vehicles whose plans changed since (insertions, relocations towards rejected
    requests): every table equals that of the exhaustive
    search of every vehicle at every offer (compiled loop: myopic; Python loop: NM-beta), with
    offers again. Not so with hourly layers (a later hour may be faster)."""
    travel = TravelTimes(random_network(15, graph_seed, extent_m=4000.0), use_cache=False)
    rng = np.random.default_rng(seed)
    n = 80
    requests = random_requests(rng, 15, n, 900)
    params = ServiceParams(capacity=capacity, max_wait_s=300.0)
    node_zone = np.zeros(15, dtype=np.int32)
    initial = rng.integers(0, 15, 2).astype(np.int32)
    runs, offers = [], []
    for changed_only in (True, False):
        backend = StaticBackend(travel, params)
        matching = make_policy(policy, params)
        ctl = Controller(backend, matching, travel, params, node_zone, RejectionRebalancer(params, matching), 60.0)
        assert ctl.search.changed_only_on_retry and backend.keeps_plans_on_fixed_times
        ctl.search.changed_only_on_retry = changed_only
        if policy == "nm-beta":  # through the loop in Python
            ctl.policy.choice_rule = lambda: None
        runs.append(ctl.run(requests, initial, 0.0, 900.0, progress=False).tables)
        offers.append(int(ctl.search._log.clock[0]))
    for name, table in runs[0].items():
        assert table.equals(runs[1][name]), name
    assert offers[0] == offers[1] and offers[0] >= n
    hourly = StaticBackend(HourlyTravelTimes(travel.network, 0.0, use_cache=False), params)
    assert not Controller(
        hourly, make_policy(policy, params), hourly.travel_times, params, node_zone
    ).search.changed_only_on_retry


def test_single_trip_exact_times():
    travel = TravelTimes(line_network(100.0), use_cache=False)
    tables = run_static(travel, requests_frame([10.0], [2], [0]), [0], 0.0, 120.0)
    r = tables["requests"].iloc[0]
    # matched at the first step after submission (t=30); idle vehicle leaves then: 2 hops to the origin
    assert r["t_assign_s"] == 30.0
    assert r["t_pickup_s"] == pytest.approx(230.0)
    # dwell at pickup 50 + 10 s, then 2 hops back
    assert r["t_dropoff_s"] == pytest.approx(230.0 + 60.0 + 200.0)
    legs = tables["legs"]
    assert legs["dist_m"].tolist() == [1000.0, 1000.0]
    assert legs["load"].tolist() == [0, 1]


def test_unreachable_request_is_rejected_after_its_last_chance():
    travel = TravelTimes(line_network(400.0), use_cache=False)  # origin 1200 s away > 600 s max wait
    tables = run_static(travel, requests_frame([0.0], [3], [0]), [0], 0.0, 900.0)
    r = tables["requests"].iloc[0]
    assert r["status"] == "rejected"
    # retried every 30 s up to the last step that could still make the latest pickup (600 s):
    # at 570 the next try (600) can, at 600 the next (630) cannot
    assert r["t_reject_s"] == 600.0


def test_pending_request_served_when_link_times_drop_on_the_hour():
    """At 07:59 the origin is 1200 s away (infeasible); from 08:00 link times fall to 100 s."""
    net = line_network(400.0, hourly_hop_s={h: (100.0 if h == 8 else 400.0) for h in range(24)})
    travel = TravelTimes(net, use_cache=False)
    travel.refresh(net.hourly_time_s(7))
    t0 = 7 * 3600 + 58 * 60 + 30
    tables = run_static(travel, requests_frame([t0 + 30], [3], [0]), [0], t0, t0 + 900, hourly=True)
    r = tables["requests"].iloc[0]
    assert r["status"] == "served"
    assert r["t_assign_s"] == 8 * 3600  # pending at 07:59:00 and 07:59:30, matched at 08:00:00
    assert r["t_pickup_s"] == pytest.approx(8 * 3600 + 300.0)


def test_hourly_link_times_keep_every_promise_across_the_hours():
    """Link times jump on every hour (x0.5 .. x2): legs are planned and driven with the hour they
    depart in, so no pickup or drop-off comes after its deadline, also for plans that cross hours
    (before: 499 waits over 600 s and 2,178 late drop-offs in a day of Manhattan)."""
    base = random_network(30, seed=21, extent_m=2500.0)
    factor = np.array([0.5, 2.0, 1.0, 1.7, 0.6, 1.3] * 4)
    net = dataclasses.replace(
        base, hourly_by_column_s=base.time_s[:, None] * np.roll(factor, -HOURLY_COLUMN_OFFSET)[None, :]
    )
    travel = TravelTimes(net, use_cache=False)
    rng = np.random.default_rng(8)
    n = 120
    o = rng.integers(0, 30, n)
    d = (o + rng.integers(1, 30, n)) % 30
    t0 = 7 * 3600 + 40 * 60
    requests = requests_frame(np.sort(rng.uniform(t0, t0 + 2 * 3600, n)), o, d)
    tables = run_static(travel, requests, rng.integers(0, 30, 8), t0, t0 + 2 * 3600, hourly=True)
    check_run_invariants(tables, ServiceParams().capacity)  # includes: pickups and drop-offs within their deadlines
    assert len(plan_end_errors(tables)) >= 20 and np.allclose(plan_end_errors(tables), 0.0, atol=1e-6)
    served = tables["requests"][tables["requests"]["status"] == "served"]
    assert len(served) >= 60
    crossing = tables["legs"][(tables["legs"]["t_depart_s"] // 3600) != (tables["legs"]["t_arrive_s"] // 3600)]
    assert len(crossing) >= 5  # legs that cross an hour were driven, and still on time


def test_a_stop_predicate_ends_the_window_at_the_step_it_answers_true():
    """Asked at every step once the backend is there; true at 120 s ends the run there (before the
    pickup at 230 s of the single trip above), and only a run without a drain may stop early."""
    travel = TravelTimes(line_network(100.0), use_cache=False)
    params = ServiceParams()
    asked: list[float] = []

    def stop(t: float) -> bool:
        asked.append(t)
        return t >= 120.0

    def controller() -> Controller:
        return Controller(
            StaticBackend(travel, params),
            make_policy("myopic", params),
            travel,
            params,
            np.zeros(travel.n_nodes, dtype=np.int32),
        )

    tables = (
        controller()
        .run(
            requests_frame([10.0], [2], [0]),
            np.array([0], np.int32),
            0.0,
            900.0,
            progress=False,
            drain=False,
            stop=stop,
        )
        .tables
    )
    assert asked == [0.0, 30.0, 60.0, 90.0, 120.0]
    r = tables["requests"].iloc[0]
    assert r["t_assign_s"] == 30.0 and np.isnan(r["t_pickup_s"])
    with pytest.raises(ValueError, match="only with drain=False"):
        controller().run(
            requests_frame([10.0], [2], [0]), np.array([0], np.int32), 0.0, 900.0, progress=False, stop=stop
        )


def test_window_excludes_early_requests_and_rejects_leftovers_at_end():
    travel = TravelTimes(line_network(400.0), use_cache=False)
    req = requests_frame([0.0, 100.0, 290.0], [1, 3, 3], [0, 0, 0])
    tables = run_static(travel, req, [0], 50.0, 300.0)
    out = tables["requests"].set_index("request_id")
    assert 0 not in out.index  # submitted before the window
    # request 2 is still pending (unreachable) when the window closes at 300 s
    assert out.loc[2, "status"] == "rejected" and out.loc[2, "t_reject_s"] == 300.0


def test_a_relocation_ends_at_its_arrival_without_a_dwell():
    """Three 100 s hops from node 0 to node 3: the vehicle is idle at node 3 from t = 300 s, since a
    relocation serves nobody (no stop dwell)."""
    travel = TravelTimes(line_network(100.0), use_cache=False)
    backend = StaticBackend(travel, ServiceParams())
    fleet = FleetState.create(np.array([0]), 6, 0.0)
    fleet.stop_node[0, 0], fleet.stop_kind[0, 0], fleet.stop_req[0, 0], fleet.n_stops[0] = 3, RELOCATE, -1, 1
    backend.start(fleet, None, 0.0, 3600.0, np.array([], dtype=np.int64))
    backend.advance_to(1000.0)
    assert fleet.n_stops[0] == 0 and fleet.pos_node[0] == 3 and fleet.pos_time[0] == pytest.approx(300.0)
