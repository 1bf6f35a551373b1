"""Values worked out by hand (or by an obvious slow twin) for the rules a one-line slip would break:
the latest drop-off, the KPIs, Algorithm 2's choice of movable vehicles, NM-RL's discounting and
λ, and the demand generator's hourly and zone shares."""

from __future__ import annotations

import datetime as dt

import numpy as np
import pandas as pd
import pytest
from helpers import candidates, line_network, nm_rl_with, one_node_zones, search_of, tiny_run_tables, value_table

from ridepool_sumo.core.params import ServiceParams
from ridepool_sumo.core.state import PICKUP, REQUEST_STATES, UNSEEN, FleetState, RequestBook
from ridepool_sumo.data.calibrated import CalibrationInputs, fit_gravity, generate_calibrated_day, zone_travel_times
from ridepool_sumo.metrics import summarize
from ridepool_sumo.network import TravelTimes
from ridepool_sumo.policies import make_policy
from ridepool_sumo.policies.rebalancing import ValueRebalancer
from ridepool_sumo.run_config import RunConfig
from ridepool_sumo.sim.simulation import execute_run


def test_latest_dropoff_is_the_papers_rule():
    """submit + 600 + direct + min(0.4 direct + 600, 900): direct 300 -> allowance 720; 750 -> 900
    (exactly the cap); 1000 -> 900 (capped)."""
    got = ServiceParams().latest_dropoff(np.array([100.0, 100.0, 100.0]), np.array([300.0, 750.0, 1000.0]))
    assert got.tolist() == [1720.0, 2350.0, 2600.0]
    assert ServiceParams().latest_pickup(np.array([100.0])).tolist() == [700.0]


def test_a_runs_deadlines_follow_the_rule_from_its_direct_times(tmp_path, manhattan):
    config = RunConfig(date="2024-02-22", start="08:00", end="08:05", fleet=50)
    folder, _ = execute_run(config, tmp_path / "run", progress=False, inputs=manhattan)
    req = pd.read_parquet(folder / "events" / "requests.parquet")
    direct = manhattan.travel_times.time_s[req["origin_node"], req["dest_node"]]
    np.testing.assert_allclose(req["direct_s"], direct, rtol=1e-6)
    d = req["direct_s"]
    expected = req["t_submit_s"] + 600.0 + d + np.minimum(0.4 * d + 600.0, 900.0)
    np.testing.assert_allclose(req["latest_dropoff_s"], expected, rtol=0, atol=1e-6)
    np.testing.assert_allclose(req["latest_pickup_s"], req["t_submit_s"] + 600.0)


def test_kpis_of_a_tiny_run_by_hand():
    """Vehicle 0 picks up 1 at 100 s and 2 at 200 s, drops 2 at 500 s and 1 at 700 s; vehicle 1
    carries 4 alone from 50 s to 150 s; 3 is rejected.

    service 3/4; waits (from submission, not assignment) 100, 190, 45 -> 111.67 s; in-vehicle
    600, 300, 100 -> 333.33 s; detour ratios 1.2, 1.2, 1.0 -> 1.1333; driving 100+50+240+140+50+40
    = 620 s = 10.333 veh-min (dwell excluded) -> VMT per passenger 3.4444; 5.5 km of which 1.4
    empty; occupancy over driving time (50 + 2·240 + 140 + 40) / 620 = 1.1452, over distance
    (500 + 2·2000 + 1000 + 600) / 5500 = 1.1091; pooled: 1 and 2 rode together (load 2), 4 alone
    -> 2/3; late drop-off: 1 (700 > 650); late pickups: none.
    """
    s = summarize(tiny_run_tables())
    assert (s["requests"], s["served"], s["rejected"], s["fleet_size"]) == (4, 3, 1, 2)
    assert s["service_rate"] == pytest.approx(0.75)
    assert s["mean_wait_s"] == pytest.approx(335.0 / 3)
    assert s["mean_in_vehicle_s"] == pytest.approx(1000.0 / 3)
    assert s["mean_detour_ratio"] == pytest.approx(3.4 / 3)
    assert s["vehicle_minutes"] == pytest.approx(620.0 / 60)
    assert s["vmt_per_passenger_min"] == pytest.approx(620.0 / 60 / 3)
    assert (s["vehicle_km"], s["empty_vehicle_km"], s["loaded_vehicle_km"]) == pytest.approx((5.5, 1.4, 4.1))
    assert s["loaded_vehicle_minutes"] == pytest.approx(470.0 / 60)
    assert s["occupancy_time_weighted"] == pytest.approx(710.0 / 620)
    assert s["occupancy_distance_weighted"] == pytest.approx(6100.0 / 5500)
    assert s["pooled_share"] == pytest.approx(2 / 3)
    assert (s["late_pickups"], s["late_dropoffs"]) == (0, 1)
    assert s["rejections_by_hour"][0] == 1 and sum(s["rejections_by_hour"]) == 1


