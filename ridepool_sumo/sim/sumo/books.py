"""The SUMO backend's books: typed records of the stops and legs a step served, and the rules that
read SUMO's stop list to book them (which SUMO stop performed an act, in which order acts are booked)."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ridepool_sumo.core.state import PICKUP
from ridepool_sumo.sim.backend import StepReport


class StopRecord(NamedTuple):
    """A stop served this step: ``request`` -1 for a relocation's end; ``out_of_order`` when SUMO
    performed it before a stop planned earlier."""

    vehicle: int
    request: int
    kind: int
    time_s: float
    node: int
    load_after: int
    out_of_order: bool


class LegRecord(NamedTuple):
    """A drive between two stops (or of a relocation), with the metres SUMO's odometer counted."""

    vehicle: int
    t_depart_s: float
    t_arrive_s: float
    from_node: int
    to_node: int
    load: int
    dist_m: float
    relocation: bool


class LastAct(NamedTuple):
    """A taxi's last booked act: (act, person) key, its stop's SUMO edge and arrival."""

    key: tuple[str, str]
    edge: str
    arrival_s: float


def step_report(stops: list[StopRecord], legs: list[LegRecord]) -> StepReport:
    s = np.array(stops, dtype=float).reshape(-1, len(StopRecord._fields))
    g = np.array(legs, dtype=float).reshape(-1, len(LegRecord._fields))
    return StepReport(
        stop_vehicle=s[:, 0].astype(np.int32),
        stop_request=s[:, 1].astype(np.int64),
        stop_kind=s[:, 2].astype(np.int8),
        stop_time=s[:, 3],
        stop_node=s[:, 4].astype(np.int32),
        stop_load=s[:, 5].astype(np.int32),
        stop_out_of_order=s[:, 6].astype(bool),
        leg_vehicle=g[:, 0].astype(np.int32),
        leg_t_depart=g[:, 1],
        leg_t_arrive=g[:, 2],
        leg_from=g[:, 3].astype(np.int32),
        leg_to=g[:, 4].astype(np.int32),
        leg_load=g[:, 5].astype(np.int32),
        leg_dist_m=g[:, 6],
        leg_relocation=g[:, 7].astype(bool),
    )


def booking_order(arrival: list[float], kind: list[int], request: list[int]) -> list[int]:
    """The order (indices) in which to book a taxi's acts served this step, given in plan order:
    by the arrival of the SUMO stop that performed each, and at one stop drop-offs before pickups
    (SUMO lets passengers off before others board, so a full taxi takes a passenger who boards
    early at the stop where another leaves; booked in plan order it would carry 7 in the books),
    except a drop-off whose pickup is among them; else plan order."""
    picked = {r for r, k in zip(request, kind) if k == PICKUP}
    return sorted(range(len(arrival)), key=lambda i: (arrival[i], kind[i] == PICKUP or request[i] in picked, i))


def act_stop(history, key: tuple[str, str], edge: str, default: float) -> tuple[float, float]:
    """(arrival, end) of the latest reached SUMO stop in ``history`` that performs act ``key``
    (``("pickup" | "dropOff", person)``); else of the latest one on ``edge`` (a passenger who
    boarded early at another stop on their waiting link); else (default, NaN). End is NaN while
    the stop lasts."""
    act = " ".join(key)
    best = None
    for s in history:
        if s.arrival < 0:
            continue
        if any(a.split(" (")[0] == act for a in s.actType.split(",")):
            best = s
    if best is None:
        on_edge = [s for s in history if s.arrival >= 0 and s.lane.rsplit("_", 1)[0] == edge]
        best = on_edge[-1] if on_edge else None
    if best is None:
        return default, math.nan
    return best.arrival, best.depart if best.depart >= 0 else math.nan
