"""Background trips of a SUMO run paired trip by trip with the same trips in the run without the fleet.

Runs of one scenario, day, window and seed share their background trips file (same trip ids), so
each trip can be set against itself. Near the tipping point a run's mean trip is the gridlock
tail's, and a fleet whose gridlock relief takes cars out of jams shortens that tail by not
timing those trips: on the carried evening peak the mean background trip is 5 % *shorter* with
the fleet. Paired, the trips that finish in both runs show the fleet's own effect, the tail and
the removals apart (the trips that finished in one run only are counted, not timed).
"""

from __future__ import annotations

import functools
from pathlib import Path

import pandas as pd

from ridepool_sumo.traffic.trips import BACKGROUND_PREFIX

TRIPINFO = Path("sumo") / "tripinfo.xml"


def finished_trips(run: Path) -> pd.DataFrame:
    """The run's background trips that arrived (not removed, not unfinished): depart and duration [s], by id."""
    trips = pd.read_xml(Path(run) / TRIPINFO, xpath="./tripinfo", attrs_only=True, parser="etree")
    trips = trips[trips["id"].str.startswith(BACKGROUND_PREFIX)]
    vaporized = trips["vaporized"].fillna("") if "vaporized" in trips else pd.Series("", index=trips.index)
    return trips.loc[(trips["arrival"] >= 0) & (vaporized == ""), ["id", "depart", "duration"]].set_index("id")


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
    return pd.DataFrame(
        {
            "both": change.size(),
            "mean change [s]": change.mean(),
            "median change [s]": change.median(),
            "mean change, both within 1 h [s]": per_hour(short)["change"].mean(),
            "base only": per_hour(base[~base.index.isin(run.index)]).size(),
            "run only": per_hour(run[~run.index.isin(base.index)]).size(),
        }
    ).fillna(0)


def paired_record(run: Path, base: Path, start_s: float, end_s: float) -> dict[str, dict[str, float]]:
    """:func:`paired_by_hour` of two run folders as the study table keeps it: {"HH": {column: value}}."""
    tripinfo = (Path(base) / TRIPINFO).resolve()
    table = paired_by_hour(
        finished_trips(run), _finished_once(tripinfo.parent.parent, tripinfo.stat().st_mtime_ns), start_s, end_s
    )
    return {f"{int(hour):02d}": {k: float(v) for k, v in row.items()} for hour, row in table.iterrows()}


@functools.lru_cache(maxsize=4)
def _finished_once(base: Path, mtime_ns: int) -> pd.DataFrame:
    """A base run is read once for all the runs paired with it (a peak's tripinfo takes seconds);
    its file's time is in the key, so a base run again is read again."""
    return finished_trips(base)