def test_algorithm_2_moves_idle_vehicles_of_balanced_zones_never_of_deficit_zones():
    """Line 0-1-2, zone = node. Vehicles: v0 idle at 0, v1 idle at 1, v2 and v3 busy at 2:
    A = [.25, .25, .5]. V = [1, 2, 1] -> D = [.25, .5, .25], Δ = [0, -.25, .25]. Zone 1 is the only
    deficit; its own idle v1 (0 s away) must not move; v0 in zone 0 (Δ = 0, a surplus zone by the
    paper's Δ >= 0) is the only candidate and goes to node 1."""
    travel = TravelTimes(line_network(100.0, n=3), use_cache=False)
    fleet = FleetState.create(np.array([0, 1, 2, 2]), 6, 0.0)
    for v in (2, 3):
        fleet.stop_node[v, 0], fleet.stop_kind[v, 0], fleet.stop_req[v, 0], fleet.n_stops[v] = 0, PICKUP, 0, 1
    reb = ValueRebalancer(
        ServiceParams(), make_policy("myopic", ServiceParams()), value_table([1.0, 2.0, 1.0]), one_node_zones(3), seed=0
    )
    assert reb.imbalance(0.0, fleet).tolist() == [0.0, -0.25, 0.25]
    orders = reb.plan(0.0, fleet, None, [], search_of(travel))
    assert [(o.vehicle, o.node) for o in orders] == [(0, 1)]


@pytest.mark.parametrize("name", ["myopic", "nm-beta", "nm-rl"])
def test_every_policy_leaves_a_request_without_candidates_pending(name):
    values = np.ones((288, 1))
    options = (
        {"values": nm_rl_with(values, np.array([0])).values, "node_zone": np.array([0])} if name == "nm-rl" else {}
    )
    policy = make_policy(name, ServiceParams(), **options)
    assert policy.choose(candidates(cost_after=np.zeros(0)), now=0.0) == -1


def test_nm_rl_costs_insertions_without_the_lookahead_term():
    """NM-RL's immediate gain is paper Eq. 1 (θ, α, no β term): the myopic policy's weights."""
    nm = nm_rl_with(np.ones((288, 1)), np.array([0]))
    assert nm.weights == make_policy("myopic", ServiceParams()).weights and nm.weights.beta == 0.0


def test_nm_beta_defaults_to_the_papers_beta_and_myopic_to_none():
    """Paper section 4: β = 0.005 for NM-beta; the myopic policy is β = 0."""
    params = ServiceParams()
    assert make_policy("nm-beta", params).weights.beta == 0.005 and make_policy("myopic", params).weights.beta == 0.0
    assert make_policy("nm-beta", params, beta=0.01).weights.beta == 0.01


