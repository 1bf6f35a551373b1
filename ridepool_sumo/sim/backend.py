"""The contract between the controller and whatever moves the vehicles.

The controller owns one :class:`~ridepool_sumo.core.state.FleetState`. A backend moves the fleet
to a time, keeps that state equal to its own truth (positions, loads, remaining stops), reports the
stops it served and the legs it drove, and takes new stop lists the controller wrote into the state.
The static-link-time simulator and SUMO both implement it, so policies and the controller are shared.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ridepool_sumo.core.state import FleetState, RequestBook


@dataclass(eq=False)
class StepReport:
    """What happened while advancing: served stops and completed legs (arrays aligned per row)."""

    stop_vehicle: np.ndarray  # int32
    stop_request: np.ndarray  # int64 request row (-1 for a relocation)
    stop_kind: np.ndarray  # int8
    stop_time: np.ndarray  # float64 arrival at the stop
    stop_node: np.ndarray  # int32
    stop_load: np.ndarray  # int32 passengers aboard after the stop
    stop_out_of_order: np.ndarray  # bool, served before stops planned ahead of it (SUMO early boarding)
    leg_vehicle: np.ndarray  # int32
    leg_t_depart: np.ndarray  # float64
    leg_t_arrive: np.ndarray  # float64
    leg_from: np.ndarray  # int32 node
    leg_to: np.ndarray  # int32 node
    leg_load: np.ndarray  # int32 passengers aboard while driving
    leg_dist_m: np.ndarray  # float64
    leg_relocation: np.ndarray  # bool, the leg ended at a relocation stop


@dataclass(frozen=True)
class RunInfo:
    """What a backend tells the run's books about itself beyond the events: the manifest's
    ``sumo`` section, the summary's ``timings.sumo`` and ``sumo_traffic``."""

    manifest: dict
    timings: dict
    traffic: dict


class Backend(Protocol):
    name: str
    keeps_plans_on_fixed_times: bool
    """Vehicles drive their plans exactly as planned, on link times that do not change with the
    clock: then a request offered again is searched among the vehicles whose plans changed only
    (:class:`~ridepool_sumo.core.match_step.OfferLog`)."""

    def start(self, fleet: FleetState, book: RequestBook, t0: float, t_end: float, rows: np.ndarray) -> None:
        """Bind to the controller's state; vehicles stand at ``fleet.pos_node`` at ``t0``; the
        controller plans until ``t_end`` and offers ``rows`` (rows of ``book``, by submission)."""

    def advance_to(self, t: float) -> StepReport:
        """Move the world to time ``t`` and bring the fleet state up to date."""

    def dispatch(self, vehicles: np.ndarray, t: float) -> None:
        """The stop lists of ``vehicles`` were changed by the controller at time ``t``."""

    def describe(self, v: int) -> str:
        """Where vehicle v is and what it waits for, in one line (for the error of a fleet that
        does not finish its plans)."""

    def close(self) -> None:
        """Release resources and flush outputs."""

    def run_info(self) -> RunInfo | None:
        """What the manifest and summary record of this backend (None: nothing beyond the events)."""
