"""The SUMO backend: the controller's plans driven by libsumo taxis in a microscopic simulation.

How the taxi device is driven, and the decisions SUMO forced, are in ``docs/sumo.md``. In short:
a vehicle is a SUMO taxi ``v<index>`` (taxi device, dispatch algorithm ``traci``); a request is a
person ``p<request_id>`` with a taxi ride between the *stop links* of its origin and destination
nodes, added one controller step ahead; a new stop list becomes ``dispatchTaxi(taxi, reservations
in stop order)``; after each step the fleet state is rebuilt from SUMO (a pickup is done when SUMO
reports the reservation picked up, a drop-off when the reservation is gone), each act booked at the
arrival of the SUMO stop that performed it, every odometer metre in a leg
(:mod:`ridepool_sumo.audit` checks both). The link times are :mod:`.planning_times`', the jam rules
:mod:`.jams`', the set-up :mod:`.session`'s.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import libsumo
import numpy as np
import pandas as pd
from traci import constants as tc

from ridepool_sumo.audit import DIST_TOL_M, ODOMETER_FILE
from ridepool_sumo.calibration.store import Calibration, calibration_dir, require_calibration
from ridepool_sumo.core.params import ServiceParams
from ridepool_sumo.core.state import RELOCATE, FleetState, RequestBook
from ridepool_sumo.core.stops import StopModel
from ridepool_sumo.forecast.profile import TravelTimeProfile
from ridepool_sumo.network import TravelTimes
from ridepool_sumo.paths import shown_path
from ridepool_sumo.run_config import PLAN_TIMES
from ridepool_sumo.scenario import SumoScenario
from ridepool_sumo.sim.backend import RunInfo, StepReport
from ridepool_sumo.sim.sumo.books import LastAct, LegRecord
from ridepool_sumo.sim.sumo.jams import JamRelief
from ridepool_sumo.sim.sumo.planning_times import PlanningTimes, planning_profile
from ridepool_sumo.sim.sumo.session import TaxiInsertion, begin_of, close_edges, run_command, write_background
from ridepool_sumo.sim.sumo.statistics import traffic_statistics
from ridepool_sumo.sim.sumo.sync import SUBSCRIBED, StateSync
from ridepool_sumo.sim.sumo.taxi_state import at_stop, counts_a_pickup, describe_taxi
from ridepool_sumo.sumo_io.outputs import FCD_FILE, FCD_SUMO_FILE, fcd_to_parquet
from ridepool_sumo.traffic.gridlock import StallWatch
from ridepool_sumo.traffic.world import free_flow_hour


class SumoBackend(StateSync):
    name = "sumo"
    keeps_plans_on_fixed_times = False  # traffic moves the taxis, and planning times are refreshed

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
        calibration: Calibration | None = None,
        background_volumes: np.ndarray | None = None,
        profile: TravelTimeProfile | None = None,
        day: int = 0,
    ):
        """``profile``: what ``--tt profile`` and ``forecast`` plan with (default: the scenario's
        learned one); ``day``: the date's ordinal, which the background trips are drawn for."""
        if plan_times not in PLAN_TIMES:
            raise ValueError(f"plan_times must be one of {PLAN_TIMES}, got {plan_times!r}")
        self.scenario, self.params = scenario, params
        self.output_dir = Path(output_dir)
        self.plan_times, self.refresh_s, self.seed, self.day = plan_times, refresh_s, seed, day
        self.background = scenario.traffic == "background"
        # background traffic drives the clock hour's speeds (the daily ones on a net whose hours are alike)
        self.hourly_speeds = hourly_speeds or (self.background and free_flow_hour(scenario) is not None)
        self.calibration = calibration or require_calibration(scenario, hourly=self.hourly_speeds)
        self.background_volumes = background_volumes
        self.background_base: list[float] | None = (
            None  # the 24 base volumes a background run drove (before the factors)
        )
        self.background_trips = 0
        self.traffic_stats: dict = {}
        self.traci = libsumo
        net = scenario.planning_network
        self.edge_index = {e: k for k, e in enumerate(scenario.sumo_edge_ids)}
        self.stop_model = StopModel.on_stop_links(net, net.time_s, self.calibration.leg_overhead_s)
        self._stop_edge = self.stop_model.stop_edge
        self._stands_at = net.edge_from[self._stop_edge]  # per node: where a taxi at its stop is (a host's)
        self.times = PlanningTimes(
            self.traci,
            scenario,
            travel_times,
            self.stop_model,
            self.calibration,
            plan_times,
            refresh_s,
            self.hourly_speeds,
            profile if profile is not None else planning_profile(scenario, plan_times),
        )
        self.travel_times = self.times.planner_times  # what the controller plans with
        self.timings = {"stepping_s": 0.0, "sync_s": 0.0, "dispatch_s": 0.0, "refresh_s": 0.0, "persons_s": 0.0}
        self.dispatch_errors = 0
        self.dispatch_calls = 0
        self.out_of_order_stops = 0
        self.stale_stops_released = 0
        self.idle_drives = 0
        self.stops_resumed = 0
        self.taxis_held_at_last_stop = 0

    # -- life cycle -------------------------------------------------------------------------------
    def start(self, fleet: FleetState, book: RequestBook, t0: float, t_end: float, rows: np.ndarray) -> None:
        traci, sc = self.traci, self.scenario
        self.fleet, self.book, self.rows = fleet, book, rows
        self._window = (t0, t_end)
        self.output_dir.mkdir(parents=True, exist_ok=True)
        begin = begin_of(sc, t0)
        routes = None
        if self.background:
            trips = write_background(
                sc, self.background_volumes, begin, t0, t_end, self.output_dir, self.seed, self.day
            )
            self.background_base, self.background_trips, routes = trips.base_volumes, trips.count, trips.path
        traci.start(run_command(sc, self.output_dir, begin, t0, self.seed, routes, self.times.live_edgedata(t0)))
        close_edges(traci, sc)
        seats = traci.vehicletype.getPersonCapacity("taxi")
        if seats != self.params.capacity:
            traci.close()
            raise ValueError(
                f"{sc.vtype_file}: the taxi vType seats {seats} persons, the service capacity is "
                f"{self.params.capacity}; make them equal"
            )
        self.times.start(t0, t_end, fleet.n_vehicles)
        TaxiInsertion(traci, sc).insert_fleet(fleet.pos_node)
        self.jams = JamRelief(traci, self.background, t_end)
        self._next_person = 0
        self.reservation: dict[int, str] = {}  # request row -> SUMO reservation id
        self._reserved = np.zeros(len(book), np.bool_)  # the rows in it
        self._person_row: dict[str, int] = {}
        n = fleet.n_vehicles
        self._leg_t = np.full(n, np.nan)
        self._leg_from = np.full(n, -1, dtype=np.int32)
        self._leg_odo = np.zeros(n)
        self._stalls = StallWatch(n)
        self._idle_since = np.full(n, t0)
        self._last_act: dict[int, LastAct] = {}
        self._waiting: set[int] = set()  # rows of persons added to SUMO and not yet delivered
        self._relocating: dict[int, bool] = {}
        self._cut_legs: list[LegRecord] = []
        self._served_now: set[int] = set()
        self._add_persons_until(t0 + self.params.step_s)
        traci.simulationStep(t0)
        inserted = sum(1 for vid in traci.vehicle.getIDList() if vid.startswith("v"))
        if inserted != n:
            raise RuntimeError(f"SUMO inserted {inserted} of {n} taxis by t={t0:.0f} s")
        for v in range(n):
            traci.vehicle.subscribe(f"v{v}", SUBSCRIBED)
        self._sync(t0)
        self._odometer_start = self._odometers()
        self._leg_odo[:] = self._odometer_start

    def _odometers(self) -> np.ndarray:
        """Each taxi's odometer (NaN for one no longer in SUMO: a run that fails on it keeps its books)."""
        present = set(self.traci.vehicle.getIDList())
        return np.array(
            [
                self.traci.vehicle.getDistance(f"v{v}") if f"v{v}" in present else np.nan
                for v in range(self.fleet.n_vehicles)
            ]
        )

    def _gone_taxis(self) -> list[int]:
        present = set(self.traci.vehicle.getIDList())
        return [v for v in range(self.fleet.n_vehicles) if f"v{v}" not in present]

    def _add_persons_until(self, horizon: float) -> None:
        """Register the requests submitted up to ``horizon`` as SUMO persons with a taxi ride."""
        t0 = time.perf_counter()
        traci, book, sc = self.traci, self.book, self.scenario
        now = traci.simulation.getTime()
        while self._next_person < len(self.rows) and book.t_submit[self.rows[self._next_person]] <= horizon:
            r = int(self.rows[self._next_person])
            self._next_person += 1
            o, d = int(book.origin[r]), int(book.dest[r])
            pid = f"p{book.request_id[r]}"
            depart = max(now + sc.step_length, math.floor(book.t_submit[r]) - 1.0)
            traci.person.add(pid, sc.sumo_edge_ids[self._stop_edge[o]], self._stop_pos(o), depart=depart)
            ride = traci.TraCIStage(
                tc.STAGE_DRIVING, "", "taxi", "", [sc.sumo_edge_ids[self._stop_edge[d]]], arrivalPos=self._stop_pos(d)
            )
            traci.person.appendStage(pid, ride)
            self._person_row[pid] = r
            self._waiting.add(r)
        self.timings["persons_s"] += time.perf_counter() - t0

    def _stop_pos(self, node: int) -> float:
        return float(self.stop_model.stop_pos_m[node])

    def advance_to(self, t: float) -> StepReport:
        self._add_persons_until(t + self.params.step_s)
        t0 = time.perf_counter()
        try:
            self.traci.simulationStep(t)
        except self.traci.TraCIException:
            gone = self._gone_taxis()
            if gone:  # SUMO's taxi device trips over a taxi that left: name it instead
                self._lost_taxi(gone[0], t)
            raise
        t1 = time.perf_counter()
        self.timings["stepping_s"] += t1 - t0
        self.times.set_speeds(t)
        report = self._sync(t)
        self.jams.after_step(t, self._unmerged, self._gridlocked)
        t2 = time.perf_counter()
        self.timings["sync_s"] += t2 - t1
        self.times.refresh(t)
        self.timings["refresh_s"] += time.perf_counter() - t2
        return report

    def dispatch(self, vehicles: np.ndarray, t: float) -> None:
        t0 = time.perf_counter()
        f = self.fleet
        for v in vehicles.tolist():
            self.times.forget_drive(v)  # a new plan is a new SUMO route
            if self._relocating.pop(v, False) and not (f.n_stops[v] == 1 and f.stop_kind[v, 0] == RELOCATE):
                # a match cut the relocation short: book its drive so far
                odo = self.traci.vehicle.getDistance(f"v{v}")
                drove = odo - self._leg_odo[v]
                self._cut_legs.append(
                    LegRecord(v, self._leg_t[v], t, self._leg_from[v], int(f.pos_node[v]), int(f.load[v]), drove, True)
                )
                self._leg_t[v], self._leg_from[v], self._leg_odo[v] = t, f.pos_node[v], odo
            if np.isnan(self._leg_t[v]):  # an idle taxi sets off now
                self._book_idle_drive(v, t)
                self._leg_t[v], self._leg_from[v] = t, f.pos_node[v]
            self._waiting.update(int(r) for r in f.stop_req[v, : f.n_stops[v]].tolist() if r >= 0)
            self._send_plan(v, t)
        self.timings["dispatch_s"] += time.perf_counter() - t0

    def _book_idle_drive(self, v: int, t: float) -> None:
        """Driving an idle taxi did since its last stop (none is expected: idle taxis stay parked at
        their last stop) is booked as a leg, so that every metre is in the books."""
        odo = self.traci.vehicle.getDistance(f"v{v}")
        if odo - self._leg_odo[v] > DIST_TOL_M:
            f, drove = self.fleet, odo - self._leg_odo[v]
            self._cut_legs.append(
                LegRecord(
                    v, self._idle_since[v], t, self._leg_from[v], int(f.pos_node[v]), int(f.load[v]), drove, False
                )
            )
            self.idle_drives += 1
        self._leg_odo[v] = odo

    def _send_plan(self, v: int, t: float) -> None:
        f = self.fleet
        if f.n_stops[v] == 1 and f.stop_kind[v, 0] == RELOCATE:
            self._relocate(v, int(f.stop_node[v, 0]))
            self._relocating[v] = True
            return
        traci, vid = self.traci, f"v{v}"
        sequence = [self.reservation[int(r)] for r in f.stop_req[v, : f.n_stops[v]].tolist()]
        current = traci.vehicle.getStops(vid, 1) if at_stop(traci, vid) else ()
        self.dispatch_calls += 1
        try:
            traci.vehicle.dispatchTaxi(vid, sequence)
        except traci.TraCIException as exc:
            self.dispatch_errors += 1
            raise RuntimeError(f"SUMO refused the plan of taxi v{v} at t={t}: {sequence}: {exc}") from exc
        if len(set(sequence)) == len(sequence) and counts_a_pickup(traci, vid):
            self._wait_at_last_stop(vid)
        if current and self._release_if_done(v, traci.vehicle.getStops(vid, 1)):
            return
        if current and current[0].arrival >= 0 and current[0].actType.startswith(("pickup", "dropOff")):
            # SUMO re-dispatch aborts every stop, the one the taxi stands at too, and starts it anew
            # at the same place: keep its end where it was, as planned (else the dwell restarts)
            new = traci.vehicle.getStops(vid, 1)
            if new and new[0].lane == current[0].lane and abs(new[0].endPos - current[0].endPos) < 0.5:
                # a reached stop's duration is what remains of it
                traci.vehicle.setStopParameter(vid, 0, "duration", f"{max(current[0].duration, 0.0):.1f}")
                self.stops_resumed += 1

    def _wait_at_last_stop(self, vid: str) -> None:
        """A plan of passengers aboard only (each reservation once), sent to a taxi SUMO still counts
        as on its way to a pickup (:func:`~.taxi_state.counts_a_pickup`): SUMO would end its last
        drop-off stop and let it drive to its route's end, off the network. Its last stop is made
        to wait for a passenger, as SUMO's idling stop of an empty taxi does (a taxi that stands
        at it is sent on by its next plan: :meth:`_release_if_done`)."""
        stops = self.traci.vehicle.getStops(vid)
        if stops:
            self.traci.vehicle.setStopParameter(vid, len(stops) - 1, "triggered", "person")
            self.taxis_held_at_last_stop += 1

    def _relocate(self, v: int, node: int) -> None:
        """Send an idle taxi to a node's stop link: a parking stop of 0 s that it then idles at.

        (``changeTarget`` alone does not move an idling taxi: its idling stop is renewed in place.)
        """
        traci, vid = self.traci, f"v{v}"
        self.times.forget_drive(v)
        edge = int(self._stop_edge[node])
        args = (self.scenario.sumo_edge_ids[edge], self._stop_pos(node), self.scenario.stop_lane(edge), 0.0)
        if at_stop(traci, vid):
            traci.vehicle.insertStop(vid, 1, *args, flags=tc.STOP_PARKING)
            traci.vehicle.resume(vid)
        else:
            traci.vehicle.insertStop(vid, 0, *args, flags=tc.STOP_PARKING)

    def describe(self, v: int) -> str:
        requests = [
            int(self.book.request_id[r]) for r in self.fleet.stop_req[v, : self.fleet.n_stops[v]].tolist() if r >= 0
        ]
        return describe_taxi(self.traci, v, int(self.fleet.n_stops[v]), requests, self._stalls)

    def close(self) -> None:
        self.times.close()
        # a taxi's last drop-off stop turns into its idling stop and would never reach the stop
        # output: end every open stop so SUMO writes it
        traci = self.traci
        odometers = {
            "vehicle": np.arange(self.fleet.n_vehicles),
            "start_m": self._odometer_start,
            "end_m": self._odometers(),
        }
        pd.DataFrame(odometers).to_csv(self.output_dir / ODOMETER_FILE, index=False)
        for vid in traci.vehicle.getIDList():
            if at_stop(traci, vid):
                traci.vehicle.resume(vid)
        try:
            traci.simulationStep(traci.simulation.getTime() + self.scenario.step_length)
        except traci.TraCIException:
            if not self._gone_taxis():  # a run failing on a lost taxi still writes what it has
                raise
        finally:
            traci.close()
        relief = {f"gridlock_{k}": n for k, n in dataclasses.asdict(self.jams.counts).items()}
        self.traffic_stats = {**traffic_statistics(self.output_dir, self._window), **relief}
        if self.background:
            self.traffic_stats["background_dropped"] = dataclasses.asdict(self.jams.drained)
        fcd = self.output_dir / FCD_SUMO_FILE
        if fcd.is_file():
            fcd_to_parquet(fcd, self.output_dir / FCD_FILE)
            fcd.unlink()

    def run_info(self) -> RunInfo:
        sc = self.scenario
        manifest = {
            "net_file": str(sc.net_file),
            "version": str(libsumo.getVersion()),
            "dispatch_errors": self.dispatch_errors,
            "dispatch_calls": self.dispatch_calls,
            "out_of_order_stops": self.out_of_order_stops,
            "stale_stops_released": self.stale_stops_released,
            "idle_drives": self.idle_drives,
            "stops_resumed_after_redispatch": self.stops_resumed,
            "taxis_held_at_last_stop": self.taxis_held_at_last_stop,
            "calibration": self.calibration.key,
            "calibration_folder": shown_path(calibration_dir(sc)),
            "leg_overhead_calibrated_s": self.calibration.leg_overhead_s,
            "leg_overhead_final_s": self.stop_model.leg_overhead_s,
            "scenario": sc.name,
            "traffic": sc.traffic,
            "mesosim": sc.mesosim,
            "background_trips": self.background_trips,
            "background_volumes": self.background_base,
            "background_factors": sc.background.hour_factors() if sc.background else None,
            "closed_edges": [int(sc.network.edge_id[e]) for e in sc.closed_edges],
            "planning": self.times.provenance(),
        }
        return RunInfo(manifest, dict(self.timings), dict(self.traffic_stats))
