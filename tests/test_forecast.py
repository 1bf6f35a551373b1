"""The travel-time forecast: the profile learner by hand, the forecast layers by hand, and a jam
planted in a real SUMO run on the grid that the learned forecast foresees and the last period's
times do not."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import background_grid, calibrated, dense_demand, requests_frame

from ridepool_sumo.core.insertion import CostWeights, InsertionSearch
from ridepool_sumo.core.params import ServiceParams
from ridepool_sumo.core.state import FleetState, RequestBook
from ridepool_sumo.forecast.profile import (
    PRIOR_TRAVERSALS,
    PROFILE_EDGEDATA_FILE,
    learn_profile,
    load_profile,
    save_profile,
)
from ridepool_sumo.forecast.stack import ForecastStack, forecast_edge_times
from ridepool_sumo.network import TravelTimes
from ridepool_sumo.policies import make_policy
from ridepool_sumo.sim.controller import Controller
from ridepool_sumo.sim.sumo.backend import SumoBackend
from ridepool_sumo.sim.sumo.stack_rebuild import StackRebuild
from ridepool_sumo.sumo_io.outputs import read_edgedata


def edgedata_file(path, intervals: dict[float, dict[str, tuple[float, float, float]]]) -> None:
    """An edgeData file as SUMO writes it: {begin: {edge id: (traveltime, entered, sampledSeconds)}}."""
    lines = ['<meandata xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance">']
    for begin, edges in intervals.items():
        lines.append(f'    <interval begin="{begin:.2f}" end="{begin + 900:.2f}" id="profile">')
        for e, (tt, entered, sampled) in edges.items():
            lines.append(f'        <edge id="{e}" sampledSeconds="{sampled}" traveltime="{tt}" entered="{entered}"/>')
        lines.append("    </interval>")
    path.write_text("\n".join(lines) + "\n</meandata>\n")


def test_the_profile_learner_reproduces_by_hand_averages_of_a_tiny_edgedata_file(grid, tmp_path):
    """Two runs over the slot at 08:00; edge a driven in both, b only in the second by a car that
    stood in a queue (entered nothing, sampled 600 s at 300 s: 2 traversals), c by nobody; the
    slot at 08:15 only in the first run. The prior is the data's 08:00 time."""
    net = background_grid(grid, {8: 1.5}).planning_network
    ids = grid.sumo_edge_ids
    a, b, c = 0, 1, 2
    edgedata_file(tmp_path / "r1.xml", {28800.0: {ids[a]: (20.0, 3, 60.0)}, 29700.0: {ids[a]: (40.0, 1, 40.0)}})
    edgedata_file(tmp_path / "r2.xml", {28800.0: {ids[a]: (30.0, 1, 30.0), ids[b]: (300.0, 0, 600.0)}})
    runs = [read_edgedata(tmp_path / f, ids) for f in ("r1.xml", "r2.xml")]
    profile = learn_profile(net, runs, ("r1", "r2"))
    prior = net.hourly_time_s(8)
    w = PRIOR_TRAVERSALS
    at_8 = profile.edge_times(28800.0 + 100.0)
    assert at_8[a] == pytest.approx((3 * 20.0 + 1 * 30.0 + w * prior[a]) / (3 + 1 + w))
    assert at_8[b] == pytest.approx((2 * 300.0 + w * prior[b]) / (2 + w))
    assert at_8[c] == pytest.approx(prior[c])
    assert profile.edge_times(29700.0)[a] == pytest.approx((1 * 40.0 + w * prior[a]) / (1 + w))
    assert profile.edge_times(29700.0)[b] == pytest.approx(prior[b])
    assert profile.edge_times(36000.0) == pytest.approx(net.hourly_time_s(10)), "a slot no run covered"
    save_profile(profile, tmp_path / "profile", {"scenario": "grid"})
    again = load_profile(tmp_path / "profile", net, "learn it")
    assert again.edge_times(28800.0) == pytest.approx(at_8, rel=1e-6)
    with pytest.raises(Exception, match="learned on another network or other data times"):
        load_profile(tmp_path / "profile", background_grid(grid, {8: 1.6}).planning_network, "learn it")


