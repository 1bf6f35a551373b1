"""Demand for one day: real TLC records when given, else the calibrated February-2024 generator.

``python -m ridepool_sumo.demand --date 2024-02-22 --out FILE.parquet [--tlc FILE] [--seed N]``
"""

from __future__ import annotations

import argparse
import datetime as dt
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from ridepool_sumo.cli import add_data_dir_option, parse_date, setup_logging
from ridepool_sumo.data.calibrated import CalibrationInputs, generate_calibrated_day, zone_travel_times
from ridepool_sumo.data.requests import save_requests
from ridepool_sumo.data.tlc import requests_from_tlc
from ridepool_sumo.inputs import ManhattanInputs, load_inputs


def calibration_inputs(inputs: ManhattanInputs) -> CalibrationInputs:
    return CalibrationInputs(inputs.data_dir, inputs.zones, zone_travel_times(inputs.travel_times.time_s, inputs.zones))


def demand_for_day(inputs: ManhattanInputs, date: dt.date, seed: int = 0, tlc_file: Path | None = None) -> pd.DataFrame:
    """The Requests table of ``date``: from ``tlc_file`` if given, else synthetic and calibrated."""
    if tlc_file is not None:
        requests, _ = requests_from_tlc(tlc_file, date, inputs.zones, seed=seed)
        return requests
    return generate_calibrated_day(calibration_inputs(inputs), date, seed=seed)


def hourly_counts(requests: pd.DataFrame) -> np.ndarray:
    return np.bincount((requests["t_submit_s"].to_numpy() // 3600).astype(int).clip(0, 23), minlength=24)


def describe(requests: pd.DataFrame) -> str:
    prov = requests.attrs.get("provenance", {})
    lines = [f"requests: {len(requests):,}", f"source:   {prov.get('source', '?')}"]
    if prov.get("synthetic"):
        lines.append(f"NOTE:     {prov['note']}")
    if "dropped" in prov:
        lines.append(f"dropped:  {prov['dropped']} (rows on date: {prov['rows_on_date']:,})")
    counts = hourly_counts(requests)
    peak = int(np.argmax(counts))
    lines.append(f"peak hour: {peak:02d}:00 ({counts[peak]:,} requests)")
    scale = max(counts.max(), 1)
    for h, c in enumerate(counts):
        lines.append(f"  {h:02d}:00 {c:7,d} {'#' * int(round(40 * c / scale))}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ridepool_sumo.demand", description=__doc__.splitlines()[0])
    parser.add_argument("--date", type=parse_date, required=True, help="local date, YYYY-MM-DD")
    parser.add_argument("--out", type=Path, required=True, help="output parquet file")
    parser.add_argument("--tlc", type=Path, default=None, help="TLC trip-record file (parquet/CSV); default: calibrated generator")
    parser.add_argument("--seed", type=int, default=0)
    add_data_dir_option(parser)
    args = parser.parse_args(argv)
    setup_logging()
    inputs = load_inputs(args.data_dir)
    requests = demand_for_day(inputs, args.date, args.seed, args.tlc)
    save_requests(requests, args.out)
    print(describe(requests))
    print(f"written: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
