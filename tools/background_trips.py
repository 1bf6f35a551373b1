"""Background trips of SUMO runs by departure hour: median, p90, p99 and mean duration of the
finished ones, and how many took over an hour, read from each run's ``sumo/tripinfo.xml``; with
``--base RUN``, each run's trips paired with the same trips (same id: the runs share their trips
file) in the base run, the run without the fleet.

A run's summary keeps the mean, median and p90 trip (runs made before the median was added, the
mean only), and near the tipping point the mean is the gridlock
tail's: on the evening peak the median background trip of 16:00 differs by 0.6 % between the
runs with and without the fleet, the mean by 8 %. This adds the p99 and the trips over an hour,
from any run's tripinfo. The pairing takes out the
trips' own spread (each trip against itself) and shows the tail apart: the mean change over the
trips that finished within an hour in both runs, and how many finished in one run only (the
study report computes the same: ``ridepool_sumo/study/paired_trips.py``).

    python tools/background_trips.py RUN_FOLDER [RUN_FOLDER ...] [--window 16:00-20:00] [--base RUN_FOLDER]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from ridepool_sumo.apps.study.paired_trips import finished_trips, paired_by_hour
from ridepool_sumo.run_config import clock_to_seconds


def by_hour(trips: pd.DataFrame, start_s: float, end_s: float) -> pd.DataFrame:
    """Duration quantiles and mean per departure hour of the trips departing in [start_s, end_s)."""
    trips = trips[(trips["depart"] >= start_s) & (trips["depart"] < end_s)]
    hour = (trips["depart"] // 3600 % 24).astype(int).rename("hour")
    duration = trips["duration"].groupby(hour)
    return pd.DataFrame(
        {
            "finished": duration.size(),
            "p50 [s]": duration.median(),
            "p90 [s]": duration.quantile(0.9),
            "p99 [s]": duration.quantile(0.99),
            "mean [s]": duration.mean(),
            "over 1 h": duration.apply(lambda d: int((d > 3600).sum())),
        }
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run folders (each with sumo/tripinfo.xml)")
    parser.add_argument("--window", default="16:00-20:00", help="departures START-END (HH:MM-HH:MM)")
    parser.add_argument(
        "--base", type=Path, help="a run folder to pair each run's trips with (the run without the fleet)"
    )
    args = parser.parse_args()
    start, end = (clock_to_seconds(x) for x in args.window.split("-"))
    base = finished_trips(args.base) if args.base else None
    for run in args.runs:
        trips = finished_trips(run)
        print(f"\n{run.name}\n")
        print(by_hour(trips, start, end).to_markdown(floatfmt=".0f"))
        if base is not None:
            print(f"\npaired with {args.base.name}\n")
            print(paired_by_hour(trips, base, start, end).to_markdown(floatfmt=".0f"))


if __name__ == "__main__":
    main()
