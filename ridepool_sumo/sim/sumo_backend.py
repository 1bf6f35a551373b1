"""SUMO backend: the controller's plans driven by libsumo taxis through a microscopic simulation.

Mapping between the controller and SUMO:

- a vehicle is a SUMO taxi ``v<index>`` (taxi device, dispatch algorithm ``traci``), inserted on the
  longest incoming link of its start node; a request is a person ``p<request_id>`` with a taxi ride
  between the *stop links* of its origin and destination nodes: 25 m (at most half the link, room
  to brake) into the quickest link leaving the node. A stop near the start of an outgoing link can be reached from every direction, as the
  planner assumes for a node, and one link per node lets consecutive stops at a node merge into one
  SUMO stop. (Measured on a 5x5 grid: stops at the end of incoming links make taxis loop around
  blocks, +44 % vehicle km; stops on each passenger's own first link make a drop-off and a pickup
  at one node sit on different links, +70 %.) The price: a taxi leaves a stop along its stop link;
- a person is added one controller step ahead, departing at most 1 s before its submission time,
  so its reservation exists when the controller first sees the request;
- a new stop list becomes ``dispatchTaxi(taxi, reservations in stop order)`` (a waiting passenger
  appears twice, an onboard one once, as SUMO requires);
- after each step the fleet state is rebuilt from SUMO: a pickup is done when SUMO reports the
  reservation picked up, a drop-off when the reservation is gone (the person arrived); the event
  times are the arrival times of the taxi's stops (``getStops``), so they match SUMO's stop output;
  positions are the node at the end of the taxi's current edge and the time it gets there.

SUMO does not enforce taxi capacity; the controller does. A plan that SUMO's traffic makes late is
kept: the passenger is still served and the violation is counted (``late_pickups`` /
``late_dropoffs`` in the summary); the insertion search never delays an already-late stop further.

Congestion-aware planning (``plan_times="sumo"``): every ``refresh_s`` the current SUMO edge travel
times (clamped to [free-flow, 10 x free-flow] and smoothed with the previous measurement, because an
edge with a halted vehicle reports an unbounded time) feed an all-pairs rebuild, computed in a
worker process while SUMO keeps stepping and swapped in one refresh period later.
"""

from __future__ import annotations

import concurrent.futures
import logging
import math
import os
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import libsumo
import numpy as np
import pandas as pd

from ridepool_sumo.core.params import ServiceParams
from ridepool_sumo.core.state import DROPOFF, PICKUP, REJECTED, RELOCATE, FleetState, RequestBook
from ridepool_sumo.network import TravelTimes
from ridepool_sumo.network.travel_times import all_pairs_times_to_file
from ridepool_sumo.scenario import SumoScenario
from ridepool_sumo.sim.backend import StepReport

log = logging.getLogger(__name__)
WARMUP_S = 60.0
STOP_OFFSET_M = 25.0
"""Stops sit this far into a node's stop link (at most half of it): a taxi arriving at speed can brake."""
STALE_STOP_S = 300.0
"""No real stop lasts this long (dwell is 50 s + 10 s per passenger)."""
FCD_PERIOD_S = 30.0
MAX_CONGESTION_FACTOR = 10.0
SMOOTHING = 0.5
_STATE_PICKED_UP = 8
_RAM_DIR = "/dev/shm" if os.path.isdir("/dev/shm") and os.access("/dev/shm", os.W_OK) else tempfile.gettempdir()


