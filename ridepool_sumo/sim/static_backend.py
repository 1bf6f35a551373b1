"""The static-link-time simulator (the paper's setting): vehicles follow shortest paths exactly.

A vehicle drives node by node along the next-hop table towards its first stop; the time to the next
node is the drop in remaining shortest time, ``time[x, stop] - time[next, stop]``, so a leg takes
exactly the planned ``time[from, stop]`` and plans and movements agree to rounding. It serves a stop
when it reaches the stop's node (dwell as in :class:`~ridepool_sumo.core.params.ServiceParams`),
and idles where its last stop was. Stops are at the nodes; an optional per-leg overhead (off by
default, the paper's setting) is added on arriving at a stop after driving, as the planner's
:class:`~ridepool_sumo.core.stops.StopModel` plans it. Given an
:class:`~ridepool_sumo.network.hourly.HourlyTravelTimes` stack, link times follow the clock hour
(the data's hourly columns, re-aligned to clock time): a leg is driven with the times of the hour it
departs in, as it was planned, so hourly plans are kept exactly too.
"""

from __future__ import annotations

import numba
import numpy as np

from ridepool_sumo.core.insertion_kernel import _after_node, _dwell
from ridepool_sumo.core.params import ServiceParams
from ridepool_sumo.core.state import DROPOFF, PICKUP, RELOCATE, FleetState, RequestBook
from ridepool_sumo.core.stops import StopModel, layer_of
from ridepool_sumo.network import TravelTimes
from ridepool_sumo.network.hourly import HourlyTravelTimes
from ridepool_sumo.sim.backend import StepReport


@numba.njit(cache=True)
def _advance(
    t_target,
    pos_node,
    pos_time,
    dwell_node,
    drive_clock,
    load,
    n_stops,
    stop_node,
    stop_kind,
    stop_req,
    layers,
    hop_layers,
    layer_start,
    layer_len,
    csr_indptr,
    csr_to,
    csr_len,
    dwell_base,
    dwell_pax,
    leg_overhead,
    leg_start,
    leg_from,
    leg_dist,
    leg_reloc,
    ev_v,
    ev_r,
    ev_k,
    ev_t,
    ev_n,
    ev_l,
    lg_v,
    lg_t0,
    lg_t1,
    lg_from,
    lg_to,
    lg_load,
    lg_dist,
    lg_reloc,
):
    n_ev = 0
    n_lg = 0
    n_layers = layers.shape[0]
    for v in range(pos_node.shape[0]):
        while n_stops[v] > 0 and pos_time[v] <= t_target:
            p = pos_node[v]
            target = stop_node[v, 0]
            if p == target:
                kind = stop_kind[v, 0]
                a = pos_time[v]
                if leg_start[v] >= 0.0:
                    lg_v[n_lg], lg_t0[n_lg], lg_t1[n_lg] = v, leg_start[v], a
                    lg_from[n_lg], lg_to[n_lg], lg_load[n_lg], lg_dist[n_lg] = leg_from[v], p, load[v], leg_dist[v]
                    lg_reloc[n_lg] = kind == RELOCATE
                    n_lg += 1
                    leg_start[v] = -1.0
                    drive_clock[v] = np.nan
                if kind == PICKUP:
                    load[v] += 1
                elif kind == DROPOFF:
                    load[v] -= 1
                ev_v[n_ev], ev_r[n_ev], ev_k[n_ev], ev_t[n_ev], ev_n[n_ev], ev_l[n_ev] = (
                    v,
                    stop_req[v, 0],
                    kind,
                    a,
                    p,
                    load[v],
                )
                n_ev += 1
                pos_time[v] = a + _dwell(dwell_node[v], p, kind, dwell_base, dwell_pax)
                dwell_node[v] = _after_node(p, kind)
                m = n_stops[v]
                for k in range(m - 1):
                    stop_node[v, k] = stop_node[v, k + 1]
                    stop_kind[v, k] = stop_kind[v, k + 1]
                    stop_req[v, k] = stop_req[v, k + 1]
                stop_node[v, m - 1], stop_kind[v, m - 1], stop_req[v, m - 1] = -1, -1, -1
                n_stops[v] = m - 1
            else:
                if leg_start[v] < 0.0:
                    leg_start[v] = pos_time[v]
                    leg_from[v] = p
                    leg_dist[v] = 0.0
                    leg_reloc[v] = stop_kind[v, 0] == RELOCATE
                    if not leg_reloc[v]:
                        drive_clock[v] = pos_time[v]
                k = layer_of(leg_start[v], layer_start, layer_len, n_layers)  # the hour the leg departed in
                tt = layers[k]
                h = hop_layers[k, p, target]
                for k in range(csr_indptr[p], csr_indptr[p + 1]):
                    if csr_to[k] == h:
                        leg_dist[v] += csr_len[k]
                        break
                pos_time[v] += np.float64(tt[p, target]) - np.float64(tt[h, target])
                if h == target:
                    pos_time[v] += leg_overhead  # braking into the stop, as planned
                pos_node[v] = h
                dwell_node[v] = -1
    return n_ev, n_lg


