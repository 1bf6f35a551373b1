"""Background trips of SUMO runs by departure hour: median, p90, p99 and mean duration of the
finished ones, and how many took over an hour, read from each run's ``sumo/tripinfo.xml``.

A run's summary keeps the mean trip only, and near the tipping point the mean is the gridlock
tail's: on the evening peak the median background trip of 16:00 differs by 0.6 % between the runs
with and without the fleet, the mean by 8 %. This prints both sides.

    python tools/background_trips.py RUN_FOLDER [RUN_FOLDER ...] [--window 16:00-20:00]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from ridepool_sumo.traffic.trips import BACKGROUND_PREFIX


def finished_trips(run: Path) -> pd.DataFrame:
    """The run's background trips that arrived (not removed, not unfinished): depart and duration [s]."""
    trips = pd.read_xml(run / "sumo" / "tripinfo.xml", xpath="./tripinfo", attrs_only=True, parser="etree")
    trips = trips[trips["id"].str.startswith(BACKGROUND_PREFIX)]
    vaporized = trips["vaporized"].fillna("") if "vaporized" in trips else pd.Series("", index=trips.index)
    return trips.loc[(trips["arrival"] >= 0) & (vaporized == ""), ["depart", "duration"]]


def by_hour(trips: pd.DataFrame, start_s: float, end_s: float) -> pd.DataFrame:
    """Duration quantiles and mean per departure hour of the trips departing in [start_s, end_s)."""
    trips = trips[(trips["depart"] >= start_s) & (trips["depart"] < end_s)]
    hour = (trips["depart"] // 3600 % 24).astype(int).rename("hour")
    duration = trips["duration"].groupby(hour)
    return pd.DataFrame({
        "finished": duration.size(), "p50 [s]": duration.median(), "p90 [s]": duration.quantile(0.9),
        "p99 [s]": duration.quantile(0.99), "mean [s]": duration.mean(), "over 1 h": duration.apply(lambda d: int((d > 3600).sum())),
    })  # fmt: skip


def clock_s(text: str) -> float:
    hours, minutes = text.split(":")
    return int(hours) * 3600.0 + int(minutes) * 60.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run folders (each with sumo/tripinfo.xml)")
    parser.add_argument("--window", default="16:00-20:00", help="departures START-END (HH:MM-HH:MM)")
    args = parser.parse_args()
    start, end = (clock_s(x) for x in args.window.split("-"))
    for run in args.runs:
        print(f"\n{run.name}\n")
        print(by_hour(finished_trips(run), start, end).to_markdown(floatfmt=".0f"))


if __name__ == "__main__":
    main()
