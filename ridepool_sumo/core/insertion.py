"""Insertion of one request into every vehicle's route: the search around the compiled kernel
(:mod:`.insertion_kernel`, whose docstring states the cost and the search).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ridepool_sumo.core.choice_rules import NM_RL_RECORD, ChoiceRule
from ridepool_sumo.core.insertion_kernel import RouteCache, _insert_stops, _insertion_search, fill_rows, route_cache
from ridepool_sumo.core.match_step import OfferLog, StepMatches, _match_step, offer, offer_log, plan_changed
from ridepool_sumo.core.relocation_kernel import choose_relocations, empty_routes
from ridepool_sumo.core.state import RELOCATE, FleetState, RequestBook
from ridepool_sumo.core.stops import StopModel
from ridepool_sumo.network.travel_times import write_transposed


@dataclass(frozen=True)
class CostWeights:
    theta: float = 0.5
    alpha: float = 1.4
    beta: float = 0.0


@dataclass(eq=False)
class Candidates:
    """Best insertion of one request per feasible vehicle (arrays aligned by candidate)."""

    vehicle: np.ndarray  # int32
    pickup_pos: np.ndarray  # int32 i
    dropoff_pos: np.ndarray  # int32 j
    cost_before: np.ndarray  # float64 c(v, ξ)
    cost_after: np.ndarray  # float64 c(v, ξ')
    end_node_before: np.ndarray  # int32 final scheduled stop before insertion (idle: position)
    end_time_before: np.ndarray  # float64 (idle: now)
    end_node_after: np.ndarray
    end_time_after: np.ndarray

    @property
    def cost_increase(self) -> np.ndarray:
        return self.cost_after - self.cost_before

    def __len__(self) -> int:
        return len(self.vehicle)


class InsertionSearch:
    """Best feasible insertion of a request into each vehicle, reusing output buffers.

    ``travel_times`` is a :class:`~ridepool_sumo.network.TravelTimes` (one layer of times) or an
    :class:`~ridepool_sumo.network.hourly.HourlyTravelTimes` stack; it and the backend's
    ``stop_model`` are read at every search, so refreshed tables are used at once.

    ``margin`` plans against promises tightened in proportion to the time left: a deadline ``dl``
    still ahead of ``now`` counts as ``now + (dl - now) / (1 + margin)``, as if every planned time
    from now on took ``1 + margin`` times as long (for the feasibility test only: the cost, the
    promises made and the rejections keep the true times and deadlines). 0 (the default) plans
    against the promises themselves: where planned times are what is driven (the static
    simulator) a margin only costs service.

    Between :meth:`open_step` and the next step each vehicle's old route is computed once
    (:class:`~ridepool_sumo.core.insertion_kernel.RouteCache`); whoever changes a vehicle's plan
    in the step says so with :meth:`forget`. A search at another time than the open step's, or
    with other weights, recomputes every route.
    """

    def __init__(
        self,
        travel_times,
        dwell_base_s: float,
        dwell_per_passenger_s: float,
        stop_model: StopModel | None = None,
        margin: float = 0.0,
    ):
        self.travel_times = travel_times
        self.margin = float(margin)
        self._planned_promises: tuple[tuple, np.ndarray, np.ndarray] | None = None
        self.dwell_base_s = float(dwell_base_s)
        self.dwell_per_passenger_s = float(dwell_per_passenger_s)
        self.stop_model = stop_model or StopModel.at_nodes(travel_times.time_s.shape[0])
        self._buffers = (np.empty((5, 0), np.int32), np.empty((4, 0)))
        self._out_rows: tuple[np.ndarray, ...] = ()
        self._to: tuple[tuple, np.ndarray] | None = None  # ((the table it is of, its start), a transposed table)
        self._row_buffer = np.empty((4, 0), np.float32)
        self._cache: RouteCache = route_cache(0, 0)
        self._step_s: float | None = None  # the open step
        self._weights: CostWeights | None = None  # those the valid records were costed with
        self.changed_only_on_retry = False  # see OfferLog: where plans are driven as planned on fixed times
        self._log: OfferLog = offer_log(0, 0)
        self._log_of: RequestBook | None = None
        self._scratch = np.empty((3, 0))  # a choice rule's per-candidate values

    def open_step(self, now: float) -> None:
        """Plans change only through :meth:`forget` until the next step: old routes are kept."""
        self._step_s = float(now)
        self._cache.valid[:] = False
        self._planned_promises = None

    def forget(self, v: int) -> None:
        """Vehicle ``v``'s plan changed within the step."""
        if v < len(self._cache.valid):  # else the cache is made (all stale) at the next search
            self._cache.valid[v] = False
        if v < len(self._log.changed):
            plan_changed(self._log, v)

    def _offer_log(self, fleet: FleetState, book: RequestBook) -> OfferLog:
        """The run's offer log (a new book is a new run)."""
        if self._log_of is not book or len(self._log.changed) != fleet.n_vehicles:
            self._log, self._log_of = offer_log(len(book), fleet.n_vehicles), book
        return self._log

    def _route_cache(self, now: float, fleet: FleetState, weights: CostWeights) -> RouteCache:
        """The cache, its rows stale unless the search is in the open step with the same weights."""
        shape = (fleet.n_vehicles, fleet.max_stops)
        if self._cache.rec.shape[:2] != (shape[0], shape[1] + 1):
            self._cache = route_cache(*shape)
        if now != self._step_s or weights != self._weights:
            self._cache.valid[:] = False
            self._weights = weights
        return self._cache

    def _promises(self, now: float, book: RequestBook) -> tuple[np.ndarray, np.ndarray]:
        """(latest pickups, latest drop-offs) the feasibility test plans against at ``now`` (see
        the class docstring), made once per step (a step books its new deadlines before it opens)."""
        if self.margin == 0.0:
            return book.latest_pickup, book.latest_dropoff
        key = (now, id(book))
        if self._planned_promises is None or self._planned_promises[0] != key:
            lp, ld = (
                np.where(dl > now, now + (dl - now) / (1.0 + self.margin), dl)
                for dl in (book.latest_pickup, book.latest_dropoff)
            )
            self._planned_promises = (key, lp, ld)
        return self._planned_promises[1], self._planned_promises[2]

    def _row_tables(self) -> tuple[np.ndarray, np.ndarray, bool]:
        """(the table of times *to* each node, the row buffer, one layer?) for :func:`fill_rows`.

        A search reads four rows of times for every vehicle (one layer): to ``o``, to ``d``, from
        ``o`` and from ``d`` (from their links' heads). Read in place they are scattered over a
        table of hundreds of MB, each vehicle's lookup a cache miss; copied into one buffer they
        are four sequential reads and stay in the processor's cache. The times to a node come
        from a transposed table (made once per table), where a column would cost a miss per node.
        With a stack of layers only the first row is filled: to ``o`` at each pair's fastest layer
        (the pruning bound); the kernel looks every other leg up by its hour."""
        tt = self.travel_times
        layers = tt.time_layers
        one = layers.shape[0] == 1
        # a single table's layer view is made anew at each read; a stack slides in place
        key = (tt.time_s if one else layers, tt.layer_start_s)
        if self._to is None or self._to[0][0] is not key[0] or self._to[0][1] != key[1]:
            n = layers.shape[1]
            to = self._to[1] if self._to is not None and self._to[1].shape == (n, n) else np.empty((n, n), np.float32)
            _fastest_transposed(layers, to)
            self._to = (key, to)
            self._row_buffer = np.empty((4, n), np.float32)
        return self._to[1], self._row_buffer, one

    def _out(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The kernel's output as two blocks (integers, floats), so that a search's answer is two
        copies, not nine; their rows in :class:`Candidates` order are ``self._out_rows``."""
        if self._buffers[0].shape[1] < n:
            self._buffers = (np.empty((5, n), np.int32), np.empty((4, n)))
            self._out_rows = _in_field_order(*self._buffers)
        return self._buffers

    def _state(self, now: float, fleet: FleetState, book: RequestBook, weights: CostWeights) -> tuple:
        """The kernel's arguments after the request's: fleet, book, times, weights, stops, cache."""
        sm, tt = self.stop_model, self.travel_times
        latest_pickup, latest_dropoff = self._promises(now, book)
        return (
            fleet.pos_node,
            fleet.pos_time,
            fleet.dwell_node,
            fleet.drive_clock_s,
            fleet.load,
            fleet.capacity,
            fleet.n_stops,
            fleet.stop_node,
            fleet.stop_kind,
            fleet.stop_req,
            book.t_submit,
            latest_pickup,
            latest_dropoff,
            book.t_pickup,
            tt.time_layers,
            float(tt.layer_start_s),
            float(tt.layer_len_s),
            weights.theta,
            weights.alpha,
            weights.beta,
            self.dwell_base_s,
            self.dwell_per_passenger_s,
            sm.leave_node,
            sm.leave_s,
            sm.approach_s,
            sm.leg_overhead_s,
            self._route_cache(now, fleet, weights),
            self._offer_log(fleet, book).changed,
        )

    def search(
        self,
        now: float,
        origin: int,
        dest: int,
        t_submit: float,
        latest_pickup: float,
        latest_dropoff: float,
        fleet: FleetState,
        book: RequestBook,
        weights: CostWeights,
        since: int = -1,
    ) -> Candidates:
        """Each vehicle's best insertion (only of vehicles whose plans changed after tick ``since``
        of the offer log)."""
        ints, floats = self._out(fleet.n_vehicles)
        if since == -2:  # no plan changed since the last offer
            return Candidates(*_in_field_order(ints[:, :0].copy(), floats[:, :0].copy()))
        to_table, rows, one = self._row_tables()
        fill_rows(
            rows, to_table, self.travel_times.time_layers[0], self.stop_model.leave_node, int(origin), int(dest), one
        )
        count = _insertion_search(
            float(now),
            int(origin),
            int(dest),
            float(t_submit),
            float(latest_pickup),
            float(latest_dropoff),
            rows,
            int(since),
            *self._state(now, fleet, book, weights),
            *self._out_rows,
        )
        return Candidates(*_in_field_order(ints[:, :count].copy(), floats[:, :count].copy()))

    def match_step(
        self,
        now: float,
        step_s: float,
        pending: np.ndarray,
        fleet: FleetState,
        book: RequestBook,
        weights: CostWeights,
        rule: ChoiceRule,
    ) -> StepMatches:
        """Offer ``pending`` (request rows, in order) in this open step, each to the vehicle
        ``rule`` chooses (:mod:`.match_step`): commits every insertion and books the taken and the
        rejected in ``book`` as the controller's loop in Python does."""
        pending = np.asarray(pending, np.int64)
        outcome = np.zeros(len(pending), np.int8)
        ints, floats = np.full((6, len(pending)), -1, np.int64), np.full((4, len(pending)), np.nan)
        record = np.full((len(NM_RL_RECORD), len(pending)), np.nan)
        done = 0
        while done < len(pending):
            self._out(fleet.n_vehicles)
            to_table, rows, one = self._row_tables()
            if self._scratch.shape[1] < fleet.n_vehicles:
                self._scratch = np.empty((3, fleet.n_vehicles))
            done += _match_step(
                float(now),
                float(step_s),
                pending[done:],
                book.origin,
                book.dest,
                book.t_submit,
                book.latest_pickup,
                *self._promises(now, book),
                book.state,
                book.vehicle,
                book.t_assign,
                book.t_reject,
                fleet.pos_time,
                fleet.n_stops,
                fleet.stop_node,
                fleet.stop_kind,
                fleet.stop_req,
                to_table,
                self.travel_times.time_layers[0],
                self.stop_model.leave_node,
                one,
                rows,
                self._offer_log(fleet, book),
                self.changed_only_on_retry,
                self._state(now, fleet, book, weights),
                self._out_rows,
                rule,
                self._scratch,
                outcome[done:],
                ints[:, done:],
                floats[:, done:],
                record[:, done:],
            )
            if done < len(pending):
                fleet.ensure_room(2)  # the next request's vehicle has no room for two more stops
        return StepMatches(pending, outcome, *ints, *floats, record)

    def direct_times(self, now: float, origin: np.ndarray, dest: np.ndarray) -> np.ndarray:
        """Planned direct rides departing now, stop to stop (a request's direct time at submission)."""
        return self.stop_model.leg_times(self.travel_times, now, origin, True, dest)

    def for_request(self, now: float, r: int, fleet: FleetState, book: RequestBook, weights: CostWeights) -> Candidates:
        """An offer of request row ``r`` (booked in the offer log)."""
        latest_pickup, latest_dropoff = self._promises(now, book)
        return self.search(
            now,
            book.origin[r],
            book.dest[r],
            book.t_submit[r],
            latest_pickup[r],
            latest_dropoff[r],
            fleet,
            book,
            weights,
            offer(self._offer_log(fleet, book), int(r), self.changed_only_on_retry),
        )

    def empty_routes(
        self,
        vehicles: np.ndarray,
        pickup: np.ndarray,
        dropoff: int,
        t_submit: float,
        now: float,
        fleet: FleetState,
        weights: CostWeights,
    ) -> Candidates:
        """The kernel's answer for vehicles without stops, with one pickup node per vehicle and no
        deadlines (rebalancing scores relocations as such pseudo-requests): same leg times, dwell
        rule and route cost as the kernel; a test checks the two agree."""
        vehicles = np.asarray(vehicles, np.int64)
        ints, floats = np.empty((5, len(vehicles)), np.int32), np.empty((4, len(vehicles)))
        empty_routes(
            vehicles,
            np.asarray(pickup, np.int64),
            int(dropoff),
            float(t_submit),
            float(now),
            *self.empty_route_args(fleet, weights),
            _in_field_order(ints, floats),
        )
        return Candidates(*_in_field_order(ints, floats))

    def relocation_rounds(
        self,
        idle: np.ndarray,
        pickup: np.ndarray,
        targets: np.ndarray,
        now: float,
        fleet: FleetState,
        weights: CostWeights,
        rule: ChoiceRule,
    ) -> np.ndarray:
        """For each of ``targets`` in turn the vehicle ``rule`` chooses among the ``idle`` not yet
        chosen, each scored by :meth:`empty_routes` with its ``pickup``
        (:func:`~ridepool_sumo.core.relocation_kernel.choose_relocations`)."""
        self._out(len(idle))
        if self._scratch.shape[1] < len(idle):
            self._scratch = np.empty((3, len(idle)))
        return choose_relocations(
            np.asarray(idle, np.int64),
            np.asarray(pickup, np.int64),
            targets,
            float(now),
            self.empty_route_args(fleet, weights),
            rule,
            self._out_rows,
            self._scratch,
            np.empty((len(NM_RL_RECORD), len(targets))),
        )

    def empty_route_args(self, fleet: FleetState, weights: CostWeights) -> tuple:
        """:func:`~ridepool_sumo.core.relocation_kernel.empty_routes`' fleet, times, stops and costs."""
        tt, sm = self.travel_times, self.stop_model
        return (
            fleet.pos_time,
            fleet.pos_node,
            fleet.dwell_node,
            tt.time_layers,
            float(tt.layer_start_s),
            float(tt.layer_len_s),
            sm.leave_node,
            sm.leave_s,
            sm.approach_s,
            sm.leg_overhead_s,
            weights.theta,
            weights.alpha,
            weights.beta,
            self.dwell_base_s,
            self.dwell_per_passenger_s,
        )


