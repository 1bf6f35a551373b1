"""Background traffic and what-ifs: closures, the trips and their volumes, and a run with
background traffic, with the real libsumo on the generated 6x6 grid."""

from __future__ import annotations

import dataclasses
import datetime as dt
import xml.etree.ElementTree as ET

import numpy as np
import pandas as pd
import pytest
from helpers import background_grid, calibrated, dense_demand

from ridepool_sumo.apps.study.collect import realised_vs_data
from ridepool_sumo.audit import audit_books, failed_checks
from ridepool_sumo.calibration.routes import random_od_routes
from ridepool_sumo.core.params import ServiceParams
from ridepool_sumo.errors import UsageError
from ridepool_sumo.network import TravelTimes
from ridepool_sumo.policies import make_policy
from ridepool_sumo.scenario import build_scenario
from ridepool_sumo.scenario.closures import CLOSED_TIME_S, closed_edges
from ridepool_sumo.scenario.spec import ClosureSpec
from ridepool_sumo.sim.controller import Controller
from ridepool_sumo.sim.sumo.backend import SumoBackend
from ridepool_sumo.sim.sumo.statistics import traffic_statistics
from ridepool_sumo.sumo_io.outputs import read_edgedata
from ridepool_sumo.traffic.match import weighted_quantiles
from ridepool_sumo.traffic.od import ODModel, even_weights
from ridepool_sumo.traffic.trips import BACKGROUND_PREFIX, Trips, sample_trips
from ridepool_sumo.traffic.volumes import background_volumes
from ridepool_sumo.traffic.world import free_flow_times


def test_the_fifth_avenue_closure_is_ten_southbound_links(manhattan):
    """The strip along Fifth Avenue between 48th and 57th Street closes its ten links, all heading
    south-west (Fifth Avenue is one-way southbound), and no cross street."""
    sc = build_scenario("manhattan-fifth-avenue-holiday", manhattan.data_dir)
    net = sc.network
    e = sc.closed_edges
    assert len(e) == 10
    assert (net.lat[net.edge_to[e]] < net.lat[net.edge_from[e]]).all() and (
        net.lon[net.edge_to[e]] < net.lon[net.edge_from[e]]
    ).all()
    assert (sc.planning_network.time_s[e] == CLOSED_TIME_S).all() and (sc.network.time_s[e] < 100).all()


def test_a_closure_that_cuts_nodes_off_is_refused(grid):
    net = grid.network
    node = int(net.edge_to[0])
    into = tuple(int(net.edge_id[k]) for k in np.flatnonzero(net.edge_to == node))
    with pytest.raises(UsageError, match="cut 1 node"):
        closed_edges([(ClosureSpec(edge_ids=into), "test.toml")], net, None)


# -- trips and the match ----------------------------------------------------------------------------
def test_trips_follow_the_volume_and_avoid_closed_links(grid):
    net = grid.network
    time_s = TravelTimes(net, use_cache=False).time_s
    volume = np.zeros(24)
    volume[8], volume[9] = 600.0, 1200.0
    closed = np.array([0, 1])
    open_edge = np.ones(net.n_edges, bool)
    open_edge[closed] = False
    trips = sample_trips(
        ODModel(even_weights(net.n_nodes), 900.0),
        volume,
        8.5 * 3600,
        10 * 3600,
        net,
        time_s,
        seed=4,
        open_edge=open_edge,
    )
    in_8 = (trips.depart_s < 9 * 3600).sum()
    assert abs(in_8 - 300) < 4 * np.sqrt(300) and abs((len(trips) - in_8) - 1200) < 4 * np.sqrt(1200)
    assert (np.diff(trips.depart_s) >= 0).all() and (trips.origin != trips.dest).all()
    assert not np.isin(trips.from_edge, closed).any() and not np.isin(trips.to_edge, closed).any()
    assert (net.edge_from[trips.from_edge] == trips.origin).all() and (net.edge_to[trips.to_edge] == trips.dest).all()
    again = sample_trips(
        ODModel(even_weights(net.n_nodes), 900.0),
        volume,
        8.5 * 3600,
        10 * 3600,
        net,
        time_s,
        seed=4,
        open_edge=open_edge,
    )
    assert np.array_equal(again.depart_s, trips.depart_s) and np.array_equal(again.to_edge, trips.to_edge)