def test_nm_rl_discounts_intervals_counted_from_now():
    """At 18:00 an idle vehicle (S_v now, Δt = 0) whose insertion ends at 18:10 (Δt' = 2) in a zone
    worth 2: future gain = 0.9² · 2 - 0.9⁰ · 1 = 0.62 (counted from midnight it would be ~ -1)."""
    values = np.ones((288, 2))
    values[:, 1] = 2.0
    policy = nm_rl_with(values, np.array([0, 1]))
    now = 18 * 3600.0
    cand = candidates(
        end_time_before=np.array([now]),
        end_time_after=np.array([now + 600.0]),
        end_node_after=np.array([1]),
        cost_after=np.array([100.0]),
    )
    future, cost_gain = policy.evaluate(cand, now)
    assert future == pytest.approx([0.81 * 2.0 - 1.0]) and cost_gain == pytest.approx([-100.0])


def test_nm_rl_default_lambda_is_the_papers_and_decides():
    """λ = 0.005: A (cost gain -100, future 0) scores -0.5; B (cost gain -300, future +0.5) scores
    -1.0, so A wins; with λ = 0.001, B would (0.2 > -0.1)."""
    values = np.zeros((288, 2))
    values[:, 1] = 0.5 / 0.81  # B ends 600 s later in zone 1: future = 0.81 · V = 0.5
    policy = nm_rl_with(values, np.array([0, 1]))
    assert policy.lam == 0.005
    cand = candidates(cost_after=np.array([100.0, 300.0]), end_node_after=np.array([0, 1]))
    assert policy.choose(cand, now=0.0) == 0
    assert (
        make_policy("nm-rl", ServiceParams(), values=policy.values, node_zone=np.array([0, 1]), lam=0.001).choose(
            cand, now=0.0
        )
        == 1
    )


@pytest.fixture(scope="module")
def calib(manhattan) -> CalibrationInputs:
    return CalibrationInputs(
        manhattan.data_dir, manhattan.zones, zone_travel_times(manhattan.travel_times.time_s, manhattan.zones)
    )


def test_hourly_manhattan_share_against_a_slow_twin(calib):
    """Share of the sample's weekday trips that start and end in Manhattan, over the 3-hour circular
    window around each hour, counted trip by trip."""
    s = calib.sample[~calib.sample["weekend"]]
    slow = []
    for h in range(24):
        near = s[s["hour"].isin([(h - 1) % 24, h, (h + 1) % 24])]
        slow.append(((near["o"] >= 0) & (near["d"] >= 0)).sum() / len(near))
    np.testing.assert_allclose(calib.hourly_internal_share(weekend=False), slow, rtol=1e-12)
    day = dt.date(2024, 2, 22)
    hours = pd.date_range(pd.Timestamp(day), periods=24, freq="h")
    weight = calib.hourly.reindex(hours).to_numpy() * np.asarray(slow)
    np.testing.assert_allclose(
        calib.expected_hourly(day), calib.expected_day_total(day) * weight / weight.sum(), rtol=1e-12
    )


def test_zone_shares_against_a_slow_twin(calib):
    """Per origin zone: internal pickups / all its pickups in the sample; the zone-hour table keeps
    each hour's total and gives the top zones their real counts x that share (when under the cap)."""
    s = calib.sample[calib.sample["o"] >= 0]
    slow = s.groupby("o")["internal"].mean().reindex(range(calib.zones.n_zones), fill_value=0.0)
    np.testing.assert_allclose(calib.zone_internal_share(), slow.to_numpy(), rtol=1e-12)
    day = dt.date(2024, 2, 22)
    table = calib.expected_zone_hour(day)
    np.testing.assert_allclose(table.sum(axis=1), calib.expected_hourly(day), rtol=1e-9)
    top = calib.top_zone_hourly
    top = top[top["timestamp"].dt.date == day]
    row = top[top["timestamp"].dt.hour == 3].iloc[0]  # a quiet hour: the 95 % cap does not bind
    counts = top[top["timestamp"].dt.hour == 3].groupby("zone")["pickups"].sum()
    assert (counts * slow.reindex(counts.index)).sum() < 0.95 * calib.expected_hourly(day)[3]
    assert table[3, int(row["zone"])] == pytest.approx(counts[row["zone"]] * slow[row["zone"]], rel=1e-9)