class StaticBackend:
    """Moves the controller's fleet state directly; no copy of the truth exists elsewhere."""

    name = "static"

    def __init__(
        self, travel_times: TravelTimes | HourlyTravelTimes, params: ServiceParams, leg_overhead_s: float = 0.0
    ):
        self.travel_times = travel_times
        self.params = params
        self.stop_model = StopModel.at_nodes(travel_times.n_nodes, leg_overhead_s)
        self.keeps_plans_on_fixed_times = not isinstance(travel_times, HourlyTravelTimes)

    def start(self, fleet: FleetState, book: RequestBook, t0: float, t_end: float, rows: np.ndarray) -> None:
        self.fleet = fleet
        v = fleet.n_vehicles
        self._leg_start = np.full(v, -1.0)
        self._leg_from = np.full(v, -1, dtype=np.int32)
        self._leg_dist = np.zeros(v)
        self._leg_reloc = np.zeros(v, dtype=np.bool_)
        self._cut_legs: list[tuple] = []
        self._sync_hour(t0)

    def _sync_hour(self, t: float) -> None:
        if isinstance(self.travel_times, HourlyTravelTimes):
            self.travel_times.advance(t)

    def advance_to(self, t: float) -> StepReport:
        f, tt = self.fleet, self.travel_times
        size = int(f.n_stops.sum()) + 1
        ev = (
            np.empty(size, np.int32),
            np.empty(size, np.int64),
            np.empty(size, np.int8),
            np.empty(size),
            np.empty(size, np.int32),
            np.empty(size, np.int32),
        )
        lg = (
            np.empty(size, np.int32),
            np.empty(size),
            np.empty(size),
            np.empty(size, np.int32),
            np.empty(size, np.int32),
            np.empty(size, np.int32),
            np.empty(size),
            np.empty(size, np.bool_),
        )
        n_ev, n_lg = _advance(
            float(t),
            f.pos_node,
            f.pos_time,
            f.dwell_node,
            f.drive_clock_s,
            f.load,
            f.n_stops,
            f.stop_node,
            f.stop_kind,
            f.stop_req,
            tt.time_layers,
            tt.next_hop_layers,
            float(tt.layer_start_s),
            float(tt.layer_len_s),
            tt.csr_indptr,
            tt.csr_to,
            tt.csr_length_m,
            self.params.dwell_base_s,
            self.params.dwell_per_passenger_s,
            self.stop_model.leg_overhead_s,
            self._leg_start,
            self._leg_from,
            self._leg_dist,
            self._leg_reloc,
            *ev,
            *lg,
        )
        self._sync_hour(t)
        legs = [a[:n_lg] for a in lg]
        if self._cut_legs:
            cut = list(zip(*self._cut_legs))
            legs = [np.concatenate((a, np.asarray(c, dtype=a.dtype))) for a, c in zip(legs, cut)]
            self._cut_legs = []
        return StepReport(*(a[:n_ev] for a in ev), np.zeros(n_ev, dtype=bool), *legs)

    def dispatch(self, vehicles: np.ndarray, t: float) -> None:
        """The fleet state the controller edited is this simulator's state; only a relocation cut
        short by a match is booked: its drive so far ends at the node the vehicle reaches next."""
        f = self.fleet
        for v in vehicles.tolist():
            if self._leg_start[v] >= 0.0 and self._leg_reloc[v] and f.stop_kind[v, 0] != RELOCATE:
                self._cut_legs.append(
                    (
                        v,
                        self._leg_start[v],
                        f.pos_time[v],
                        self._leg_from[v],
                        f.pos_node[v],
                        f.load[v],
                        self._leg_dist[v],
                        True,
                    )
                )
                self._leg_start[v] = -1.0  # the next leg starts when it leaves that node
                self._leg_reloc[v] = False

    def describe(self, v: int) -> str:
        f = self.fleet
        return f"vehicle {v} at node {f.pos_node[v]} until t={f.pos_time[v]:.0f} s, next stop node {f.stop_node[v, 0]} ({f.n_stops[v]} stops)"

    def close(self) -> None:
        if isinstance(self.travel_times, HourlyTravelTimes):
            self.travel_times.release()  # before the run's tables are summarised and written

    def run_info(self) -> None:
        return None