def test_an_hours_trips_depend_on_its_own_volume_only(grid):
    """Raising 9 h's volume leaves 8 h's and 10 h's trips as they were, and 9 h run alone after a
    warm-up gets the trips 9 h gets in a run over 8-11 h."""
    net = grid.network
    time_s = TravelTimes(net, use_cache=False).time_s
    model = ODModel(even_weights(net.n_nodes), 900.0)
    volume = np.zeros(24)
    volume[8:11] = 400.0
    raised = volume.copy()
    raised[9] *= 1.1

    def hour(trips: Trips, h: int) -> tuple:
        pick = (trips.depart_s >= h * 3600) & (trips.depart_s < (h + 1) * 3600)
        return tuple(np.asarray(column)[pick].tolist() for column in (trips.depart_s, trips.from_edge, trips.to_edge))

    base = sample_trips(model, volume, 8 * 3600, 11 * 3600, net, time_s, seed=4)
    more = sample_trips(model, raised, 8 * 3600, 11 * 3600, net, time_s, seed=4)
    assert hour(base, 8) == hour(more, 8) and hour(base, 10) == hour(more, 10) and hour(base, 9) != hour(more, 9)
    alone = sample_trips(model, volume, 8.5 * 3600, 10 * 3600, net, time_s, seed=4)
    assert hour(alone, 9) == hour(base, 9) and len(hour(alone, 8)[0]) > 0


def test_each_day_is_its_own_draw_of_the_background(grid):
    """Two weekdays share their volumes, not their trips: a profile learned on one has not seen the
    other's traffic. The same day and seed give the same trips."""
    net = grid.network
    time_s = TravelTimes(net, use_cache=False).time_s
    model = ODModel(even_weights(net.n_nodes), 900.0)
    volume = np.full(24, 400.0)
    monday, tuesday = dt.date(2024, 2, 19).toordinal(), dt.date(2024, 2, 20).toordinal()
    first = sample_trips(model, volume, 8 * 3600, 9 * 3600, net, time_s, seed=0, day=monday)
    again = sample_trips(model, volume, 8 * 3600, 9 * 3600, net, time_s, seed=0, day=monday)
    other = sample_trips(model, volume, 8 * 3600, 9 * 3600, net, time_s, seed=0, day=tuesday)
    assert np.array_equal(first.depart_s, again.depart_s) and np.array_equal(first.origin, again.origin)
    same = min(len(first), len(other))
    assert not np.array_equal(first.origin[:same], other.origin[:same])


def test_background_volumes_follow_the_hours_slowdown_by_hand(grid):
    """Hour 8 is 20 % slower than free flow, hour 10 5 %, the others not at all (counted as 5 %):
    the slowest hour gets ``peak_trips_per_km`` per km of link, every other a quarter of it; a
    closure is a what-if on the same volumes."""
    sc = background_grid(grid, {8: 1.2, 10: 1.05})
    km = grid.network.length_m.sum() / 1000.0
    volumes = background_volumes(sc)
    assert volumes[8] == pytest.approx(9.0 * km)
    assert np.allclose(np.delete(volumes, 8), 9.0 * km / 4)
    net = grid.network
    a = int(np.flatnonzero(np.bincount(net.edge_from, minlength=net.n_nodes)[net.edge_to] == 4)[0])
    closed = background_grid(grid, {8: 1.2, 10: 1.05}, closed=(int(net.edge_id[a]),))
    assert len(closed.closed_edges) == 1 and np.array_equal(background_volumes(closed), volumes)


def test_weighted_quantiles_by_hand():
    """Values 1, 2, 3 with weights 1, 1, 2: cumulative 0.25, 0.5, 1 -> p10 = 1, median = 2, p90 = 3."""
    assert weighted_quantiles(np.array([3.0, 1.0, 2.0]), np.array([2.0, 1.0, 1.0])) == (1.0, 2.0, 3.0)


@pytest.fixture(
    scope="module",
    params=[400.0, 10000.0],
    ids=["free-flowing", "jammed"],
)
def closed_background_run(grid, tmp_path_factory, request):
    """20 minutes on the grid with 400 background trips an hour (no jams), or 10,000 (jams, ended
    by the stall rule), one street link pair closed."""
    net = grid.network
    interior = np.flatnonzero(np.bincount(net.edge_from, minlength=net.n_nodes) == 4)
    a = int(np.flatnonzero(np.isin(net.edge_from, interior) & np.isin(net.edge_to, interior))[0])
    pair = np.flatnonzero(
        ((net.edge_from == net.edge_from[a]) & (net.edge_to == net.edge_to[a]))
        | ((net.edge_from == net.edge_to[a]) & (net.edge_to == net.edge_from[a]))
    )
    volume = request.param
    sc = background_grid(grid, closed=tuple(int(net.edge_id[k]) for k in pair))
    out = tmp_path_factory.mktemp("background_run")
    params = ServiceParams()
    tt = TravelTimes(sc.planning_network, use_cache=False)
    backend = SumoBackend(calibrated(sc), tt, params, out, refresh_s=300.0, background_volumes=np.full(24, volume))
    requests, initial = dense_demand(grid, n=30, horizon=900.0)
    ctl = Controller(backend, make_policy("myopic", params), tt, params, np.zeros(net.n_nodes, np.int32))
    requests = requests.assign(t_submit_s=requests["t_submit_s"] + 3600.0)
    tables = ctl.run(requests, np.asarray(initial), 3600.0, 3600.0 + 1200.0, progress=False).tables
    return sc, tt, tables, out, backend


