"""One step's matching, compiled, for policies whose choice is a :mod:`.choice_rules` rule.

The controller's loop offers pending requests one by one: search every vehicle's best insertion,
let the policy choose, commit the insertion, book it (``docs/design.md``, "The controller loop").
For myopic, NM-beta and NM-RL the whole loop runs here, with no Python between two searches; a
policy without a rule (a user's) goes through the same loop in Python. Both give the same events
(a test compares them on whole runs).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numba
import numpy as np

from ridepool_sumo.core.choice_rules import choose
from ridepool_sumo.core.insertion_kernel import _insert_stops, _insertion_search, fill_rows
from ridepool_sumo.core.state import ASSIGNED, REJECTED, RELOCATE

STILL_PENDING, TAKEN, REJECTED_NOW = 0, 1, 2


class OfferLog(NamedTuple):
    """When each request was last offered and each vehicle's plan last changed, on one clock that
    ticks once per offer, so that a request offered again is searched among the vehicles whose
    plans changed since (``changed[v] > offered[r]``; never offered: -1, every vehicle).

    That is exact where vehicles drive their plans as planned on link times that do not change
    with the clock (the static simulator with one layer of times): a vehicle whose plan did not
    change is further along it, and by the triangle inequality of shortest times every arrival of
    every insertion into it comes no earlier than at the last offer, which it failed. (Exact up to
    the rounding of the float32 time table, some 1e-4 s against a deadline.) The same argument
    says a longer plan or a relocation never arrives earlier either, so there a request is in
    fact never taken at a later offer; the log keeps to the weaker claim and searches the changed
    vehicles. ``clock = [offers so far, the last change's tick]``."""

    offered: np.ndarray  # int64 (requests,)
    changed: np.ndarray  # int64 (vehicles,)
    clock: np.ndarray  # int64 (2,)


def offer_log(n_requests: int, n_vehicles: int) -> OfferLog:
    return OfferLog(np.full(n_requests, -1, np.int64), np.zeros(n_vehicles, np.int64), np.zeros(2, np.int64))


@numba.njit(cache=True, inline="always")
def offer(log, r, changed_only):
    """Book an offer of request ``r``; returns the tick it may skip vehicles up to (-1: none), or
    -2 when no vehicle's plan changed since its last offer (nothing to search)."""
    since = log.offered[r] if changed_only else -1
    log.offered[r] = log.clock[0]
    log.clock[0] += 1
    if since >= 0 and log.clock[1] <= since:
        return -2
    return since


@numba.njit(cache=True, inline="always")
def plan_changed(log, v):
    log.changed[v] = log.clock[0]
    log.clock[1] = log.clock[0]


@dataclass(frozen=True)
class StepMatches:
    """What one step's matching did to each pending request (arrays aligned with ``pending``):
    ``outcome`` is STILL_PENDING, TAKEN or REJECTED_NOW; the other fields describe the chosen
    candidate of a taken request (as :class:`~ridepool_sumo.core.insertion.Candidates` does) and
    ``candidates`` how many vehicles could take it."""

    pending: np.ndarray
    outcome: np.ndarray
    vehicle: np.ndarray
    pickup_pos: np.ndarray
    dropoff_pos: np.ndarray
    end_node_before: np.ndarray
    end_node_after: np.ndarray
    candidates: np.ndarray
    cost_before: np.ndarray
    cost_after: np.ndarray
    end_time_before: np.ndarray
    end_time_after: np.ndarray
    record: np.ndarray  # float64 (fields of the rule's decision record, pending)


@numba.njit(cache=True)
def _match_step(
    now,
    step_s,
    pending,
    origin,
    dest,
    t_submit,
    latest_pickup,
    plan_pickup,
    plan_dropoff,
    state,
    assigned_to,
    t_assign,
    t_reject,
    pos_time,
    n_stops,
    stop_node,
    stop_kind,
    stop_req,
    to_table,
    layer0,
    leave_node,
    one,
    rows,
    log,
    changed_only,
    search_state,
    outs,
    rule,
    scratch,
    outcome,
    ints,
    floats,
    record,
):
    """Offer ``pending`` in order; returns how many were offered: all, or fewer when the next one's
    vehicle has no room for two more stops (the caller widens the stop lists and goes on there).
    Insertions are planned against ``plan_pickup`` / ``plan_dropoff`` (the promises less the
    planner's margin); a request is rejected by its ``latest_pickup``."""
    out_v, out_i, out_j, out_cb, out_ca, out_enb, out_etb, out_ena, out_eta = outs
    valid = search_state[-2].valid  # the route cache's
    for k in range(len(pending)):
        r = pending[k]
        o, d = origin[r], dest[r]
        last_offer = log.offered[r]
        since = offer(log, r, changed_only)
        count = 0
        if since > -2:
            fill_rows(rows, to_table, layer0, leave_node, o, d, one)
            count = _insertion_search(
                now, o, d, t_submit[r], plan_pickup[r], plan_dropoff[r], rows, since, *search_state, *outs
            )
        if count == 0:
            if now + step_s > latest_pickup[r]:
                state[r] = REJECTED
                t_reject[r] = now
                outcome[k] = REJECTED_NOW
            continue
        best = choose(rule, now, count, outs, scratch, record, k)
        v = out_v[best]
        n = n_stops[v]
        if n == 1 and stop_kind[v, 0] == RELOCATE:
            n = 0
        if n + 2 > stop_node.shape[1]:  # offered again once the stop lists are wider: not this time
            log.offered[r] = last_offer
            log.clock[0] -= 1
            return k
        if n_stops[v] == 0 or stop_kind[v, 0] == RELOCATE:  # an idle (or relocating) vehicle leaves now
            pos_time[v] = max(pos_time[v], now)
        _insert_stops(stop_node, stop_kind, stop_req, v, n, out_i[best], out_j[best], o, d, r)
        n_stops[v] = n + 2
        valid[v] = False
        plan_changed(log, v)
        state[r] = ASSIGNED
        assigned_to[r] = v
        t_assign[r] = now
        outcome[k] = TAKEN
        ints[0, k], ints[1, k], ints[2, k] = v, out_i[best], out_j[best]
        ints[3, k], ints[4, k], ints[5, k] = out_enb[best], out_ena[best], count
        floats[0, k], floats[1, k], floats[2, k], floats[3, k] = (
            out_cb[best],
            out_ca[best],
            out_etb[best],
            out_eta[best],
        )
    return len(pending)
