"""One day's demand: real TLC records when given, else the calibrated February-2024 generator."""

from __future__ import annotations

import datetime as dt
import hashlib
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from ridepool_sumo.data import calibrated, tlc
from ridepool_sumo.data import requests as requests_module
from ridepool_sumo.data.calibrated import (
    DAILY_FILE,
    HOURLY_FILE,
    SAMPLE_FILE,
    TOP_ZONES_FILE,
    CalibrationInputs,
    generate_calibrated_day,
    zone_travel_times,
)
from ridepool_sumo.data.requests import read_requests, save_requests
from ridepool_sumo.data.tlc import requests_from_tlc
from ridepool_sumo.data.trip_file import trip_requests
from ridepool_sumo.errors import UsageError
from ridepool_sumo.paths import cache_dir, data_file, sha256_of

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
    cached = _cached_day_file(inputs, date, seed)
    if cached.is_file():
        return read_requests(cached)
    requests = generate_calibrated_day(calibration_inputs(inputs), date, seed=seed)
    save_requests(requests, cached)
    return requests


def _cached_day_file(inputs: Inputs, date: dt.date, seed: int) -> Path:
    """Where a generated day is kept: keyed on the generator's code, its data files, the network's
    travel times and zones, the date and the seed (the generation's setup, 1 s, is most of it)."""
    code = [Path(module.__file__).read_bytes() for module in (calibrated, tlc, requests_module)]
    files = [data_file(inputs.data_dir, f) for f in (SAMPLE_FILE, DAILY_FILE, HOURLY_FILE, TOP_ZONES_FILE)]
    key = hashlib.sha256()
    for part in [*code, *(sha256_of(f).encode() for f in files)]:
        key.update(part)
    key.update(inputs.travel_times.key.encode() + inputs.zones.node_zone.tobytes())
    key.update(f"{date.isoformat()} {seed}".encode())
    return cache_dir() / "demand" / f"{key.hexdigest()[:24]}.parquet"


def hourly_counts(requests: pd.DataFrame) -> np.ndarray:
    return np.bincount((requests["t_submit_s"].to_numpy() // 3600).astype(int).clip(0, 23), minlength=24)
