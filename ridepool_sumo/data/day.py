"""One day's demand: real TLC records when given, else the calibrated February-2024 generator."""

from __future__ import annotations

import datetime as dt
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from ridepool_sumo.data.calibrated import CalibrationInputs, generate_calibrated_day, zone_travel_times
from ridepool_sumo.data.tlc import requests_from_tlc
from ridepool_sumo.data.trip_file import trip_requests
from ridepool_sumo.errors import UsageError

if TYPE_CHECKING:
    from ridepool_sumo.inputs import Inputs


def calibration_inputs(inputs: Inputs) -> CalibrationInputs:
    return CalibrationInputs(inputs.data_dir, inputs.zones, zone_travel_times(inputs.travel_times.time_s, inputs.zones))


def demand_for_day(inputs: Inputs, date: dt.date, seed: int = 0, tlc_file: Path | None = None) -> pd.DataFrame:
    """The Requests table of ``date``: a city's from its trips file; Manhattan's from ``tlc_file``
    if given (what it dropped, by reason, in ``attrs["provenance"]["dropped"]``), else synthetic
    and calibrated."""
    if inputs.city is not None:
        if tlc_file is not None:
            raise UsageError("--tlc: TLC trip records are Manhattan's; a city's trips come from its scenario")
        city = inputs.city
        return trip_requests(city.spec.trips_file, date.isoformat(), inputs.network, inputs.zones, city.net, seed)
    if tlc_file is not None:
        requests, _ = requests_from_tlc(tlc_file, date, inputs.zones, seed=seed)
        return requests
    return generate_calibrated_day(calibration_inputs(inputs), date, seed=seed)


def hourly_counts(requests: pd.DataFrame) -> np.ndarray:
    return np.bincount((requests["t_submit_s"].to_numpy() // 3600).astype(int).clip(0, 23), minlength=24)