def test_zone_travel_times_by_hand():
    """Zone A = nodes {0, 1}, zone B = {2}: A->B = (t02 + t12) / 2 = (30 + 50) / 2 = 40 s,
    A->A = (0 + 10 + 20 + 0) / 4 = 7.5 s, B->A = (60 + 80) / 2 = 70 s, B->B = 0."""
    from ridepool_sumo.data.zones import ZoneMap

    time_s = np.array([[0.0, 10.0, 30.0], [20.0, 0.0, 50.0], [60.0, 80.0, 0.0]], dtype=np.float32)
    zones = ZoneMap(
        np.array([1, 2]),
        ["A", "B"],
        [None, None],
        np.array([0, 0, 1], np.int32),
        np.array(["interior"] * 3),
        [np.array([0, 1]), np.array([2])],
        np.zeros(2, bool),
    )
    np.testing.assert_allclose(zone_travel_times(time_s, zones), [[7.5, 40.0], [70.0, 0.0]])


def test_gravity_model_keeps_marginals_and_the_mean_trip_cost():
    """Doubly constrained: row and column sums are the sample's; β so that the model's mean cost
    equals the sample's (Hyman). Counts [[8, 2], [1, 9]], cost [[100, 1000], [1000, 100]] s: mean (800 + 2000 + 1000 + 900) / 20 = 235 s."""
    counts = np.array([[8.0, 2.0], [1.0, 9.0]])
    cost = np.array([[100.0, 1000.0], [1000.0, 100.0]])
    t = fit_gravity(counts, cost)
    np.testing.assert_allclose(t.sum(axis=1), [10.0, 10.0], rtol=1e-6)
    np.testing.assert_allclose(t.sum(axis=0), [9.0, 11.0], rtol=1e-6)
    assert (t * cost).sum() / t.sum() == pytest.approx(235.0, abs=0.01)
    assert t[0, 1] / t[0, 0] < 1.0  # deterrence: the far cell is rarer than the near one


def test_destination_probabilities_against_a_slow_twin(calib):
    """P(d | o) = (sample counts + 10 pseudo-trips spread by the gravity rows) / row total."""
    gravity = fit_gravity(calib.od_counts, calib.zone_time_s)
    o = int(np.argmax(calib.od_counts.sum(axis=1)))
    row = calib.od_counts[o] + 10.0 * gravity[o] / gravity[o].sum()
    np.testing.assert_allclose(calib.destination_probabilities[o], row / row.sum(), rtol=1e-9)
    np.testing.assert_allclose(calib.destination_probabilities.sum(axis=1), 1.0, rtol=1e-12)


def test_weekend_shares_against_a_slow_twin(calib):
    s = calib.sample[calib.sample["weekend"]]
    assert calib.internal_share(weekend=True) == pytest.approx(((s["o"] >= 0) & (s["d"] >= 0)).mean(), rel=1e-12)
    near = s[s["hour"].isin([23, 0, 1])]
    assert calib.hourly_internal_share(weekend=True)[0] == pytest.approx(
        ((near["o"] >= 0) & (near["d"] >= 0)).mean(), rel=1e-12
    )