def test_the_forecast_holds_the_measurement_shrunk_to_each_layers_profile_by_hand(grid):
    """A link driven 3 times at 40 s keeps (3 x 40 + profile) / 4 in every layer, towards that
    layer's profile; a link driven faster than its profile, and a link nobody drove, is each
    layer's profile; no measurement: the profiles."""
    from ridepool_sumo.forecast.profile import no_profile
    from ridepool_sumo.sumo_io.outputs import EdgeInterval

    net = background_grid(grid, {1: 1.0, 2: 2.0}).planning_network
    profile = no_profile(net)
    n = net.n_edges
    travel, sampled = np.full(n, np.nan), np.zeros(n)
    travel[0], sampled[0] = 40.0, 120.0
    travel[1], sampled[1] = 1.0, 5.0  # five traversals of a second each
    measured = EdgeInterval(travel, np.zeros(n), sampled)
    starts = np.array([3600.0, 6300.0, 7200.0])  # the slots of 01:00, 01:45 and 02:00
    times = forecast_edge_times(profile, starts, measured)
    at_1, at_2 = net.hourly_time_s(1), net.hourly_time_s(2)
    assert at_2[0] != at_1[0], "the hours' profiles differ"
    assert times[0, 0] == pytest.approx((120.0 + PRIOR_TRAVERSALS * at_1[0]) / (3 + PRIOR_TRAVERSALS))
    assert times[1, 0] == times[0, 0], "held, not faded, within the hour"
    assert times[2, 0] == pytest.approx((120.0 + PRIOR_TRAVERSALS * at_2[0]) / (3 + PRIOR_TRAVERSALS))
    assert (times[0, 1:] == at_1[1:]).all() and (times[2, 1:] == at_2[1:]).all()
    assert (forecast_edge_times(profile, starts, None) == np.stack([at_1, at_1, at_2])).all()


