"""The SUMO backend's state sync: after each step, what SUMO served is booked (stops and legs
at SUMO's own stop times) and the fleet state is rebuilt from one subscription read."""

from __future__ import annotations

import math

import numpy as np
from traci import constants as tc

from ridepool_sumo.audit import DIST_TOL_M
from ridepool_sumo.core.state import DROPOFF, PICKUP, REJECTED, RELOCATE
from ridepool_sumo.sim.backend import StepReport
from ridepool_sumo.sim.sumo.books import LastAct, LegRecord, StopRecord, act_stop, booking_order, step_report
from ridepool_sumo.sim.sumo.taxi_state import (
    RESERVATION_PICKED_UP,
    STOPPED,
    at_stop,
    is_stale,
    planned_persons,
)
from ridepool_sumo.traffic.gridlock import MERGE_S

NUMBERS = (tc.VAR_LANEPOSITION, tc.VAR_STOPSTATE, tc.VAR_ROUTE_INDEX, tc.VAR_WAITING_TIME, tc.VAR_DISTANCE)
SUBSCRIBED = (tc.VAR_ROAD_ID, *NUMBERS)
"""What the state sync reads of every taxi every step, in one subscription: its road and numbers."""


class StateSync:
    """The sync half of :class:`~ridepool_sumo.sim.sumo.backend.SumoBackend` (its state: the fleet,
    the request book, the leg marks and the SUMO handle)."""

    # -- state synchronisation ----------------------------------------------------------------------
    def _sync(self, t: float) -> StepReport:
        f = self.fleet
        state = self._reservation_states()
        self._remove_rejected()
        stops: list[StopRecord] = []
        legs: list[LegRecord] = []
        with_stops = np.flatnonzero(f.n_stops)
        relocating = (f.n_stops[with_stops] == 1) & (f.stop_kind[with_stops, 0] == RELOCATE)
        planned = np.arange(f.stop_req.shape[1]) < f.n_stops[with_stops, None]
        rows = np.where(planned, f.stop_req[with_stops], 0)
        gone = (state[rows] == 0) & self._reserved[rows]  # delivered: SUMO forgets the reservation
        picked = (f.stop_kind[with_stops] == PICKUP) & (state[rows] == RESERVATION_PICKED_UP)
        done = planned & (gone | picked) & ~relocating[:, None]
        for i in np.flatnonzero(relocating | done.any(axis=1)).tolist():  # in taxi order, as booked
            v = int(with_stops[i])
            if relocating[i]:
                self._check_relocation(v, t, stops, legs)
            else:
                self._book_served(v, np.flatnonzero(done[i]).tolist(), t, stops, legs)
        self._update_positions(t)
        legs, self._cut_legs = self._cut_legs + legs, []
        return step_report(stops, legs)

    def _reservation_states(self) -> np.ndarray:
        """Each request row's SUMO reservation state now (0: none, or no longer: delivered); a
        reservation seen for the first time is remembered by its id (the plans name it)."""
        state = np.zeros(len(self.book), np.int8)
        for res in self.traci.person.getTaxiReservations(0):
            row = self._person_row.get(res.persons[0])
            if row is not None:
                state[row] = res.state
                if not self._reserved[row]:
                    self.reservation[row], self._reserved[row] = res.id, True
        return state

    def _check_relocation(self, v: int, t: float, stops: list[StopRecord], legs: list[LegRecord]) -> None:
        """A relocation is done once the taxi stands on the target node's stop link."""
        traci, f, vid = self.traci, self.fleet, f"v{v}"
        node = int(f.stop_node[v, 0])
        if traci.vehicle.getRoadID(vid) != self.scenario.sumo_edge_ids[self._stop_edge[node]] or not at_stop(
            traci, vid
        ):
            return
        current = traci.vehicle.getStops(vid, 1)
        arrival = current[0].arrival if current and current[0].arrival >= 0 else t
        odo = traci.vehicle.getDistance(vid)
        here = int(self._stands_at[node])
        legs.append(
            LegRecord(v, self._leg_t[v], arrival, self._leg_from[v], here, int(f.load[v]), odo - self._leg_odo[v], True)
        )
        stops.append(StopRecord(v, -1, RELOCATE, arrival, node, int(f.load[v]), False))
        f.stop_node[v, 0], f.stop_kind[v, 0], f.stop_req[v, 0] = -1, -1, -1
        f.n_stops[v] = 0
        self._leg_t[v], self._leg_from[v], self._leg_odo[v], self._idle_since[v] = math.nan, here, odo, arrival
        self._last_act.pop(v, None)
        self._relocating.pop(v, None)
        self._served_now.add(v)

    def _remove_rejected(self) -> None:
        """Persons of rejected requests leave SUMO (else they would wait there forever)."""
        rejected = [r for r in self._waiting if self.book.state[r] == REJECTED]
        for r in rejected:
            self.traci.person.remove(f"p{self.book.request_id[r]}")
            self._waiting.discard(r)

    def _book_served(self, v: int, done: list[int], t: float, stops: list[StopRecord], legs: list[LegRecord]) -> None:
        """Take the served plan positions ``done`` off taxi v's plan, with SUMO's stop times.

        An act is booked at the arrival of the SUMO stop that performed it: the latest stop with
        that act (SUMO ends a stop when a re-dispatch reaches it mid-dwell and starts another at the
        same place, and a taxi may pass a stop's position once without serving it). SUMO lets a
        waiting passenger board early when their taxi stops on the link where they wait (for
        another passenger); such stops are served out of plan order: they are booked with the
        arrival of that earlier stop, flagged, and the taxi is re-dispatched without the stale stop.
        The acts are booked in time order (:func:`booking_order`). A leg ends at every stop the
        taxi drove to (consecutive acts of one SUMO stop share it) and began when the previous stop
        ended.
        """
        traci, f, book = self.traci, self.fleet, self.book
        vid = f"v{v}"
        history = list(traci.vehicle.getStops(vid, -(len(done) + 6))) + list(traci.vehicle.getStops(vid, 1))
        self._served_now.add(v)
        odo = traci.vehicle.getDistance(vid)
        out_of_order = done != list(range(len(done)))
        acts = []
        for rank, k in enumerate(done):
            r, kind, node = int(f.stop_req[v, k]), int(f.stop_kind[v, k]), int(f.stop_node[v, k])
            key = ("pickup" if kind == PICKUP else "dropOff", f"p{book.request_id[r]}")
            edge = self.scenario.sumo_edge_ids[self._stop_edge[node]]
            acts.append((rank, k, r, kind, node, key, edge, act_stop(history, key, edge, t)[0]))
        order = booking_order([a[7] for a in acts], [a[3] for a in acts], [a[2] for a in acts])
        for rank, k, r, kind, node, key, edge, arrival in (acts[i] for i in order):
            prev = self._last_act.get(v)
            drove = odo - self._leg_odo[v]
            prev_end = act_stop(history, prev.key, prev.edge, math.nan)[1] if prev else math.nan
            same_place = (
                prev is not None
                and prev.edge == edge
                and (arrival == prev.arrival_s or arrival <= prev_end + self.scenario.step_length)
            )
            here = int(self._stands_at[node])  # legs run between where taxis stand (a stop's host)
            if not same_place and (drove > DIST_TOL_M or here != self._leg_from[v]):
                # drove to another SUMO stop (not: a second act of one stop, or of the stop SUMO restarted there)
                start = min(self._leg_t[v] if math.isnan(prev_end) else prev_end, arrival)
                legs.append(LegRecord(v, start, arrival, self._leg_from[v], here, int(f.load[v]), drove, False))
                self.times.observe_leg(start, arrival, int(self._leg_from[v]), node)
                self._leg_odo[v] = odo
            f.load[v] += 1 if kind == PICKUP else -1
            stops.append(
                StopRecord(v, r, kind, arrival, node, int(f.load[v]), k != rank)
            )  # a stop planned earlier is still open
            self._leg_t[v], self._last_act[v], self._leg_from[v] = arrival, LastAct(key, edge, arrival), here
            if kind == DROPOFF:
                self._waiting.discard(r)
        n = int(f.n_stops[v])
        keep = [k for k in range(n) if k not in set(done)]
        for arr in (f.stop_node, f.stop_kind, f.stop_req):
            arr[v, : len(keep)] = arr[v, keep]
            arr[v, len(keep) : n] = -1
        f.n_stops[v] = len(keep)
        if f.n_stops[v] == 0:
            self._leg_t[v], self._idle_since[v] = math.nan, t
            self._last_act.pop(v, None)
        if out_of_order:
            self.out_of_order_stops += len(done)
            self._send_plan(v, t)

    def _update_positions(self, t: float) -> None:
        """Positions of all taxis from one subscription read (road, lane position, stop state, route
        index), nodes by :meth:`StopModel.position_nodes` for the whole fleet at once."""
        traci, f, net = self.traci, self.fleet, self.scenario.network
        results = traci.vehicle.getAllSubscriptionResults()
        if len(results) < f.n_vehicles:  # every taxi was inserted at the start: one is gone
            self._lost_taxi(self._gone_taxis()[0], t)
        vids = [f"v{v}" for v in range(f.n_vehicles)]
        rows = [results[vid] for vid in vids]
        edge = np.fromiter((self.edge_index.get(r[tc.VAR_ROAD_ID], -1) for r in rows), np.int64, len(rows))
        lane_pos, stop_state, route_index, waiting, odometer = np.array(
            [[r[k] for k in NUMBERS] for r in rows], dtype=np.float64
        ).T
        stopped = (stop_state.astype(np.int64) & STOPPED) != 0
        on_net = edge >= 0  # between edges (cannot happen without internal links)
        node = np.full(f.n_vehicles, -1, dtype=np.int64)
        node[on_net] = self.stop_model.position_nodes(net, edge[on_net], lane_pos[on_net])
        e = np.maximum(edge, 0)
        at_stop_link = on_net & (node == net.edge_from[e])
        rest = np.where(on_net, np.maximum(0.0, 1.0 - lane_pos / net.length_m[e]) * self.times.edge_time[e], 0.0)
        self._gridlocked = self._stalls.stalled(on_net & ~stopped, odometer, t)
        self._unmerged = np.flatnonzero(
            on_net & stopped & (waiting >= MERGE_S)
        )  # a parked taxi waits only once its stop has ended
        moving = np.flatnonzero(on_net & ~stopped)
        f.pos_node[moving], f.dwell_node[moving] = node[moving], -1
        f.pos_time[moving] = np.where(at_stop_link[moving], t, t + rest[moving])
        parked = np.flatnonzero(on_net & stopped)
        self.times.forget_drive(parked)
        remaining = np.zeros(len(parked))  # an idle taxi parked at its last stop can leave now
        for i in np.flatnonzero(f.n_stops[parked]).tolist():
            v = int(parked[i])
            nxt = traci.vehicle.getStops(vids[v], 1)
            if self._release_if_done(v, nxt):
                nxt = traci.vehicle.getStops(vids[v], 1)
            if nxt and nxt[0].arrival >= 0:  # a reached stop reports what remains
                remaining[i] = max(nxt[0].duration, 0.0)
        here = at_stop_link[parked]  # standing at the stop of its node
        f.pos_node[parked] = node[parked]
        f.pos_time[parked] = t + remaining + np.where(here, 0.0, rest[parked])
        f.dwell_node[parked] = np.where(here, node[parked], -1)
        if self.times.measures_drives:
            served = np.zeros(f.n_vehicles, np.bool_)
            served[list(self._served_now)] = True
            self.times.observe_drives(moving, vids, edge, lane_pos, route_index.astype(np.int64), t, served)
        self._served_now.clear()

    def _release_if_done(self, v: int, current) -> bool:
        """End taxi v's ``current`` stop (``getStops(v, 1)``) if its time is up and none of its
        persons is in v's plan (:func:`~.taxi_state.is_stale`)."""
        if not (current and current[0].arrival >= 0 and current[0].duration <= 0):
            return False
        f = self.fleet
        if not is_stale(current[0].actType, planned_persons(self.book.request_id, f.stop_req[v, : f.n_stops[v]])):
            return False
        self.traci.vehicle.resume(f"v{v}")
        self.stale_stops_released += 1
        return True

    def _lost_taxi(self, v: int, t: float) -> None:
        """A taxi that left the network (a relief or SUMO took it off): the run cannot keep its
        plan, so it fails here, naming the taxi, the time and the stop it still had."""
        f = self.fleet
        if f.n_stops[v]:
            kind, r, node = int(f.stop_kind[v, 0]), int(f.stop_req[v, 0]), int(f.stop_node[v, 0])
            what = "relocation" if kind == RELOCATE else "pickup" if kind == PICKUP else "drop-off"
            stop = f"with {int(f.n_stops[v])} planned stops, the next the {what}"
            stop += f" of request {int(self.book.request_id[r])}" if r >= 0 else ""
            stop += f" at node {node}"
        else:
            stop = "idle, with no planned stop"
        raise RuntimeError(f"taxi v{v} left the SUMO network at t={t:.0f} s {stop}")
