"""The fixed-period dispatch loop shared by every backend (docs/design.md, "The controller loop").

Every Δt: advance the backend to now and book its pickups and drop-offs; add the requests submitted
since the last step to the pending queue; match pending requests one by one in submission order
(the policy picks among the vehicles' best feasible insertions); a request nobody can take stays
pending while its latest pickup is still reachable at the next step, else it is rejected; every τ
let the rebalancer relocate idle vehicles; hand the changed stop lists to the backend; record
every vehicle's position.

Window: requests submitted in [start, end) are simulated; those still pending at ``end`` are
rejected then; afterwards the fleet drains (finishes its plans) with no new requests.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from tqdm import tqdm

from ridepool_sumo.core.choice_rules import NM_RL
from ridepool_sumo.core.insertion import InsertionSearch, commit_insertion
from ridepool_sumo.core.match_step import REJECTED_NOW, STILL_PENDING, TAKEN
from ridepool_sumo.core.params import ServiceParams
from ridepool_sumo.core.state import (
    ASSIGNED,
    DROPOFF,
    ONBOARD,
    PENDING,
    PICKUP,
    REJECTED,
    RELOCATE,
    SERVED,
    FleetState,
    RequestBook,
)
from ridepool_sumo.errors import Interrupted
from ridepool_sumo.policies.base import MatchingPolicy
from ridepool_sumo.policies.rebalancing import Rebalancer
from ridepool_sumo.sim.backend import Backend, StepReport
from ridepool_sumo.sim.recorder import EventRecorder, is_multiple

log = logging.getLogger(__name__)
MAX_DRAIN_S = 4 * 3600.0
"""No plan outlives the window by more than w_max + the longest detour; past this something is stuck."""


@dataclass
class RunTimings:
    """Wall-clock seconds spent in each part of the loop."""

    backend_s: float = 0.0
    matching_s: float = 0.0
    dispatch_s: float = 0.0
    recording_s: float = 0.0
    steps: int = 0
    step_wall_s: list[float] = field(default_factory=list)


@dataclass
class RunOutput:
    tables: dict[str, pd.DataFrame]
    timings: RunTimings


class RunAborted(RuntimeError):
    """The simulation stopped on an error at ``clock_s``; ``output`` holds the events up to then
    (requests still pending, assigned or aboard keep that status), so that a run that failed after
    hours can be inspected instead of rerun."""

    def __init__(self, message: str, clock_s: float, output: RunOutput):
        super().__init__(message)
        self.clock_s = clock_s
        self.output = output


class Controller:
    def __init__(
        self,
        backend: Backend,
        policy: MatchingPolicy,
        travel_times,
        params: ServiceParams,
        node_zone: np.ndarray,
        rebalancer: Rebalancer | None = None,
        rebalance_every_s: float = 30.0,
        margin: float = 0.0,
    ):
        self.backend = backend
        self.policy = policy
        self.rebalancer = rebalancer
        self.rebalance_every_s = rebalance_every_s
        self.params = params
        self.search = InsertionSearch(
            travel_times, params.dwell_base_s, params.dwell_per_passenger_s, backend.stop_model, margin
        )
        self.search.changed_only_on_retry = backend.keeps_plans_on_fixed_times
        self.node_zone = node_zone
        self.travel_times = travel_times

    def run(
        self,
        requests: pd.DataFrame,
        initial_nodes: np.ndarray,
        start_s: float,
        end_s: float,
        progress: bool = True,
        positions_period_s: float | None = None,
        drain: bool = True,
        stop: Callable[[float], bool] | None = None,
    ) -> RunOutput:
        """Simulate the window; vehicle positions are recorded every ``positions_period_s``
        (default: every step) at multiples of that period. ``drain=False`` stops at the window's
        end with plans unfinished (for the traffic the fleet makes in the window, not its books);
        ``stop(t)``, asked once the backend has reached each step's time, ends the window there
        when true (a calibration round that has measured what it needs; with ``drain=False`` only,
        for the requests after it are never submitted, so the books are not whole)."""
        if stop is not None and drain:
            raise ValueError("stop ends the window early: the books are not whole, so only with drain=False")
        p = self.params
        book = RequestBook.from_requests(requests, self.travel_times.time_s, p)
        window = np.flatnonzero((book.t_submit >= start_s) & (book.t_submit < end_s))
        fleet = FleetState.create(initial_nodes, p.capacity, start_s)
        recorder = EventRecorder(self.node_zone, positions_period_s or p.step_s)
        timings = RunTimings()
        self.backend.start(fleet, book, start_s, end_s, window)
        self.clock_s = start_s
        try:
            self._loop(book, fleet, window, start_s, end_s, recorder, timings, progress, drain, stop)
        except KeyboardInterrupt:
            raise Interrupted(self.clock_s) from None
        except Exception as exc:
            raise RunAborted(
                f"{type(exc).__name__}: {exc}", self.clock_s, RunOutput(recorder.tables(book, window), timings)
            ) from exc
        finally:
            self.backend.close()
        return RunOutput(recorder.tables(book, window), timings)

    def _loop(
        self,
        book,
        fleet,
        window,
        start_s,
        end_s,
        recorder,
        timings,
        progress,
        drain: bool,
        stop: Callable[[float], bool] | None,
    ) -> None:
        p = self.params
        next_req = 0  # index into ``window``
        pending: list[int] = []
        rejected: list[int] = []  # since the last rebalancing round
        n_steps = int(np.floor((end_s - start_s) / p.step_s)) + 1
        bar = tqdm(
            total=n_steps,
            desc=f"{self.backend.name}/{self.policy.name}",
            unit="step",
            disable=not progress,
            mininterval=1.0,
        )
        with bar:  # closed (and its line ended) before an interrupt's message
            t = start_s
            while t <= end_s:
                self.clock_s = t
                wall0 = time.perf_counter()
                self._advance(t, book, recorder, timings)
                if stop is not None and stop(t):
                    end_s = t
                    break
                first = next_req
                while next_req < len(window) and book.t_submit[window[next_req]] <= t:
                    pending.append(int(window[next_req]))
                    book.state[window[next_req]] = PENDING
                    next_req += 1
                if next_req > first:
                    new = window[first:next_req]
                    book.set_deadlines(new, self.search.direct_times(t, book.origin[new], book.dest[new]), p)
                t1 = time.perf_counter()
                pending, changed, newly_rejected = self._match(t, pending, fleet, book, recorder)
                rejected += newly_rejected
                if self.rebalancer is not None and is_multiple(t - start_s, self.rebalance_every_s):
                    changed |= self._rebalance(t, fleet, book, rejected, recorder)
                    rejected = []
                t2 = time.perf_counter()
                if changed:
                    self.backend.dispatch(np.array(sorted(changed), dtype=np.int32), t)
                t3 = time.perf_counter()
                recorder.snapshot(t, fleet)
                timings.matching_s += t2 - t1
                timings.dispatch_s += t3 - t2
                timings.recording_s += time.perf_counter() - t3
                timings.step_wall_s.append(time.perf_counter() - wall0)
                timings.steps += 1
                bar.update(1)
                bar.set_postfix(pending=len(pending), refresh=False)
                t += p.step_s
        for r in pending:  # the window closed before they could be matched
            book.state[r] = REJECTED
            book.t_reject[r] = end_s
        if drain:
            self._drain(t, fleet, book, recorder, timings)

    def _advance(self, t: float, book: RequestBook, recorder: EventRecorder, timings: RunTimings) -> StepReport:
        t0 = time.perf_counter()
        report = self.backend.advance_to(t)
        timings.backend_s += time.perf_counter() - t0
        picked = report.stop_request[report.stop_kind == PICKUP]
        dropped_mask = report.stop_kind == DROPOFF
        book.state[picked] = ONBOARD
        book.t_pickup[picked] = report.stop_time[report.stop_kind == PICKUP]
        book.state[report.stop_request[dropped_mask]] = SERVED
        book.t_dropoff[report.stop_request[dropped_mask]] = report.stop_time[dropped_mask]
        recorder.step(t, report)
        return report

    def _match(
        self, t: float, pending: list[int], fleet: FleetState, book: RequestBook, recorder: EventRecorder
    ) -> tuple[list[int], set[int], list[int]]:
        """Offer pending requests in order; returns (still pending, changed vehicles, rejected)."""
        weights = self.policy.weights
        self.search.open_step(t)
        rule = self.policy.choice_rule()
        if rule is not None:  # the same loop, compiled (core/match_step.py)
            m = self.search.match_step(t, self.params.step_s, pending, fleet, book, weights, rule)
            recorder.assignments(t, m, with_record=rule.kind == NM_RL)
            taken = m.outcome == TAKEN
            return (
                m.pending[m.outcome == STILL_PENDING].tolist(),
                set(m.vehicle[taken].tolist()),
                m.pending[m.outcome == REJECTED_NOW].tolist(),
            )
        still: list[int] = []
        changed: set[int] = set()
        rejected: list[int] = []
        for r in pending:
            cand = self.search.for_request(t, r, fleet, book, weights)
            k = self.policy.choose(cand, t) if len(cand) else -1
            if k >= 0:
                v = int(cand.vehicle[k])
                if fleet.n_stops[v] == 0 or fleet.stop_kind[v, 0] == RELOCATE:
                    fleet.pos_time[v] = max(fleet.pos_time[v], t)  # an idle vehicle leaves now
                commit_insertion(
                    fleet,
                    v,
                    int(cand.pickup_pos[k]),
                    int(cand.dropoff_pos[k]),
                    r,
                    int(book.origin[r]),
                    int(book.dest[r]),
                )
                self.search.forget(v)
                book.state[r] = ASSIGNED
                book.vehicle[r] = v
                book.t_assign[r] = t
                recorder.assignment(t, r, cand, k, self.policy.decision_record())
                changed.add(v)
            elif t + self.params.step_s > book.latest_pickup[r]:
                book.state[r] = REJECTED
                book.t_reject[r] = t
                rejected.append(r)
            else:
                still.append(r)
        return still, changed, rejected

    def _rebalance(
        self, t: float, fleet: FleetState, book: RequestBook, rejected: list[int], recorder: EventRecorder
    ) -> set[int]:
        """Give idle vehicles the rebalancer's relocation stops."""
        changed = set()
        for order in self.rebalancer.plan(t, fleet, book, rejected, self.search):
            v = order.vehicle
            if fleet.n_stops[v] or order.node == fleet.pos_node[v]:
                continue
            fleet.pos_time[v] = max(fleet.pos_time[v], t)
            fleet.stop_node[v, 0], fleet.stop_kind[v, 0], fleet.stop_req[v, 0] = order.node, RELOCATE, -1
            fleet.n_stops[v] = 1
            self.search.forget(v)
            recorder.relocation(t, v, int(fleet.pos_node[v]), order.node, order.reason)
            changed.add(v)
        return changed

    def _drain(
        self, t: float, fleet: FleetState, book: RequestBook, recorder: EventRecorder, timings: RunTimings
    ) -> None:
        """Let the fleet finish its plans after the window, with no new requests."""
        deadline = t + MAX_DRAIN_S
        while fleet.n_stops.any():
            self.clock_s = t
            if t > deadline:
                stuck = np.flatnonzero(fleet.n_stops)
                seen = "; ".join(self.backend.describe(int(v)) for v in stuck[:3])
                raise RuntimeError(
                    f"{len(stuck)} vehicles still have stops {MAX_DRAIN_S:.0f} s after the window: {seen}"
                )
            self._advance(t, book, recorder, timings)
            recorder.snapshot(t, fleet)
            t += self.params.step_s
