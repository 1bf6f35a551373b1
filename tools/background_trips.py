"""Background trips of SUMO runs by departure hour: median, p90, p99 and mean duration of the
finished ones, and how many took over an hour, read from each run's ``sumo/tripinfo.xml``; with
``--base RUN``, each run's trips paired with the same trips (same id: the runs share their trips
file) in the base run, the run without the fleet.

A run's summary keeps the mean, median and p90 trip (runs made before the median was added, as
``results/evening-peak``'s, the mean only), and near the tipping point the mean is the gridlock
tail's: on the evening peak the median background trip of 16:00 differs by 0.6 % between the
runs with and without the fleet, the mean by 8 %. This adds the p99 and the trips over an hour,
from any run's tripinfo. The pairing takes out the
trips' own spread (each trip against itself) and shows the tail apart: the mean change over the
trips that finished within an hour in both runs, and how many finished in one run only.

    python tools/background_trips.py RUN_FOLDER [RUN_FOLDER ...] [--window 16:00-20:00] [--base RUN_FOLDER]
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
    return trips.loc[(trips["arrival"] >= 0) & (vaporized == ""), ["id", "depart", "duration"]].set_index("id")


def by_hour(trips: pd.DataFrame, start_s: float, end_s: float) -> pd.DataFrame:
    """Duration quantiles and mean per departure hour of the trips departing in [start_s, end_s)."""
    trips = trips[(trips["depart"] >= start_s) & (trips["depart"] < end_s)]
    hour = (trips["depart"] // 3600 % 24).astype(int).rename("hour")
    duration = trips["duration"].groupby(hour)
    return pd.DataFrame({
        "finished": duration.size(), "p50 [s]": duration.median(), "p90 [s]": duration.quantile(0.9),
        "p99 [s]": duration.quantile(0.99), "mean [s]": duration.mean(), "over 1 h": duration.apply(lambda d: int((d > 3600).sum())),
    })  # fmt: skip


def paired_by_hour(run: pd.DataFrame, base: pd.DataFrame, start_s: float, end_s: float) -> pd.DataFrame:
    """Per departure hour (the base run's departure) of the trips departing in [start_s, end_s): how
    many finished in both runs, the mean and median of run - base duration over them, the mean over
    those within an hour in both, and how many finished in only one of the runs."""
    base = base[(base["depart"] >= start_s) & (base["depart"] < end_s)]
    run = run[(run["depart"] >= start_s) & (run["depart"] < end_s)]
    both = base.join(run["duration"].rename("run"), how="inner")
    both["change"] = both["run"] - both["duration"]
    short = both[(both["run"] <= 3600) & (both["duration"] <= 3600)]

    def per_hour(trips: pd.DataFrame):
        return trips.groupby((trips["depart"] // 3600 % 24).astype(int).rename("hour"))

    change = per_hour(both)["change"]
    return pd.DataFrame({
        "both": change.size(), "mean change [s]": change.mean(), "median change [s]": change.median(),
        "mean change, both within 1 h [s]": per_hour(short)["change"].mean(),
        "base only": per_hour(base[~base.index.isin(run.index)]).size(),
        "run only": per_hour(run[~run.index.isin(base.index)]).size(),
    }).fillna(0)  # fmt: skip


def clock_s(text: str) -> float:
    hours, minutes = text.split(":")
    return int(hours) * 3600.0 + int(minutes) * 60.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run folders (each with sumo/tripinfo.xml)")
    parser.add_argument("--window", default="16:00-20:00", help="departures START-END (HH:MM-HH:MM)")
    parser.add_argument("--base", type=Path, help="a run folder to pair each run's trips with (the run without the fleet)")
    args = parser.parse_args()
    start, end = (clock_s(x) for x in args.window.split("-"))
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
