"""Write one day's demand to a file: ``python -m ridepool_sumo.demand --date 2024-02-22 --out
FILE.parquet [--tlc FILE] [--seed N] [--scenario CITY]`` (real TLC records when given, else the
calibrated generator; a city: its trips file)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from ridepool_sumo.apps.cli import add_data_dir_option, add_debug_option, guarded, setup_logging
from ridepool_sumo.data.day import demand_for_day, hourly_counts
from ridepool_sumo.data.requests import save_requests
from ridepool_sumo.inputs import load_inputs
from ridepool_sumo.paths import check_output
from ridepool_sumo.run_config import DEFAULT_SCENARIO, parse_date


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


@guarded("python -m ridepool_sumo.demand")
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ridepool_sumo.demand", description=__doc__.splitlines()[0])
    parser.add_argument("--date", required=True, help="local date, YYYY-MM-DD")
    parser.add_argument("--out", type=Path, required=True, help="output parquet file")
    parser.add_argument(
        "--tlc", type=Path, default=None, help="TLC trip-record file (parquet/CSV); default: calibrated generator"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scenario", default=DEFAULT_SCENARIO, help="the city (a scenario under sumo_scenarios/)")
    add_data_dir_option(parser)
    add_debug_option(parser)
    args = parser.parse_args(argv)
    check_output(args.out, "--out", args.data_dir)
    date = parse_date(args.date, "--date")
    setup_logging()
    inputs = load_inputs(args.data_dir, scenario=args.scenario)
    requests = demand_for_day(inputs, date, args.seed, args.tlc)
    save_requests(requests, args.out)
    print(describe(requests))
    print(f"written: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
