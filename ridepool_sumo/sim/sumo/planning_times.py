"""The link times of a SUMO run: the calibrated speeds SUMO drives with, and the times the planner
plans with and SUMO routes with, measured from what taxis realise.

Congestion-aware planning (``plan_times="sumo"``): every controller step, each taxi that drove the
whole step (no stop at either end, none served) adds what it realised to the edges it covered: the
step's seconds, shared among them by their planned times, against those planned times. Every
``refresh_s`` an edge's time becomes the mean realised time per traversal, with one prior
traversal at the calibrated target, so an edge nobody drove gets its target (what a lone taxi
realises), and the per-leg term becomes the mean extra time of the period's legs (prior: the
calibrated value); an edge keeps its time unless that moved it by more than 5 %, and only when some
edge moved does the all-pairs rebuild run, in a worker process while SUMO keeps stepping, swapped
in one refresh period later, with the targets of the hour it is swapped in.

Forecast planning (``plan_times`` in :data:`STACKED`): the planner reads a stack of layers, one
per profile slot over the next two hours (:mod:`ridepool_sumo.forecast.stack`): the data's hourly
times (``hourly``), the profile learned from earlier runs (``profile``), or every vehicle's last
period held (SUMO's live edgeData, :mod:`ridepool_sumo.forecast.live`), shrunk towards the profile
(``forecast``). The layers whose link times moved are rebuilt in the worker and swapped in one
period later, as above; SUMO routes, and the stop model plans stop links, with the layer of now.
The taxis' drives are measured only for ``sumo``; the legs (the per-leg term) in every mode but
``static``.
"""

from __future__ import annotations

import logging
import os
import tempfile

import numpy as np

from ridepool_sumo.calibration.store import Calibration
from ridepool_sumo.core.stops import StopModel
from ridepool_sumo.forecast.live import LiveEdgeData, live_edgedata_xml
from ridepool_sumo.forecast.profile import (
    TravelTimeProfile,
    has_profile,
    learn_command,
    load_profile,
    no_profile,
    profile_folder,
    shrunk_times,
)
from ridepool_sumo.forecast.stack import ForecastStack, forecast_edge_times
from ridepool_sumo.network import TravelTimes
from ridepool_sumo.processes import worker_pool
from ridepool_sumo.scenario import SumoScenario
from ridepool_sumo.sim.sumo.drives import Drives, RouteIndices
from ridepool_sumo.sim.sumo.rebuild import Rebuild
from ridepool_sumo.sim.sumo.stack_rebuild import StackRebuild
from ridepool_sumo.sumo_io.outputs import EdgeInterval

log = logging.getLogger(__name__)
MAX_CONGESTION_FACTOR = 10.0
MIN_CONGESTION_FACTOR = 0.8
LEG_PRIOR = 20
"""Legs' worth of weight of the calibrated per-leg term when it is re-estimated from the last period."""
REFRESH_DEADBAND = 0.05
"""Edge times that moved less than this (relative) are kept: no all-pairs rebuild for noise."""
STACKED = ("hourly", "profile", "forecast")
"""Planning-time modes that plan each leg with the layer of its departure time."""
_RAM_DIR = "/dev/shm" if os.path.isdir("/dev/shm") and os.access("/dev/shm", os.W_OK) else tempfile.gettempdir()


def planning_profile(scenario: SumoScenario, plan_times: str) -> TravelTimeProfile | None:
    """The profile a stacked mode plans with: the scenario's learned one, or (``hourly``, and
    ``forecast`` in a scenario that ships none, e.g. the imposed world, where SUMO drives the data's
    times) the data's hourly times."""
    if plan_times not in STACKED:
        return None
    folder = profile_folder(scenario.name)
    if plan_times == "hourly" or (plan_times == "forecast" and not has_profile(folder)):
        return no_profile(scenario.planning_network)
    return load_profile(folder, scenario.planning_network, learn_command(scenario.name))


