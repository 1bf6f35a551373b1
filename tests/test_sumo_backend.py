"""The SUMO backend with the real libsumo on a small generated grid (and a short Manhattan window)."""

from __future__ import annotations

import subprocess
import xml.etree.ElementTree as ET

import numpy as np
import pandas as pd
import pytest
import sumolib
from conftest import with_seats
from helpers import dense_demand, parse_stopinfo, requests_frame, run
from invariants import check_plan_order

from ridepool_sumo.audit import audit_books, failed_checks
from ridepool_sumo.core.params import ServiceParams
from ridepool_sumo.core.state import DROPOFF, PICKUP
from ridepool_sumo.network import TravelTimes
from ridepool_sumo.policies import make_policy
from ridepool_sumo.sim.controller import Controller, RunAborted
from ridepool_sumo.sim.sumo.backend import SumoBackend
from ridepool_sumo.sim.sumo.books import booking_order
from ridepool_sumo.sim.sumo.planning_times import realised_edge_times
from ridepool_sumo.sumo_io.command import sumo_command
from ridepool_sumo.sumo_io.outputs import FCD_FILE, FCD_SUMO_FILE, fcd_to_parquet


@pytest.fixture(scope="module")
def pooled_run(grid, tmp_path_factory):
    out = tmp_path_factory.mktemp("sumo_pooled")
    requests, initial = dense_demand(grid)
    params = ServiceParams(capacity=3)
    return run(with_seats(grid, 3, out), "sumo", requests, initial, 900.0, out, params), out, params


def test_every_request_ends_served_or_rejected_in_plan_order(pooled_run):
    tables, _, params = pooled_run
    req = tables["requests"]
    assert set(req["status"].astype(str)) <= {"served", "rejected"}
    served = req[req["status"] == "served"]
    assert len(served) >= 0.6 * len(req)
    assert (served["t_dropoff_s"] > served["t_pickup_s"]).all() and (served["t_pickup_s"] >= served["t_assign_s"]).all()
    check_plan_order(tables)
    assert tables["stops"]["load_after"].max() <= params.capacity


def test_sumo_books_pass_every_check(pooled_run):
    """Stops in time order, an unbroken leg chain, loads = boardings - alightings, every act at
    the time of SUMO's own stop that performed it, every odometer metre in a leg (ridepool_sumo.audit)."""
    tables, out, params = pooled_run
    result = audit_books(tables, params.capacity, out)
    assert result["passed"], failed_checks(result)
    assert set(result["checks"]) >= {"sumo_stop_times", "driving_in_legs", "taxi_tripinfo"}


def test_sumo_seats_must_equal_the_service_capacity(grid, tmp_path):
    requests, initial = dense_demand(grid, n=2)
    with pytest.raises(ValueError, match="seats 6 persons, the service capacity is 3"):
        run(grid, "sumo", requests, initial, 60.0, tmp_path, ServiceParams(capacity=3))


def test_sumo_outputs_agree_with_the_controller(pooled_run):
    """SUMO's own outputs say what our events say: every served passenger rode the taxi the
    controller assigned, no taxi ever carried more than the capacity (SUMO's counts), and every
    act SUMO performed (a stop listing it that (un)loaded someone) is one of our booked stops."""
    tables, out, params = pooled_run
    sumo = parse_stopinfo(out / "stopinfo.xml")
    assert sumo["aboard_after"].max() <= params.capacity
    ours = tables["stops"].assign(kind=lambda d: d["kind"].astype(str))
    booked = set(zip(ours["vehicle"], ours["kind"], ours["request_id"]))
    assert set(zip(sumo["vehicle"], sumo["kind"], sumo["request_id"])) <= booked
    rides = {
        int(p.get("id")[1:]): p.find("ride").get("vehicle")
        for p in ET.parse(out / "tripinfo.xml").getroot().iter("personinfo")
    }
    served = tables["requests"][tables["requests"]["status"] == "served"]
    assert all(rides[r] == f"v{v}" for r, v in zip(served["request_id"], served["vehicle"]))
    assert (out / "fcd.parquet").is_file()