def _fastest_transposed(layers: np.ndarray, out: np.ndarray, block: int = 256) -> None:
    """``out[j, i]`` = the fastest layer's time from ``i`` to ``j``, a block of rows at a time (a
    whole-table temporary would cost another table's memory)."""
    rows = np.empty((block, layers.shape[2]), layers.dtype)
    for i in range(0, layers.shape[1], block):
        k = min(block, layers.shape[1] - i)
        np.min(layers[:, i : i + k], axis=0, out=rows[:k])
        write_transposed(out, i, rows[:k])


def _in_field_order(ints: np.ndarray, floats: np.ndarray) -> tuple[np.ndarray, ...]:
    """Rows of the two output blocks in the order of :class:`Candidates`' fields."""
    vehicle, pickup_pos, dropoff_pos, end_node_before, end_node_after = ints
    cost_before, cost_after, end_time_before, end_time_after = floats
    return (
        vehicle,
        pickup_pos,
        dropoff_pos,
        cost_before,
        cost_after,
        end_node_before,
        end_time_before,
        end_node_after,
        end_time_after,
    )


def commit_insertion(fleet: FleetState, v: int, i: int, j: int, r: int, origin: int, dest: int) -> None:
    """Write old[:i] + P + old[i:j] + D + old[j:] into vehicle ``v``'s stop list."""
    n = int(fleet.n_stops[v])
    if n == 1 and fleet.stop_kind[v, 0] == RELOCATE:
        n = 0
    if n + 2 > fleet.max_stops:
        fleet.ensure_room(2)
    _insert_stops(fleet.stop_node, fleet.stop_kind, fleet.stop_req, v, n, i, j, origin, dest, r)
    fleet.n_stops[v] = n + 2
