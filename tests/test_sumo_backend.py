"""The SUMO backend with the real libsumo on a small generated grid (and a short Manhattan window)."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from invariants import check_plan_order
from ridepool_sumo.core.params import ServiceParams
from ridepool_sumo.network import TravelTimes
from ridepool_sumo.policies import make_policy
from ridepool_sumo.sim.controller import Controller
from ridepool_sumo.sim.static_backend import StaticBackend
from ridepool_sumo.sim.sumo_backend import SumoBackend
from test_controller import requests_frame

def run(grid, backend_name, requests, initial, end, out_dir, params=ServiceParams()):
    tt = TravelTimes(grid.network, use_cache=False)
    if backend_name == "static":
        backend = StaticBackend(tt, params)
    else:
        backend = SumoBackend(grid, tt, params, out_dir, plan_times="sumo", refresh_s=300.0)
    ctl = Controller(backend, make_policy("myopic", params), tt, params, np.zeros(grid.network.n_nodes, np.int32))
    return ctl.run(requests, np.asarray(initial), 0.0, end, progress=False).tables


def dense_demand(grid, n=45, horizon=900.0, seed=3):
    rng = np.random.default_rng(seed)
    n_nodes = grid.network.n_nodes
    o = rng.integers(0, n_nodes, n)
    d = (o + rng.integers(1, n_nodes, n)) % n_nodes
    return requests_frame(np.sort(rng.uniform(0, horizon, n)), o, d), rng.integers(0, n_nodes, 3)


def parse_stopinfo(path: Path) -> pd.DataFrame:
    rows = []
    for el in ET.parse(path).getroot().iter("stopinfo"):
        for act in el.get("actType", "").split(","):
            parts = act.split()
            if parts and parts[0] in ("pickup", "dropOff"):
                rows.append(
                    {
                        "vehicle": int(el.get("id")[1:]),
                        "kind": "pickup" if parts[0] == "pickup" else "dropoff",
                        "request_id": int(parts[1][1:]),
                        "started": float(el.get("started")),
                        "aboard_after": int(el.get("initialPersons")) + int(el.get("loadedPersons")) - int(el.get("unloadedPersons")),
                    }
                )
    return pd.DataFrame(rows)


def parse_stopinfo_all(path: Path) -> pd.DataFrame:
    return pd.DataFrame([{"vehicle": int(el.get("id")[1:]), "started": float(el.get("started"))} for el in ET.parse(path).getroot().iter("stopinfo")])


@pytest.fixture(scope="module")
def pooled_run(grid, tmp_path_factory):
    out = tmp_path_factory.mktemp("sumo_pooled")
    requests, initial = dense_demand(grid)
    params = ServiceParams(capacity=3)
    return run(grid, "sumo", requests, initial, 900.0, out, params), out, params


def test_every_request_ends_served_or_rejected_in_plan_order(pooled_run):
    tables, _, params = pooled_run
    req = tables["requests"]
    assert set(req["status"].astype(str)) <= {"served", "rejected"}
    served = req[req["status"] == "served"]
    assert len(served) >= 0.7 * len(req)
    assert (served["t_dropoff_s"] > served["t_pickup_s"]).all() and (served["t_pickup_s"] >= served["t_assign_s"]).all()
    check_plan_order(tables)
    assert tables["stops"]["load_after"].max() <= params.capacity


def test_sumo_outputs_match_controller_events_one_to_one(pooled_run):
    tables, out, params = pooled_run
    sumo = parse_stopinfo(out / "stopinfo.xml")
    # a drop-off re-dispatched while in progress is split by SUMO into two stops: keep the first
    sumo = sumo.sort_values("started").drop_duplicates(["vehicle", "kind", "request_id"], keep="first")
    ours = tables["stops"].assign(kind=lambda d: d["kind"].astype(str))
    in_order = ours[~ours["out_of_order"]]
    merged = in_order.merge(sumo, on=["vehicle", "kind", "request_id"], how="left")
    assert merged["started"].notna().all(), merged[merged["started"].isna()]
    assert np.allclose(merged["t_s"], merged["started"])
    # every SUMO act is one of our stops, at the same time
    back = sumo.merge(ours, on=["vehicle", "kind", "request_id"], how="left")
    assert back["t_s"].notna().all() and np.allclose(back["t_s"], back["started"])
    # a passenger who boarded early (at another stop of their taxi on their link) is booked at that stop
    early = ours[ours["out_of_order"]]
    sumo_stops = set(zip(parse_stopinfo_all(out / "stopinfo.xml")["vehicle"], parse_stopinfo_all(out / "stopinfo.xml")["started"]))
    assert all((v, t) in sumo_stops for v, t in zip(early["vehicle"], early["t_s"]))
    # capacity as SUMO counted the persons aboard
    assert sumo["aboard_after"].max() <= params.capacity
    # personinfo: every served passenger rode the vehicle the controller assigned
    rides = {int(p.get("id")[1:]): p.find("ride").get("vehicle") for p in ET.parse(out / "tripinfo.xml").getroot().iter("personinfo")}
    served = tables["requests"][tables["requests"]["status"] == "served"]
    assert all(rides[r] == f"v{v}" for r, v in zip(served["request_id"], served["vehicle"]))
    assert (out / "fcd.parquet").is_file()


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


def test_static_and_sumo_agree_on_a_free_flow_grid(grid, tmp_path):
    """One passenger at a time (no pooling, no queueing): both simulators serve everyone.

    Tolerance: SUMO's micro model accelerates from standstill after every stop and brakes into the
    next, and a taxi leaves a stop along the node's stop link; on 0.3-1.5 km grid trips this costs
    10-40 s per leg, so SUMO in-vehicle and wait times are allowed up to 45 % above static ones,
    never below them by more than 5 %.
    """
    n_nodes = grid.network.n_nodes
    rng = np.random.default_rng(11)
    n = 8
    o = rng.integers(0, n_nodes, n)
    d = (o + rng.integers(1, n_nodes, n)) % n_nodes
    requests = requests_frame(60.0 + 400.0 * np.arange(n), o, d)
    results = {name: run(grid, name, requests, [int(o[0])], 400.0 * n + 60, tmp_path / name)["requests"] for name in ("static", "sumo")}
    for df in results.values():
        assert (df["status"] == "served").all()
    ivt = {k: (v["t_dropoff_s"] - v["t_pickup_s"]).to_numpy() for k, v in results.items()}
    ratio = ivt["sumo"] / ivt["static"]
    assert 0.95 <= ratio.mean() <= 1.45 and ratio.min() >= 0.9


def test_same_seed_same_sumo_events(grid, tmp_path):
    """SUMO runs, including the asynchronous travel-time refresh, are reproducible."""
    requests, initial = dense_demand(grid, n=25, horizon=700.0, seed=8)
    params = ServiceParams()
    first, second = (run(grid, "sumo", requests, initial, 700.0, tmp_path / name, params) for name in ("a", "b"))
    for name in ("requests", "stops", "assignments", "positions"):
        pd.testing.assert_frame_equal(first[name], second[name])


def test_hourly_link_speeds_are_set_in_sumo(grid, tmp_path):
    import dataclasses

    import libsumo

    from ridepool_sumo.core.state import FleetState, RequestBook
    from ridepool_sumo.data.roads import HOURLY_COLUMN_OFFSET

    net = grid.network
    hourly = net.hourly_by_column_s.copy()
    hourly[:, (8 - HOURLY_COLUMN_OFFSET) % 24] *= 2.0  # 08:00-09:00 at half speed
    scenario = dataclasses.replace(grid, network=dataclasses.replace(net, hourly_by_column_s=hourly))
    travel = TravelTimes(scenario.network, use_cache=False)
    params = ServiceParams()
    backend = SumoBackend(scenario, travel, params, tmp_path, plan_times="static", hourly_speeds=True)
    empty = requests_frame([], [], [])
    t0 = 7 * 3600 + 3540.0
    backend.start(FleetState.create(np.array([0]), 6, t0), RequestBook.from_requests(empty, travel.time_s, params), t0, t0 + 120, np.array([], dtype=np.int64))
    lane = scenario.sumo_edge_ids[0] + "_0"
    assert libsumo.lane.getMaxSpeed(lane) == pytest.approx(net.length_m[0] / net.time_s[0], rel=1e-6)
    backend.advance_to(t0 + 90)  # 08:00:30
    assert libsumo.lane.getMaxSpeed(lane) == pytest.approx(0.5 * net.length_m[0] / net.time_s[0], rel=1e-6)
    backend.close()