def test_a_generated_day_by_its_rules(calib):
    """Each request is submitted within the day, origin and destination nodes are nodes of their
    zones (a zone without nodes uses its nearest node), and the day's hourly counts are Poisson around the expected hourly demand."""
    day = dt.date(2024, 2, 24)  # a Saturday: the weekend shares
    req = generate_calibrated_day(calib, day, seed=3)
    zones = calib.zones
    for end in ("origin", "dest"):
        for z, nodes in req.groupby(f"{end}_zone")[f"{end}_node"]:
            assert np.isin(nodes, zones.zone_nodes[z]).all()
    assert (
        req["t_submit_s"].between(0.0, 86_400.0, inclusive="left").all() and req["t_submit_s"].is_monotonic_increasing
    )
    per_hour = np.bincount((req["t_submit_s"] // 3600).astype(int), minlength=24)
    expected = calib.expected_hourly(day)
    assert (np.abs(per_hour - expected) <= 4 * np.sqrt(expected) + 1).all()
    assert req.attrs["provenance"]["day_type"] == "weekend" and req.attrs["provenance"][
        "expected_total"
    ] == pytest.approx(expected.sum(), abs=0.06)
    # within the hour uniformly: the first and last ten minutes each hold about a sixth
    minute = (req["t_submit_s"] % 3600) / 60
    assert abs((minute < 10).mean() - 1 / 6) < 0.02 and abs((minute >= 50).mean() - 1 / 6) < 0.02


def test_service_defaults_are_the_papers():
    """Paper section 4: θ = 0.5, α = 1.4, 6 seats, 10 min maximum wait, 30 s time step."""
    p = ServiceParams()
    assert (p.theta, p.alpha, p.capacity, p.max_wait_s, p.step_s) == (0.5, 1.4, 6, 600.0, 30.0)


def test_a_fresh_fleet_and_book_hold_no_stops_and_no_vehicle(manhattan):
    """Empty stop slots, 'not standing at a stop' and 'no vehicle' are -1 (node 0 is a real node),
    and every request state has its own code."""
    fleet = FleetState.create(np.array([0, 5]), 6, 0.0, max_stops=4)
    assert (fleet.dwell_node == -1).all() and (fleet.n_stops == 0).all()
    assert (fleet.stop_node == -1).all() and (fleet.stop_kind == -1).all() and (fleet.stop_req == -1).all()
    requests = pd.DataFrame(
        {
            "request_id": [7],
            "t_submit_s": [0.0],
            "origin_node": [1],
            "dest_node": [2],
            "origin_zone": [0],
            "dest_zone": [0],
        }
    )
    book = RequestBook.from_requests(requests, manhattan.travel_times.time_s, ServiceParams())
    assert book.vehicle.tolist() == [-1] and book.state.tolist() == [UNSEEN]
    assert len(set(REQUEST_STATES)) == 6 and len(set(REQUEST_STATES.values())) == 6


def test_stop_matrices_grow_by_doubling_and_keep_every_stop():
    fleet = FleetState.create(np.array([0, 1]), 6, 0.0, max_stops=4)
    fleet.stop_node[0, :3], fleet.stop_kind[0, :3], fleet.stop_req[0, :3], fleet.n_stops[0] = (
        [5, 6, 7],
        PICKUP,
        [1, 2, 3],
        3,
    )
    before = fleet.stop_node
    fleet.ensure_room(1)  # 3 + 1 = 4 stops fit in 4
    fleet.ensure_room(0)
    assert fleet.stop_node is before and fleet.max_stops == 4
    fleet.ensure_room(2)  # 5 > 4: twice as wide
    assert fleet.max_stops == 8 and fleet.stop_node.shape == fleet.stop_kind.shape == fleet.stop_req.shape == (2, 8)
    assert (
        fleet.stop_node[0, :3].tolist() == [5, 6, 7]
        and fleet.stop_req[0, :3].tolist() == [1, 2, 3]
        and (fleet.stop_kind[0, :3] == PICKUP).all()
    )
    assert (
        (fleet.stop_node[:, 3:] == -1).all()
        and (fleet.stop_kind[:, 3:] == -1).all()
        and (fleet.stop_req[:, 3:] == -1).all()
    )
    fleet.ensure_room(11)  # 14 > 8 and below 2 x 8: 16
    assert fleet.max_stops == 16
    fleet.ensure_room(40)  # 43 > 2 x 16: as wide as needed
    assert fleet.max_stops == 43 and fleet.stop_node[0, :3].tolist() == [5, 6, 7]