def central_links(net) -> np.ndarray:
    """Every link into a central node of the grid."""
    interior = np.flatnonzero(np.bincount(net.edge_from, minlength=net.n_nodes) == 4)
    return np.flatnonzero(net.edge_to == int(interior[len(interior) // 2]))


def grid_backend(sc, out, plan_times: str = "sumo", profile=None) -> SumoBackend:
    """The SUMO backend on the grid with 600 background trips an hour."""
    tt = TravelTimes(sc.planning_network, use_cache=False)
    return SumoBackend(
        calibrated(sc),
        tt,
        ServiceParams(),
        out,
        plan_times=plan_times,
        refresh_s=300.0,
        background_volumes=np.full(24, 600.0),
        profile=profile,
    )


def run_on_grid(backend, grid, n: int, end_s: float, stop=None):
    """``n`` requests over the first 20 min from 01:00 and 3 taxis, myopic."""
    params = ServiceParams()
    requests, initial = dense_demand(grid, n=n, horizon=1200.0)
    requests = requests.assign(t_submit_s=requests["t_submit_s"] + 3600.0)
    ctl = Controller(
        backend, make_policy("myopic", params), backend.travel_times, params, np.zeros(grid.network.n_nodes, np.int32)
    )
    return ctl.run(requests, np.asarray(initial), 3600.0, end_s, progress=False, drain=stop is None, stop=stop)


def jam_at(t_jam: float, sc, links: np.ndarray, until: float = np.inf):
    """A ``stop`` callback that drops ``links`` to 1.5 m/s at ``t_jam`` (and ends the run at ``until``)."""
    import libsumo

    def plant(t: float) -> bool:
        if t == t_jam:
            for e in links.tolist():
                libsumo.edge.setMaxSpeed(sc.sumo_edge_ids[e], 1.5)
        return t >= until

    return plant


@pytest.fixture(scope="module")
def jammed_grid_run(grid, tmp_path_factory):
    """30 minutes of background traffic and 3 taxis on the grid (from 01:00); at 01:15 every link
    into a central node drops to 1.5 m/s (150 m: 100 s instead of 11 s), planted by TraCI."""
    sc = background_grid(grid)
    jammed = central_links(sc.network)
    out = tmp_path_factory.mktemp("jammed_run")
    run_on_grid(grid_backend(sc, out), grid, 12, 5400.0, stop=jam_at(4500.0, sc, jammed))
    centre = int(sc.network.edge_to[jammed[0]])
    return sc, centre, jammed, out


@pytest.mark.slow
def test_a_planted_jam_is_learned_and_foreseen_where_the_last_periods_times_accept(jammed_grid_run):
    """Slow, ~20 s in its fixture. The profile learned from the run has the jam in the slot at
    01:15 and not before. At 01:15 a taxi one link from the centre is offered a request there whose
    latest pickup is 40 s away: with the last period's times (free: 11 s) the kernel accepts it,
    with the forecast stack (the jam's slot: ~100 s) it refuses."""
    sc, centre, jammed, out = jammed_grid_run
    net = sc.planning_network
    profile = learn_profile(net, [read_edgedata(out / PROFILE_EDGEDATA_FILE, sc.sumo_edge_ids)])
    assert list(profile.slots[:2]) == [4, 5]
    before, during = profile.edge_times(3600.0), profile.edge_times(4500.0)
    driven = profile.traversals[1, jammed] >= 1.0
    assert driven.sum() >= 2, "background cars drove the jammed links"
    assert (during[jammed[driven]] > 3.0 * net.time_s[jammed[driven]]).all()
    assert (before[jammed] < 1.5 * net.time_s[jammed]).all()

    base = TravelTimes(net, use_cache=False)
    stack = ForecastStack.for_profile(base, profile)
    with _pool() as pool:
        now = 4500.0
        starts = stack.starts_at(now)
        StackRebuild(
            pool, net, stack, starts, forecast_edge_times(profile, starts, None), 0.05, str(out / "t")
        ).install(stack)
    u = int(net.edge_from[jammed[np.argmax(profile.traversals[1, jammed])]])
    params = ServiceParams()
    dest = int(np.flatnonzero(net.edge_from == centre)[0])
    dest = int(net.edge_to[dest])
    weights = CostWeights()
    accepted = {}
    for name, times in (("last period", TravelTimes(net, before, use_cache=False)), ("forecast", stack)):
        book = RequestBook.from_requests(
            requests_frame([now - params.max_wait_s + 40.0], [centre], [dest]), base.time_s, params
        )
        fleet = FleetState.create(np.array([u]), params.capacity, now)
        search = InsertionSearch(times, params.dwell_base_s, params.dwell_per_passenger_s)
        accepted[name] = len(search.for_request(now, 0, fleet, book, weights)) == 1
    assert accepted == {"last period": True, "forecast": False}


def _pool():
    from ridepool_sumo.processes import worker_pool

    return worker_pool(1)


@pytest.mark.slow
@pytest.mark.parametrize("plan_times", ["forecast", "hourly"])
def test_a_run_planning_with_the_stack_keeps_its_books_and_slides_the_stack(
    grid, jammed_grid_run, tmp_path, plan_times
):
    """Slow, ~15 s. 25 minutes on the grid planning with the forecast of the jammed run's profile
    (or the data's hourly times): every book check passes, and the stack has slid to the slot of
    the last refresh, its first layer the times SUMO routes with."""
    from ridepool_sumo.audit import audit_books, failed_checks

    sc, _, _, out = jammed_grid_run
    profile = learn_profile(sc.planning_network, [read_edgedata(out / PROFILE_EDGEDATA_FILE, sc.sumo_edge_ids)])
    backend = grid_backend(sc, tmp_path, plan_times, profile)
    assert backend.travel_times is backend.times.stack
    tables = run_on_grid(backend, grid, 20, 3600.0 + 1500.0).tables
    assert not failed_checks(audit_books(tables, ServiceParams().capacity, tmp_path))
    stack = backend.times.stack
    assert stack.layer_start_s == 4500.0 and stack.time_layers.shape[0] == 9
    assert (backend.times.edge_time == stack.layer_edge_times[0]).all()


@pytest.mark.slow
def test_the_live_correction_sees_a_jam_the_profile_does_not_know(grid, tmp_path):
    """Slow, ~10 s. Planning with the data's times corrected live, a jam planted at 01:15 on every
    link into a central node is in the stack forecast at 01:20 from SUMO's 01:15-01:20 interval
    (swapped in at 01:25): those links' times of now are well above the data's, and held in the
    layers ahead (01:45: the same hour's data as prior); other links stay near the data's."""
    from ridepool_sumo.forecast.profile import no_profile

    sc = background_grid(grid)
    net = sc.network
    jammed = central_links(net)
    backend = grid_backend(sc, tmp_path, "forecast", no_profile(sc.planning_network))
    run_on_grid(backend, grid, 6, 5400.0, stop=jam_at(4500.0, sc, jammed, until=5100.0))
    stack = backend.times.stack
    assert stack.layer_start_s == 4500.0
    now, later = stack.layer_edge_times[0], stack.layer_edge_times[2]
    data = sc.planning_network.hourly_time_s(1)
    driven = now[jammed] != data[jammed]
    assert driven.sum() >= 2
    assert (now[jammed[driven]] > 2.0 * data[jammed[driven]]).all()
    assert (later[jammed] == now[jammed]).all()
    others = np.setdiff1d(np.arange(net.n_edges), jammed)
    assert np.median(now[others] / data[others]) < 1.3


def test_a_stack_rebuild_keeps_what_did_not_move_and_builds_what_did_as_a_fresh_table(grid, tmp_path):
    """Links that moved by at most 5 % keep their times and their layer is not rebuilt; a layer with
    a link moved by 50 % is rebuilt, and every installed layer equals the all-pairs table of its
    link times built from scratch; sliding by a slot keeps the shared layers and builds the new one
    (and the one whose link goes back to the profile)."""
    from ridepool_sumo.forecast.profile import no_profile
    from ridepool_sumo.processes import worker_pool

    net = background_grid(grid, {1: 1.3, 2: 1.6}).planning_network
    profile = no_profile(net)
    base = TravelTimes(net, use_cache=False)
    stack = ForecastStack.for_profile(base, profile)
    with worker_pool(1) as pool:

        def rebuild(t: float, wanted: np.ndarray) -> StackRebuild:
            job = StackRebuild(pool, net, stack, stack.starts_at(t), wanted, 0.05, str(tmp_path / f"t{int(t)}"))
            job.install(stack)
            return job

        starts = stack.starts_at(3600.0)
        first = rebuild(3600.0, forecast_edge_times(profile, starts, None))
        assert first.tables == stack.n_layers
        wanted = stack.layer_edge_times * 1.04
        wanted[3, 7] *= 1.5 / 1.04
        again = rebuild(3600.0, wanted)
        assert again.tables == 1
        assert (stack.layer_edge_times[[0, 1, 2, 4]] == first.edge_times[[0, 1, 2, 4]]).all()
        assert stack.layer_edge_times[3, 7] == pytest.approx(first.edge_times[3, 7] * 1.5)
        slid = rebuild(4500.0, forecast_edge_times(profile, stack.starts_at(4500.0), None))
        assert slid.tables == 2 and stack.layer_start_s == 4500.0  # the new slot, and the 50 % link set back
        for k in range(stack.n_layers):
            fresh = TravelTimes(net, stack.layer_edge_times[k], use_cache=False).time_s
            assert np.array_equal(stack.time_layers[k], fresh), k