def test_the_fcd_table_holds_what_sumos_xml_fcd_says(grid, tmp_path):
    """The FCD SUMO writes as Parquet, read into the project's table, against the same run's XML
    FCD parsed by sumolib: the same taxis at the same times on the same edges, positions and
    speeds within the XML's 2 decimals; vehicles that are not taxis are left out."""
    ids = grid.sumo_edge_ids
    routes = tmp_path / "r.rou.xml"
    routes.write_text(
        "<routes>"
        + "".join(
            f'<vehicle id="{vid}" depart="{k * 3}"><route edges="{ids[e]} {ids[int(np.flatnonzero(grid.network.edge_from == grid.network.edge_to[e])[0])]}"/></vehicle>'
            for k, (vid, e) in enumerate([("v0", 0), ("v1", 5), ("bg0", 9), ("v12", 9)])
        )
        + "</routes>"
    )
    for name in ("fcd.xml", FCD_SUMO_FILE):
        options = ["--fcd-output", str(tmp_path / name), "--device.fcd.period", "2"]
        subprocess.run(sumo_command(grid.net_file, [grid.vtype_file], routes=routes, options=options), check=True)
    table = fcd_to_parquet(tmp_path / FCD_SUMO_FILE, tmp_path / FCD_FILE)
    xml = [
        (float(step.time), int(veh.id[1:]), veh.lane.rsplit("_", 1)[0], float(veh.pos), float(veh.speed))
        for step in sumolib.xml.parse(str(tmp_path / "fcd.xml"), "timestep")
        for veh in step.vehicle or []
        if veh.id.startswith("v")
    ]
    assert len(table) == len(xml) > 20 and set(table["vehicle"]) == {0, 1, 12}
    assert table[["t_s", "vehicle", "edge"]].values.tolist() == [list(r[:3]) for r in xml]
    assert np.allclose(table[["pos_m", "speed_mps"]].to_numpy(), [r[3:] for r in xml], atol=0.006)
    assert pd.read_parquet(tmp_path / FCD_FILE).equals(table)


def test_pooling_and_redispatch_with_passenger_aboard(pooled_run):
    tables, _, _ = pooled_run
    assert tables["stops"]["load_after"].max() >= 2  # pooled rides really happen
    # some request was added to a taxi that had a passenger aboard (a re-dispatch), and served
    pos = tables["positions"].set_index(["t_s", "vehicle"])["load"]
    assign = tables["assignments"]
    load_then = pos.reindex(list(zip(assign["t_s"], assign["vehicle"]))).to_numpy()
    redispatched = assign[load_then > 0]
    assert len(redispatched) > 0
    status = tables["requests"].set_index("request_id")["status"]
    assert (status[redispatched["request_id"]] == "served").all()


def test_sumo_keeps_the_planners_promises_on_a_free_flow_grid(grid, tmp_path):
    """One passenger at a time: what the planner promised at the assignment (drop-off = end of the
    plan) is what SUMO's calibrated taxi realises, within 10 s (the grid's calibrated routes are
    within 11 % at p90; the leg model and the stop links are in the plan). The static simulator
    keeps its plans exactly.

    Before the calibration (default car following, stops planned at the nodes) SUMO's drop-offs
    came 10-40 s per leg after the promise.
    """
    n_nodes = grid.network.n_nodes
    rng = np.random.default_rng(11)
    n = 8
    o = rng.integers(0, n_nodes, n)
    d = (o + rng.integers(1, n_nodes, n)) % n_nodes
    requests = requests_frame(60.0 + 400.0 * np.arange(n), o, d)
    for name, tolerance in (("static", 1e-6), ("sumo", 10.0)):
        tables = run(grid, name, requests, [int(o[0])], 400.0 * n + 60, tmp_path / name)
        req = tables["requests"].set_index("request_id")
        assert (req["status"] == "served").all()
        promised = tables["assignments"].set_index("request_id")["end_time_after_s"]
        assert np.abs(req["t_dropoff_s"] - promised).max() <= tolerance, name


def test_same_seed_same_sumo_events(grid, tmp_path):
    """SUMO runs, including the asynchronous travel-time refresh, are reproducible."""
    requests, initial = dense_demand(grid, n=25, horizon=700.0, seed=8)
    params = ServiceParams()
    first, second = (run(grid, "sumo", requests, initial, 700.0, tmp_path / name, params) for name in ("a", "b"))
    for name in ("requests", "stops", "assignments", "positions"):
        pd.testing.assert_frame_equal(first[name], second[name])