@pytest.mark.slow
def test_event_checks_hold_with_background_traffic(closed_background_run):
    """Slow, ~40 s in its fixture: an hour of background traffic and taxis on the grid, free-flowing and jammed; the other background-run tests share it."""
    sc, _, tables, out, backend = closed_background_run
    result = audit_books(tables, ServiceParams().capacity, out)
    assert result["passed"], failed_checks(result)
    assert (tables["requests"]["status"] == "served").sum() >= (20 if backend.background_trips < 1000 else 10), (
        "of 30 (fewer in the jams)"
    )
    assert backend.background_trips > 100 and backend.traffic_stats["background"]["trips_finished"] > 50
    removed = sum(
        e.get("vaporized") == "traci"
        for e in ET.parse(out / "tripinfo.xml").getroot().iter("tripinfo")
        if e.get("id").startswith(BACKGROUND_PREFIX)
    )
    relief = dataclasses.asdict(backend.jams.counts)
    assert (
        removed
        == backend.traffic_stats["background_dropped"]["standing"]
        + relief["removed"]
        + relief["removed_for_background"]
    ), "SUMO's removals are all ours"
    assert (relief["removed_for_background"] > 0) == (backend.background_trips > 1000), (
        "the stall rule ends the background's jams, and only jams",
        relief,
    )


def test_background_trip_statistics_by_hand(tmp_path):
    """Trips departing in the window only, taxis left out, unfinished ones (SUMO: arrival -1,
    vaporized at the end) and removed ones (vaporized by TraCI, arrival = removal) counted but not
    timed (mean, median, p90), and the same by departure hour."""
    b = BACKGROUND_PREFIX
    trips = [
        (f"{b}0", 3500, 3600, 100, 10, ""),
        (f"{b}1", 3700, 3800, 100, 10, ""),
        (f"{b}2", 7100, -1, 5, 50, "end"),
        (f"{b}3", 7300, 7600, 300, 30, ""),
        (f"{b}4", 3800, 9000, 5200, 5000, "traci"),
        ("v0", 3700, 4000, 300, 0, ""),
    ]
    rows = "".join(
        f'<tripinfo id="{i}" depart="{d}" arrival="{a}" duration="{u}" timeLoss="{t}" routeLength="1000" vaporized="{x}"/>'
        for i, d, a, u, t, x in trips
    )
    (tmp_path / "tripinfo.xml").write_text(f"<tripinfos>{rows}</tripinfos>")
    bg = traffic_statistics(tmp_path, (3600.0, 7400.0))["background"]
    assert (
        bg["trips_departed"],
        bg["trips_finished"],
        bg["trips_removed"],
        bg["mean_duration_s"],
        bg["mean_time_loss_s"],
    ) == (4, 2, 1, 200.0, 20.0)
    assert (bg["median_duration_s"], bg["p90_duration_s"]) == pytest.approx((200.0, 100.0 + 0.9 * 200.0)), (
        "of the finished 100 and 300 s"
    )
    hours = bg["by_depart_hour"]
    assert sorted(hours) == ["01", "02"]
    assert (
        hours["01"]["trips_departed"],
        hours["01"]["trips_finished"],
        hours["01"]["trips_removed"],
        hours["01"]["mean_duration_s"],
    ) == (3, 1, 1, 100.0)
    assert (
        hours["02"]["trips_departed"],
        hours["02"]["trips_finished"],
        hours["02"]["trips_removed"],
        hours["02"]["mean_time_loss_s"],
    ) == (1, 1, 0, 30.0)


def test_a_closure_is_respected_by_every_route(closed_background_run):
    """No vehicle (SUMO's edgeData) and no taxi (its FCD) ever enters a closed link, and no path the
    planner plans uses one."""
    sc, tt, _, out, _ = closed_background_run
    closed = set(sc.closed_edges.tolist())
    ((realised, entered, _),) = read_edgedata(out / "edgedata.xml", sc.sumo_edge_ids).values()
    assert entered.sum() > 200 and entered[sc.closed_edges].sum() == 0
    fcd = pd.read_parquet(out / "fcd.parquet")
    assert set(fcd["vehicle"].unique()) <= set(range(3)), "the FCD output is the fleet's only"
    assert not fcd["edge"].isin([sc.sumo_edge_ids[e] for e in closed]).any()
    net = sc.network
    pairs = {(int(net.edge_from[e]), int(net.edge_to[e])) for e in closed}
    for a in range(net.n_nodes):
        for b in range(net.n_nodes):
            if a != b:
                path = tt.path(a, b)
                assert not pairs & set(zip(path[:-1], path[1:]))