class SumoBackend:
    name = "sumo"

    def __init__(
        self,
        scenario: SumoScenario,
        travel_times: TravelTimes,
        params: ServiceParams,
        output_dir: Path,
        plan_times: str = "sumo",
        refresh_s: float = 300.0,
        seed: int = 0,
        hourly_speeds: bool = False,
    ):
        if plan_times not in ("sumo", "static"):
            raise ValueError(f"plan_times must be 'sumo' or 'static', got {plan_times!r}")
        self.scenario = scenario
        self.travel_times = travel_times
        self.params = params
        self.output_dir = Path(output_dir)
        self.plan_times = plan_times
        self.refresh_s = refresh_s
        self.seed = seed
        self.hourly_speeds = hourly_speeds
        self.traci = libsumo
        net = scenario.network
        self.edge_index = {e: k for k, e in enumerate(scenario.sumo_edge_ids)}
        order = np.lexsort((net.time_s, net.edge_from))  # by node, quickest first
        first = np.r_[True, net.edge_from[order][1:] != net.edge_from[order][:-1]]
        self._exit_edge = np.full(net.n_nodes, -1, dtype=np.int64)
        self._exit_edge[net.edge_from[order][first]] = order[first]
        self._entry_edge = scenario.entry_edges()
        self.free_flow_s = net.time_s.copy()  # SUMO speed limits are length / link time
        self.timings = {"stepping_s": 0.0, "sync_s": 0.0, "dispatch_s": 0.0, "refresh_s": 0.0, "persons_s": 0.0}
        self.dispatch_errors = 0
        self.out_of_order_stops = 0
        self.stale_stops_released = 0

    # -- life cycle -------------------------------------------------------------------------------
    def start(self, fleet: FleetState, book: RequestBook, t0: float, t_end: float, rows: np.ndarray) -> None:
        traci, sc = self.traci, self.scenario
        self.fleet, self.book, self.rows = fleet, book, rows
        self.output_dir.mkdir(parents=True, exist_ok=True)
        out = self.output_dir
        cmd = [
            "sumo", "-n", str(sc.net_file), "-a", str(sc.vtype_file),
            "--begin", str(max(0.0, t0 - WARMUP_S)), "--step-length", str(sc.step_length), "--seed", str(self.seed),
            "--device.taxi.dispatch-algorithm", "traci", "--device.taxi.idle-algorithm", "stop",
            "--time-to-teleport", "-1", "--time-to-teleport.ride", "-1",
            "--no-step-log", "true", "--no-warnings", "true",
            "--fcd-output", str(out / "fcd.xml"), "--device.fcd.period", str(FCD_PERIOD_S), "--device.fcd.begin", str(t0),
            "--tripinfo-output", str(out / "tripinfo.xml"), "--stop-output", str(out / "stopinfo.xml"),
        ]  # fmt: skip
        traci.start(cmd)
        self._routes: set[str] = set()
        for v in range(fleet.n_vehicles):
            route = self._route_to(int(fleet.pos_node[v]))
            traci.vehicle.add(f"v{v}", route, typeID="taxi", depart="now", departPos="random_free", line="taxi")
        self._next_person = 0
        self.reservation: dict[int, str] = {}  # request row -> SUMO reservation id
        self._person_row: dict[str, int] = {}
        n = fleet.n_vehicles
        self._leg_t = np.full(n, np.nan)
        self._leg_from = np.full(n, -1, dtype=np.int32)
        self._leg_odo = np.zeros(n)
        self._last_stop: dict[int, tuple[str, str]] = {}
        self._waiting: set[int] = set()  # rows of persons added to SUMO and not yet delivered
        self._relocating: dict[int, bool] = {}
        self._cut_legs: list[tuple] = []
        self._edge_time = self.free_flow_s.copy()
        self._pending_refresh: concurrent.futures.Future | None = None
        self._pool = concurrent.futures.ProcessPoolExecutor(max_workers=1) if self.plan_times == "sumo" else None
        self._next_refresh = t0 + self.refresh_s
        self._planning_until = t_end
        self._hour: int | None = None
        self._add_persons_until(t0 + self.params.step_s)
        self.traci.simulationStep(t0)
        if len(traci.vehicle.getIDList()) != n:
            raise RuntimeError(f"SUMO inserted {len(traci.vehicle.getIDList())} of {n} taxis in {WARMUP_S:.0f} s")
        self._sync(t0)

    def _route_to(self, node: int) -> str:
        rid = f"n{node}"
        if rid not in self._routes:
            self.traci.route.add(rid, [self.scenario.sumo_edge_ids[self._entry_edge[node]]])
            self._routes.add(rid)
        return rid

    def _add_persons_until(self, horizon: float) -> None:
        """Register the requests submitted up to ``horizon`` as SUMO persons with a taxi ride."""
        t0 = time.perf_counter()
        traci, book, sc = self.traci, self.book, self.scenario
        now = traci.simulation.getTime()
        while self._next_person < len(self.rows) and book.t_submit[self.rows[self._next_person]] <= horizon:
            r = int(self.rows[self._next_person])
            self._next_person += 1
            o_edge, d_edge = int(self._exit_edge[book.origin[r]]), int(self._exit_edge[book.dest[r]])
            pid = f"p{book.request_id[r]}"
            depart = max(now + sc.step_length, math.floor(book.t_submit[r]) - 1.0)
            traci.person.add(pid, sc.sumo_edge_ids[o_edge], self._stop_pos(o_edge), depart=depart)
            stage = traci.TraCIStage(3, "", "taxi", "", [sc.sumo_edge_ids[d_edge]], arrivalPos=self._stop_pos(d_edge))
            traci.person.appendStage(pid, stage)
            self._person_row[pid] = r
            self._waiting.add(r)
        self.timings["persons_s"] += time.perf_counter() - t0

    def _stop_pos(self, edge: int) -> float:
        return min(STOP_OFFSET_M, 0.5 * float(self.scenario.network.length_m[edge]))

    def advance_to(self, t: float) -> StepReport:
        self._add_persons_until(t + self.params.step_s)
        t0 = time.perf_counter()
        self.traci.simulationStep(t)
        t1 = time.perf_counter()
        self.timings["stepping_s"] += t1 - t0
        self._set_hourly_speeds(t)
        report = self._sync(t)
        t2 = time.perf_counter()
        self.timings["sync_s"] += t2 - t1
        self._refresh_travel_times(t)
        self.timings["refresh_s"] += time.perf_counter() - t2
        return report

    def dispatch(self, vehicles: np.ndarray, t: float) -> None:
        t0 = time.perf_counter()
        f = self.fleet
        for v in vehicles.tolist():
            if self._relocating.pop(v, False) and not (f.n_stops[v] == 1 and f.stop_kind[v, 0] == RELOCATE):
                # a match cut the relocation short: book its drive so far
                odo = self.traci.vehicle.getDistance(f"v{v}")
                self._cut_legs.append((v, self._leg_t[v], t, self._leg_from[v], int(f.pos_node[v]), int(f.load[v]), odo - self._leg_odo[v], True))
                self._leg_t[v], self._leg_from[v], self._leg_odo[v] = t, f.pos_node[v], odo
            if np.isnan(self._leg_t[v]):
                self._leg_t[v], self._leg_from[v] = t, f.pos_node[v]
                self._leg_odo[v] = self.traci.vehicle.getDistance(f"v{v}")
            self._waiting.update(int(r) for r in f.stop_req[v, : f.n_stops[v]].tolist() if r >= 0)
            self._send_plan(v, t)
        self.timings["dispatch_s"] += time.perf_counter() - t0

    def _send_plan(self, v: int, t: float) -> None:
        f = self.fleet
        if f.n_stops[v] == 1 and f.stop_kind[v, 0] == RELOCATE:
            self._relocate(v, int(f.stop_node[v, 0]))
            self._relocating[v] = True
            return
        sequence = [self.reservation[int(r)] for r in f.stop_req[v, : f.n_stops[v]].tolist()]
        try:
            self.traci.vehicle.dispatchTaxi(f"v{v}", sequence)
        except self.traci.TraCIException as exc:
            self.dispatch_errors += 1
            raise RuntimeError(f"SUMO refused the plan of taxi v{v} at t={t}: {sequence}: {exc}") from exc

    def _relocate(self, v: int, node: int) -> None:
        """Send an idle taxi to a node's stop link: a parking stop of 0 s that it then idles at.

        (``changeTarget`` alone does not move an idling taxi: its idling stop is renewed in place.)
        """
        traci, vid = self.traci, f"v{v}"
        edge = int(self._exit_edge[node])
        args = (self.scenario.sumo_edge_ids[edge], self._stop_pos(edge), 0, 0.0)
        if traci.vehicle.getStopState(vid) & 1:
            traci.vehicle.insertStop(vid, 1, *args, flags=1)
            traci.vehicle.resume(vid)
        else:
            traci.vehicle.insertStop(vid, 0, *args, flags=1)

    def close(self) -> None:
        if self._pool is not None:
            if self._pending_refresh is not None and not self._pending_refresh.cancel():
                os.remove(self._pending_refresh.result())  # a rebuild nobody will use
            self._pool.shutdown(wait=False, cancel_futures=True)
        # a taxi's last drop-off stop turns into its idling stop and would never reach the stop
        # output: end every open stop so SUMO writes it
        traci = self.traci
        for vid in traci.vehicle.getIDList():
            if traci.vehicle.getStopState(vid) & 1:
                traci.vehicle.resume(vid)
        traci.simulationStep(traci.simulation.getTime() + self.scenario.step_length)
        traci.close()
        fcd = self.output_dir / "fcd.xml"
        if fcd.is_file():
            fcd_to_parquet(fcd, self.output_dir / "fcd.parquet")
            fcd.unlink()

    # -- state synchronisation ----------------------------------------------------------------------
    def _sync(self, t: float) -> StepReport:
        traci, f, book = self.traci, self.fleet, self.book
        state: dict[str, int] = {}
        for res in traci.person.getTaxiReservations(0):
            pid = res.persons[0]
            state[pid] = res.state
            row = self._person_row.get(pid)
            if row is not None and row not in self.reservation:
                self.reservation[row] = res.id
        self._remove_rejected()
        stops, legs = [], []
        for v in np.flatnonzero(f.n_stops).tolist():
            if f.n_stops[v] == 1 and f.stop_kind[v, 0] == RELOCATE:
                self._check_relocation(v, t, stops, legs)
                continue
            done = []
            for k in range(int(f.n_stops[v])):
                r, kind = int(f.stop_req[v, k]), int(f.stop_kind[v, k])
                st = state.get(f"p{book.request_id[r]}")
                gone = st is None and r in self.reservation  # delivered: SUMO forgets the reservation
                if gone or (kind == PICKUP and st == _STATE_PICKED_UP):
                    done.append(k)
            if done:
                self._book_served(v, done, t, stops, legs)
        self._update_positions(t)
        legs, self._cut_legs = self._cut_legs + legs, []
        return _report(stops, legs)

    def _check_relocation(self, v: int, t: float, stops: list, legs: list) -> None:
        """A relocation is done once the taxi stands on the target node's stop link."""
        traci, f, vid = self.traci, self.fleet, f"v{v}"
        node = int(f.stop_node[v, 0])
        if traci.vehicle.getRoadID(vid) != self.scenario.sumo_edge_ids[self._exit_edge[node]] or not traci.vehicle.getStopState(vid) & 1:
            return
        current = traci.vehicle.getStops(vid, 1)
        arrival = current[0].arrival if current and current[0].arrival >= 0 else t
        odo = traci.vehicle.getDistance(vid)
        legs.append((v, self._leg_t[v], arrival, self._leg_from[v], node, int(f.load[v]), odo - self._leg_odo[v], True))
        stops.append((v, -1, RELOCATE, arrival, node, int(f.load[v]), False))
        f.stop_node[v, 0], f.stop_kind[v, 0], f.stop_req[v, 0] = -1, -1, -1
        f.n_stops[v] = 0
        self._leg_t[v] = math.nan
        self._last_stop.pop(v, None)
        self._relocating.pop(v, None)

    def _remove_rejected(self) -> None:
        """Persons of rejected requests leave SUMO (else they would wait there forever)."""
        rejected = [r for r in self._waiting if self.book.state[r] == REJECTED]
        for r in rejected:
            self.traci.person.remove(f"p{self.book.request_id[r]}")
            self._waiting.discard(r)

    def _book_served(self, v: int, done: list[int], t: float, stops: list, legs: list) -> None:
        """Take the served plan positions ``done`` off taxi v's plan, with SUMO's stop times.

        SUMO lets a waiting passenger board early when their taxi stops on the link where they wait
        (for another passenger); such stops are served out of plan order: they are booked with the
        arrival of that earlier stop, flagged, and the taxi is re-dispatched without the stale stop.
        """
        traci, f, book, net = self.traci, self.fleet, self.book, self.scenario.network
        vid = f"v{v}"
        history = list(traci.vehicle.getStops(vid, -(len(done) + 6))) + list(traci.vehicle.getStops(vid, 1))
        times = _stop_times(history)
        odo = traci.vehicle.getDistance(vid)
        out_of_order = done != list(range(len(done)))
        for rank, k in enumerate(done):
            r, kind, node = int(f.stop_req[v, k]), int(f.stop_kind[v, k]), int(f.stop_node[v, k])
            key = ("pickup" if kind == PICKUP else "dropOff", f"p{book.request_id[r]}")
            if key in times:
                arrival = times[key][0]
            else:  # boarded early at another stop on its waiting link: that stop's arrival
                edge = self.scenario.sumo_edge_ids[self._exit_edge[node]]
                on_link = [s.arrival for s in history if s.arrival >= 0 and s.lane.rsplit("_", 1)[0] == edge]
                arrival = max(on_link) if on_link else t
            # the leg began when the previous stop ended (known only once that stop is over)
            prev = self._last_stop.get(v)
            start = times.get(prev, (math.nan, math.nan))[1] if prev else math.nan
            start = self._leg_t[v] if math.isnan(start) else min(start, arrival)
            legs.append((v, start, arrival, self._leg_from[v], node, int(f.load[v]), odo - self._leg_odo[v], False))
            f.load[v] += 1 if kind == PICKUP else -1
            stops.append((v, r, kind, arrival, node, int(f.load[v]), k != rank))  # a stop planned earlier is still open
            self._leg_t[v], self._last_stop[v] = arrival, key
            self._leg_from[v], self._leg_odo[v] = node, odo
            if kind == DROPOFF:
                self._waiting.discard(r)
        n = int(f.n_stops[v])
        keep = [k for k in range(n) if k not in set(done)]
        for arr in (f.stop_node, f.stop_kind, f.stop_req):
            arr[v, : len(keep)] = arr[v, keep]
            arr[v, len(keep) : n] = -1
        f.n_stops[v] = len(keep)
        if f.n_stops[v] == 0:
            self._leg_t[v] = math.nan
            self._last_stop.pop(v, None)
        if out_of_order:
            self.out_of_order_stops += len(done)
            self._send_plan(v, t)

    def _update_positions(self, t: float) -> None:
        traci, f, net = self.traci, self.fleet, self.scenario.network
        for v in range(f.n_vehicles):
            vid = f"v{v}"
            e = self.edge_index.get(traci.vehicle.getRoadID(vid))
            if e is None:  # between edges (cannot happen without internal links) or not yet inserted
                continue
            node = int(net.edge_to[e])
            f.pos_node[v] = node
            if traci.vehicle.getStopState(vid) & 1:
                nxt = traci.vehicle.getStops(vid, 1)
                if nxt and 0 <= nxt[0].arrival < t - STALE_STOP_S and self._is_stale(v, nxt[0].actType):
                    if f.n_stops[v]:
                        traci.vehicle.resume(vid)
                    else:  # an idle taxi resumed at its route's end would leave the network: park it ahead
                        self._relocate(v, node)
                    self.stale_stops_released += 1
                remaining = nxt[0].duration if nxt and nxt[0].arrival >= 0 else 0.0
                f.pos_time[v] = t + max(remaining, 0.0) + (1.0 - traci.vehicle.getLanePosition(vid) / net.length_m[e]) * self._edge_time[e]
                f.dwell_node[v] = node if f.n_stops[v] and f.stop_node[v, 0] == node else -1
            else:
                frac = max(0.0, 1.0 - traci.vehicle.getLanePosition(vid) / net.length_m[e])
                f.pos_time[v] = t + frac * self._edge_time[e]
                f.dwell_node[v] = -1

    def _is_stale(self, v: int, act_type: str) -> bool:
        """A passenger stop none of whose persons is still in the taxi's plan.

        SUMO keeps a stop it has reached even when a re-dispatch no longer mentions its persons
        (a passenger who boarded early elsewhere, or was already delivered), and a taxi's last
        drop-off stop lingers while it is idle; such taxis wait there for good and gridlocked the
        streets behind them (seen: 50 taxis stuck for hours after a 2,000-taxi rebalancing hour,
        also when only taxis with a plan were released). Such a stop, once older than
        STALE_STOP_S, is ended; an idle taxi is parked on the stop link of the node ahead instead
        (resumed, it would reach the end of its route and leave the network, seen in a full day).
        """
        f = self.fleet
        persons = [a.split()[1] for a in act_type.split(",") if a.startswith(("pickup ", "dropOff "))]
        if not persons:
            return False  # idling or relocation stop
        planned = {f"p{self.book.request_id[r]}" for r in f.stop_req[v, : f.n_stops[v]].tolist() if r >= 0}
        return not planned.intersection(persons)

    # -- travel times -----------------------------------------------------------------------------
    def _measure_edge_times(self) -> np.ndarray:
        get = self.traci.edge.getTraveltime
        measured = np.array([get(e) for e in self.scenario.sumo_edge_ids])
        measured = np.clip(measured, self.free_flow_s, MAX_CONGESTION_FACTOR * self.free_flow_s)
        return SMOOTHING * measured + (1.0 - SMOOTHING) * self._edge_time

    def _refresh_travel_times(self, t: float) -> None:
        """Measure edge times every ``refresh_s``; the rebuild runs in a worker process while SUMO
        steps on, and is swapped in exactly one period later, when the next measurement is taken
        (waiting for it if it is not done), so runs stay reproducible whatever the machine's speed
        and the rebuild overlaps a whole period of SUMO stepping. After the window nothing is
        planned any more, so nothing is refreshed."""
        if self._pool is None:
            return
        if self._pending_refresh is not None and t >= self._swap_at - 1e-9:
            path = self._pending_refresh.result()
            self.travel_times.replace_times(np.load(path), self._pending_edge_times)
            os.remove(path)
            self._pending_refresh = None
            log.debug("t=%.0f: SUMO travel times swapped in", t)
        if t >= self._next_refresh and self._pending_refresh is None and t < self._planning_until:
            self._edge_time = self._measure_edge_times()
            self._pending_edge_times = self._edge_time.copy()
            net = self.scenario.network
            path = os.path.join(_RAM_DIR, f"ridepool-tt-{os.getpid()}-{int(t)}.npy")
            self._pending_refresh = self._pool.submit(all_pairs_times_to_file, net.n_nodes, net.edge_from, net.edge_to, self._pending_edge_times, path)
            self._swap_at = t + self.refresh_s
            self._next_refresh = t + self.refresh_s

    def _set_hourly_speeds(self, t: float) -> None:
        if not self.hourly_speeds:
            return
        hour = int(t // 3600) % 24
        if hour == self._hour:
            return
        net = self.scenario.network
        speeds = net.length_m / net.hourly_time_s(hour)
        for e, s in zip(self.scenario.sumo_edge_ids, speeds.tolist()):
            self.traci.edge.setMaxSpeed(e, s)
        self.free_flow_s = net.hourly_time_s(hour).copy()
        self._hour = hour


def _stop_times(stop_data) -> dict[tuple[str, str], tuple[float, float]]:
    """(act, person) -> (arrival, depart) of the earliest SUMO stop that performed it."""
    out: dict[tuple[str, str], tuple[float, float]] = {}
    for s in stop_data:
        if s.arrival < 0:
            continue
        depart = s.depart if s.depart >= 0 else math.nan
        for act in s.actType.split(","):
            parts = act.split()
            if len(parts) >= 2 and parts[0] in ("pickup", "dropOff"):
                key = (parts[0], parts[1])
                if key not in out:
                    out[key] = (s.arrival, depart)
    return out


def _report(stops: list, legs: list) -> StepReport:
    s = np.array(stops, dtype=float).reshape(-1, 7)
    g = np.array(legs, dtype=float).reshape(-1, 8)
    return StepReport(
        stop_vehicle=s[:, 0].astype(np.int32), stop_request=s[:, 1].astype(np.int64), stop_kind=s[:, 2].astype(np.int8),
        stop_time=s[:, 3], stop_node=s[:, 4].astype(np.int32), stop_load=s[:, 5].astype(np.int32), stop_out_of_order=s[:, 6].astype(bool),
        leg_vehicle=g[:, 0].astype(np.int32), leg_t_depart=g[:, 1], leg_t_arrive=g[:, 2], leg_from=g[:, 3].astype(np.int32),
        leg_to=g[:, 4].astype(np.int32), leg_load=g[:, 5].astype(np.int32), leg_dist_m=g[:, 6], leg_relocation=g[:, 7].astype(bool),
    )  # fmt: skip


def fcd_to_parquet(xml_file: Path, parquet_file: Path) -> pd.DataFrame:
    """SUMO FCD (vehicles only) as a table: t_s, vehicle, edge, pos_m, speed_mps, x, y."""
    rows = []
    t = 0.0
    for event, elem in ET.iterparse(xml_file, events=("start", "end")):
        if event == "start" and elem.tag == "timestep":
            t = float(elem.get("time"))
        elif event == "end" and elem.tag == "vehicle":
            lane = elem.get("lane", "")
            rows.append((t, int(elem.get("id")[1:]), lane.rsplit("_", 1)[0], float(elem.get("pos", "nan")), float(elem.get("speed")), float(elem.get("x")), float(elem.get("y"))))
            elem.clear()
        elif event == "end" and elem.tag == "timestep":
            elem.clear()
    df = pd.DataFrame(rows, columns=["t_s", "vehicle", "edge", "pos_m", "speed_mps", "x", "y"])
    df.to_parquet(parquet_file, index=False, compression="zstd")
    return df