@pytest.mark.slow
def test_hourly_link_speeds_are_set_in_sumo(grid, tmp_path):
    """Slow, ~30 s: the hourly speed calibration of the grid runs first."""
    import dataclasses

    import libsumo

    from ridepool_sumo.calibration.store import ensure_calibration
    from ridepool_sumo.core.state import FleetState, RequestBook

    net = grid.network
    hourly = net.hourly_by_column_s.copy()
    hourly[:, net.column_of(8)] *= 2.0  # 08:00-09:00 at half speed
    scenario = dataclasses.replace(grid, network=dataclasses.replace(net, hourly_by_column_s=hourly))
    ensure_calibration(scenario, hourly=True)  # its own link times: its own calibration (a run never calibrates)
    travel = TravelTimes(scenario.network, use_cache=False)
    params = ServiceParams()
    backend = SumoBackend(scenario, travel, params, tmp_path, plan_times="static", hourly_speeds=True)
    empty = requests_frame([], [], [])
    t0 = 7 * 3600 + 3540.0
    backend.start(
        FleetState.create(np.array([0]), 6, t0),
        RequestBook.from_requests(empty, travel.time_s, params),
        t0,
        t0 + 120,
        np.array([], dtype=np.int64),
    )
    lanes = [e + "_0" for e in scenario.sumo_edge_ids]
    speeds = lambda: np.array([libsumo.lane.getMaxSpeed(lane) for lane in lanes])  # noqa: E731
    assert speeds() == pytest.approx(backend.calibration.speeds_for(7), rel=1e-9)
    before = speeds()
    backend.advance_to(t0 + 90)  # 08:00:30
    assert speeds() == pytest.approx(backend.calibration.speeds_for(8), rel=1e-9)
    # twice the link time at 08:00: about half the speed (the calibrated loss per link stays)
    assert np.median(speeds() / before) == pytest.approx(0.5, abs=0.05)
    backend.close()


def test_realised_edge_times_by_hand():
    """Edge 0: three traversals planned at 20 s (60 s planned) took 90 s: (90 + 20) / (3 + 1) = 27.5 s.
    Edge 1: nobody drove it: its target, 10 s. Edge 2: half a traversal planned at 40 s (20 s)
    took 20 s: (20 + 30) / 1.5 = 33.3 s. Edge 3: stuck 500 s on 5 s of planned progress: capped at
    10 x the 8 s target."""
    real = np.array([90.0, 0.0, 20.0, 500.0])
    planned = np.array([60.0, 0.0, 20.0, 5.0])
    planning = np.array([20.0, 10.0, 40.0, 8.0])
    target = np.array([20.0, 10.0, 30.0, 8.0])
    assert realised_edge_times(real, planned, planning, target) == pytest.approx([27.5, 10.0, 50.0 / 1.5, 80.0])


@pytest.mark.parametrize(
    "backend_name, where",
    [
        ("static", r"vehicle \d+ at node \d+ until t=\d+ s, next stop node \d+"),
        ("sumo", r"taxi v\d+ on \S+ at \d+ m, [\d.]+ m/s, (driving|at its stop).*planned for requests \[\d"),
    ],
)
def test_a_fleet_that_does_not_finish_says_where_it_stands(grid, tmp_path, monkeypatch, backend_name, where):
    """With no time to drain, the run fails naming how many vehicles still have stops and where
    the first of them stand, from the backend's own state."""
    import ridepool_sumo.sim.controller as controller

    monkeypatch.setattr(controller, "MAX_DRAIN_S", 0.0)
    requests, initial = dense_demand(grid, n=12, horizon=280.0)
    with pytest.raises(RuntimeError, match=r"\d+ vehicles still have stops 0 s after the window: " + where):
        run(grid, backend_name, requests, initial, 300.0, tmp_path)


def test_booking_order_by_hand():
    """A full taxi (6 aboard) stops at t=100 where request 9 leaves and request 5, waiting there,
    boards early (planned before 9's drop-off): booked drop-off first, so the books never hold 7
    (seen on `manhattan-background`, where SUMO's person output has 9 off before 5 on). Acts of
    different stops go by time; request 3 picked up and dropped at one stop keeps its order; ties
    of one kind keep plan order."""
    assert booking_order([100.0, 100.0], [PICKUP, DROPOFF], [5, 9]) == [1, 0]
    assert booking_order([160.0, 100.0, 100.0], [DROPOFF, PICKUP, DROPOFF], [4, 5, 9]) == [2, 1, 0]
    assert booking_order([100.0, 100.0, 100.0], [PICKUP, DROPOFF, DROPOFF], [3, 3, 9]) == [2, 0, 1]
    assert booking_order([100.0, 100.0, 130.0], [DROPOFF, DROPOFF, PICKUP], [1, 2, 6]) == [0, 1, 2]