def test_the_study_table_matches_a_background_run_against_the_data_as_by_hand(closed_background_run, tmp_path):
    """The report's realised-vs-data row of a run (``collect.realised_vs_data``) against the obvious
    computation from its edgeData: per hour, the routes' realised (free flow where nobody drove)
    over data time, and the edges' ratio weighted by the vehicles that entered them."""
    sc, tt, _, out, _ = closed_background_run
    net = sc.network
    routes = random_od_routes(TravelTimes(net, net.hourly_time_s(1)), 40, np.random.default_rng(0), sc.turns())
    by_hour = realised_vs_data(out / "edgedata.xml", sc, lambda hour: routes)
    assert list(by_hour) == ["01"], "the run's edgeData interval starts at 3600 s"
    ((realised, entered, _),) = read_edgedata(out / "edgedata.xml", sc.sumo_edge_ids).values()
    target, free = net.hourly_time_s(1), free_flow_times(sc)
    per_route = []
    for route in routes:
        driven = sum(realised[e] if np.isfinite(realised[e]) and entered[e] > 0 else free[e] for e in route)
        per_route.append(driven / sum(target[e] for e in route))
    seen = [e for e in range(net.n_edges) if np.isfinite(realised[e]) and entered[e] > 0]
    order = sorted(seen, key=lambda e: realised[e] / target[e])
    weights = np.cumsum([entered[e] for e in order]) / sum(entered[e] for e in order)
    edge_median = (
        realised[order[int(np.searchsorted(weights, 0.5))]] / target[order[int(np.searchsorted(weights, 0.5))]]
    )
    p10, median, p90, e10, e50, e90 = by_hour["01"]
    assert median == pytest.approx(np.median(per_route)) and p10 <= median <= p90
    assert (p10, p90) == pytest.approx(tuple(np.quantile(per_route, [0.1, 0.9])))
    assert e10 <= e50 <= e90 and e50 == pytest.approx(edge_median)
    # SUMO closing after a drain may write a last interval of one second with no edge in it
    closed = tmp_path / "edgedata.xml"
    text = (out / "edgedata.xml").read_text().replace("</meandata>", "")
    closed.write_text(text + '    <interval begin="7200.00" end="7201.00" id="traffic"/>\n</meandata>\n')
    assert realised_vs_data(closed, sc, lambda hour: routes) == by_hour


def test_a_drive_observed_on_a_route_that_changed_starts_over(closed_background_run):
    """A taxi's route can change between two steps without the controller (a gridlock relief sends
    it around the block): its route index may then lie beyond the route the drive was booked on
    (a run at 20,000 background trips an hour failed so in its drain). Nothing is booked, and the
    drive starts over."""
    sc, *_, backend = closed_background_run
    times = backend.times
    route = np.array([0, 1, 2])
    n = len(times.drives.index)
    edge, lane_pos, served = np.full(n, 5), np.full(n, 20.0), np.zeros(n, np.bool_)
    vids = [f"v{v}" for v in range(n)]
    seen = times._seen_real.copy()
    for index in (len(route), 2):  # past the booked route's end; on another edge than the booked route's
        times.drives.begin(0, route, 1, 10.0, 100.0)
        times.observe_drives(np.array([0]), vids, edge, lane_pos, np.full(n, index), 130.0, served)
        assert times.drives.index[0] == -1 and np.array_equal(times._seen_real, seen)


def test_stopping_taxis_pull_over(closed_background_run):
    """SUMO's taxi stops are parking stops (off the lane): background cars pass a dwelling taxi."""
    _, _, _, out, _ = closed_background_run
    stops = list(ET.parse(out / "stopinfo.xml").getroot().iter("stopinfo"))
    assert stops and all(el.get("parking") in ("1", "true") for el in stops)  # 1: off-road parking


def test_the_warm_up_drives_at_the_windows_first_hour():
    """Window from 17:00 after a 30 min warm-up: 16:30-17:00 uses 17:00's volume; a window from
    17:20 warms up within hour 17 itself, and nothing changes."""
    from ridepool_sumo.traffic.trips import with_warmup

    v = np.arange(24, dtype=float) * 100
    warm = with_warmup(v, 16.5 * 3600, 17 * 3600)
    assert warm[16] == 1700.0 and warm[17] == 1700.0 and warm[15] == 1500.0 and v[16] == 1600.0
    assert np.array_equal(with_warmup(v, 17 * 3600 + 200, 17 * 3600 + 1200), v)