class PlanningTimes:
    """The speeds set in SUMO and the edge times shared by the planner (stop model, all-pairs
    table) and SUMO's router, refreshed from the taxis' drives when ``plan_times == "sumo"``."""

    def __init__(
        self,
        traci,
        scenario: SumoScenario,
        travel_times: TravelTimes,
        stop_model: StopModel,
        calibration: Calibration,
        plan_times: str,
        refresh_s: float,
        hourly_speeds: bool,
        profile: TravelTimeProfile | None = None,
    ) -> None:
        """``travel_times``: the network's table; with a stacked mode, the planner reads
        :attr:`planner_times` (the stack of ``profile``) instead."""
        self.traci, self.scenario, self.travel_times = traci, scenario, travel_times
        self.profile = profile
        self.stack = ForecastStack.for_profile(travel_times, profile) if plan_times in STACKED else None
        self.planner_times = self.stack if self.stack is not None else travel_times
        self.tables_rebuilt = 0
        self._live: LiveEdgeData | None = None
        self.stop_model, self.calibration = stop_model, calibration
        self.plan_times, self.refresh_s = plan_times, refresh_s
        self.hourly_speeds = hourly_speeds
        self.edge_index = {e: k for k, e in enumerate(scenario.sumo_edge_ids)}

    def provenance(self) -> dict:
        """What the run planned with: the mode, the profile's sources, the tables rebuilt."""
        return {
            "plan_times": self.plan_times,
            "profile_sources": list(self.profile.sources) if self.profile is not None else None,
            "profile_sha256": self.profile.sha256 if self.profile is not None else None,
            "tables_rebuilt": self.tables_rebuilt,
        }

    @property
    def measures_drives(self) -> bool:
        """Whether the taxis' drives are measured: ``sumo``'s link times come from them."""
        return self.plan_times == "sumo"

    def start(self, t0: float, t_end: float, n_vehicles: int) -> None:
        """Speeds and planning times of time ``t0``, sent to SUMO; the measurement of the fleet's drives starts."""
        self.drives = Drives(n_vehicles)
        self._routes = RouteIndices(n_vehicles, self.edge_index)
        self._speeds_of: tuple | None = None  # (clock hour or None,) of the speeds set in SUMO
        self._routing_times: np.ndarray | None = None  # edge times SUMO routes with
        self.set_speeds(t0)
        self._pool = worker_pool(1) if self.plan_times != "static" else None
        if self.stack is not None:
            self._stack_rebuild(t0, None).install(self.stack)
            self.edge_time = self.stack.layer_edge_times[0]
        else:
            self.edge_time = self._targets_at(t0).copy()
            if self.hourly_speeds and self.plan_times == "sumo":
                self.travel_times.refresh(self.edge_time)
        self._set_planning_times(self.edge_time)
        n_edges = self.scenario.network.n_edges
        self._seen_real, self._seen_planned = np.zeros(n_edges), np.zeros(n_edges)
        self._leg_extra_s, self._legs_seen = 0.0, 0
        self._pending_refresh: Rebuild | StackRebuild | None = None
        self._next_refresh = t0 + self.refresh_s
        self._planning_until = t_end

    def close(self) -> None:
        if self._live is not None and self._live.path.is_file():
            self._live.path.unlink()
        if self._pool is not None:
            if self._pending_refresh is not None:
                self._pending_refresh.discard()
            self._pool.shutdown(wait=False, cancel_futures=True)

    # -- measurement ------------------------------------------------------------------------------
    def forget_drive(self, v: int | np.ndarray) -> None:
        """Taxi v's (or taxis v's) next step is not a continued drive (a new plan, a stop)."""
        self.drives.forget(v)

    def observe_drives(
        self,
        moving: np.ndarray,
        vids: list[str],
        edge: np.ndarray,
        lane_pos: np.ndarray,
        route_index: np.ndarray,
        t: float,
        served: np.ndarray,
    ) -> None:
        """Book what the ``moving`` taxis realised since the last step on the edges they covered
        (see the module docstring); a step with a stop at either end or a stop served in between
        is not driving: the taxi's drive starts anew there, on the route SUMO gives it."""
        new = self.drives.advance(
            moving,
            edge,
            lane_pos,
            route_index,
            t,
            served,
            self.edge_time,
            self.scenario.network.length_m,
            self._seen_real,
            self._seen_planned,
        )
        for v in new.tolist():
            route = self._routes.of(v, self.traci.vehicle.getRoute(vids[v]))
            self.drives.begin(v, route, int(route_index[v]), float(lane_pos[v]), t)

    def observe_leg(self, start: float, arrival: float, a: int, b: int) -> None:
        """What a driven leg took beyond its planned time without the per-leg term (clipped to
        [-30, 60] s: a leg that waited out a jam says nothing about braking and pulling out)."""
        sm = self.stop_model
        planned = float(sm.leg_times(self.planner_times, start, a, True, b)) - sm.leg_overhead_s
        self._leg_extra_s += min(max(arrival - start - planned, -30.0), 60.0)
        self._legs_seen += 1

    def _update_leg_overhead(self) -> None:
        """The per-leg term becomes the mean extra of the period's legs, with LEG_PRIOR legs at the
        calibrated (probe) value: taxis among taxis lose a little more than a lone probe."""
        prior = self.calibration.leg_overhead_s
        self.stop_model.leg_overhead_s = (self._leg_extra_s + LEG_PRIOR * prior) / (self._legs_seen + LEG_PRIOR)
        self._leg_extra_s, self._legs_seen = 0.0, 0

    def _measured_edge_times(self, target_s: np.ndarray) -> np.ndarray:
        """Edge times of the last period (:func:`realised_edge_times`); the accumulators start over."""
        times = realised_edge_times(self._seen_real, self._seen_planned, self.edge_time, target_s)
        self._seen_real[:] = 0.0
        self._seen_planned[:] = 0.0
        return times

    # -- refresh ----------------------------------------------------------------------------------
    def refresh(self, t: float) -> None:
        """Measure edge times every ``refresh_s``; the rebuild runs in a worker process while SUMO
        steps on, and is swapped in exactly one period later, when the next measurement is taken
        (finishing it if it is not done: :class:`~ridepool_sumo.sim.sumo.rebuild.Rebuild`), so
        runs stay reproducible whatever the machine's speed and the rebuild overlaps a whole
        period of SUMO stepping. After the window nothing is
        planned any more, so nothing is refreshed."""
        if self._pool is None:
            return
        if self._pending_refresh is not None and t >= self._swap_at - 1e-9:
            rebuild = self._pending_refresh
            if isinstance(rebuild, StackRebuild):
                rebuild.install(self.stack)
                self.edge_time = self.stack.layer_edge_times[0]
            else:
                self.travel_times.replace_times(rebuild.table(), rebuild.edge_times_s)
                self.edge_time = rebuild.edge_times_s
            self._set_planning_times(self.edge_time)
            self._pending_refresh = None
            log.debug("t=%.0f: SUMO travel times swapped in", t)
        if t >= self._next_refresh and self._pending_refresh is None and t < self._planning_until:
            self._next_refresh = t + self.refresh_s
            self._swap_at = t + self.refresh_s
            self._update_leg_overhead()
            if self.stack is not None:
                measured = self._live.read() if self._live is not None else None
                stack = self._stack_rebuild(self._swap_at, measured)
                self._pending_refresh = stack if stack.changes else None
                return
            measured = self._measured_edge_times(self._targets_at(self._swap_at))
            # an edge keeps its time unless the measurement moved it by more than REFRESH_DEADBAND;
            # when none moved, there is nothing to rebuild (fleet-only traffic: most periods)
            moved = np.abs(measured / self.edge_time - 1.0) > REFRESH_DEADBAND
            if not moved.any():
                return
            tag = os.path.join(_RAM_DIR, f"ridepool-tt-{os.getpid()}-{int(t)}")
            self._pending_refresh = Rebuild(
                self._pool, self.scenario.planning_network, np.where(moved, measured, self.edge_time), tag
            )
            self.tables_rebuilt += 1

    def live_edgedata(self, t0: float) -> str:
        """The live edgeData SUMO writes for ``forecast`` (a RAM-disk file, removed at close), or nothing."""
        if self.plan_times != "forecast":
            self._live = None
            return ""
        path = os.path.join(_RAM_DIR, f"ridepool-live-{os.getpid()}-{id(self)}.xml")
        self._live = LiveEdgeData(path, self.scenario.sumo_edge_ids)
        return live_edgedata_xml(path, t0, self.refresh_s)

    def _stack_rebuild(self, swap_at: float, measured: EdgeInterval | None) -> StackRebuild:
        """The stack of time ``swap_at``, with the last ``measured`` period held, queued on the worker."""
        starts = self.stack.starts_at(swap_at)
        wanted = forecast_edge_times(self.profile, starts, measured)
        tag = os.path.join(_RAM_DIR, f"ridepool-tt-{os.getpid()}-{int(swap_at)}")
        stack = StackRebuild(
            self._pool, self.scenario.planning_network, self.stack, starts, wanted, REFRESH_DEADBAND, tag
        )
        self.tables_rebuilt += stack.tables
        return stack

    def _set_planning_times(self, edge_times_s: np.ndarray) -> None:
        """Plan and route with the same edge times: the stop model's link times and SUMO's routing
        weights (only those that changed are sent)."""
        self.stop_model.set_edge_times(self.scenario.planning_network, edge_times_s)
        if self._routing_times is not None:
            changed = np.flatnonzero(edge_times_s != self._routing_times)
        else:
            changed = np.arange(len(edge_times_s))
        ids = self.scenario.sumo_edge_ids
        for e in changed.tolist():
            self.traci.edge.adaptTraveltime(ids[e], float(edge_times_s[e]))
        self._routing_times = edge_times_s.copy()

    def _targets_at(self, t: float) -> np.ndarray:
        """The planner's prior for a link nobody drove lately: what a lone taxi realises at time t
        (the daily-mean link times, or with hourly speeds the clock hour's). Closed links: closed."""
        net = self.scenario.planning_network
        return net.hourly_time_s(int(t // 3600) % 24) if self.hourly_speeds else net.time_s

    def set_speeds(self, t: float) -> None:
        """The calibrated speeds of the daily targets, or of the clock hour (changed on the hour)."""
        hour = int(t // 3600) % 24 if self.hourly_speeds else None
        if self._speeds_of == (hour,):
            return
        speeds = self.calibration.speeds_for(hour)
        for e, v in zip(self.scenario.sumo_edge_ids, speeds.tolist()):
            self.traci.edge.setMaxSpeed(e, v)
        self._speeds_of = (hour,)


def realised_edge_times(
    real_s: np.ndarray, planned_s: np.ndarray, planning_s: np.ndarray, target_s: np.ndarray
) -> np.ndarray:
    """Mean realised time per traversal, with one prior traversal at the target.

    ``real_s`` and ``planned_s`` are the seconds taxis spent on each edge and what the planning
    times of the period (``planning_s``) said those covered parts take, so ``planned_s / planning_s``
    counts traversals. An edge nobody drove gets its target; clipped to [0.8, 10] x target.
    """
    estimate = shrunk_times(real_s, planned_s / planning_s, target_s)
    return np.clip(estimate, MIN_CONGESTION_FACTOR * target_s, MAX_CONGESTION_FACTOR * target_s)