class LosingBackend(SumoBackend):
    """Takes the first taxi with a plan off the network once (as a relief or SUMO might)."""

    lost: int | None = None

    def advance_to(self, t: float):
        if self.lost is None and self.fleet.n_stops.any():  # gone during the step, as SUMO would take it
            self.lost = int(np.flatnonzero(self.fleet.n_stops)[0])
            self.traci.vehicle.remove(f"v{self.lost}")
        return super().advance_to(t)


def test_a_taxi_that_leaves_the_network_with_a_plan_fails_the_run_naming_it(grid, tmp_path):
    requests, initial = dense_demand(grid)
    tt = TravelTimes(grid.network, use_cache=False)
    params = ServiceParams()
    backend = LosingBackend(grid, tt, params, tmp_path / "sumo", plan_times="sumo", refresh_s=300.0)
    ctl = Controller(backend, make_policy("myopic", params), tt, params, np.zeros(grid.network.n_nodes, np.int32))
    with pytest.raises(RunAborted, match=r"taxi v\d+ left the SUMO network at t=\d+ s with \d+ planned stops") as err:
        ctl.run(requests, np.asarray(initial), 0.0, 900.0, progress=False)
    assert f"taxi v{backend.lost} left" in str(err.value) and "of request" in str(err.value)
    assert len(err.value.output.tables["requests"]) == len(requests)  # the events until then are kept


def test_a_taxi_whose_passenger_boarded_early_stays_parked_when_it_empties(grid, tmp_path):
    """A plan that drops a passenger at the node where the next one waits, and picks them up only
    after another drop-off: SUMO lets them board at the first stop (out of plan order), the taxi
    is sent on without that pickup, and SUMO's taxi device still counts it as on its way to a
    pickup, so it would not park the taxi when it empties: the taxi would drive off its route's
    end and leave the network (a 4 h Manhattan run failed so in its drain). It waits at its last
    drop-off instead, through a long idle time."""
    from ridepool_sumo.core.state import FleetState, RequestBook

    net, params = grid.network, ServiceParams()
    tt = TravelTimes(net, use_cache=False)
    a, x, y, z = 14, 7, 28, 22  # A: a -> x, B: a -> y, C: x -> z
    start = int(net.edge_from[np.flatnonzero(net.edge_to == a)[0]])
    book = RequestBook.from_requests(requests_frame([20.0] * 3, [a, a, x], [x, y, z]), tt.time_s, params)
    fleet = FleetState.create(np.array([start]), params.capacity, 0.0)
    backend = SumoBackend(grid, tt, params, tmp_path, plan_times="static", refresh_s=300.0)
    backend.start(fleet, book, 0.0, 2400.0, np.arange(3))
    reports = [backend.advance_to(30.0)]
    plan = [(a, PICKUP, 0), (a, PICKUP, 1), (x, DROPOFF, 0), (y, DROPOFF, 1), (x, PICKUP, 2), (z, DROPOFF, 2)]
    for k, (node, kind, row) in enumerate(plan):
        fleet.stop_node[0, k], fleet.stop_kind[0, k], fleet.stop_req[0, k] = node, kind, row
    fleet.n_stops[0] = len(plan)
    backend.dispatch(np.array([0]), 30.0)
    reports += [backend.advance_to(t) for t in np.arange(60.0, 2401.0, 30.0)]
    acts = {
        (int(r), int(k)): bool(late)
        for rep in reports
        for r, k, late in zip(rep.stop_request, rep.stop_kind, rep.stop_out_of_order)
        if r >= 0
    }
    assert set(acts) == {(r, kind) for _, kind, r in plan} and acts[(2, PICKUP)]
    assert backend.taxis_held_at_last_stop == 1
    assert fleet.n_stops[0] == 0 and fleet.pos_node[0] == z and fleet.dwell_node[0] == z
    assert backend.traci.vehicle.getRoadID("v0") == grid.sumo_edge_ids[backend._stop_edge[z]]
    backend.close()
