"""The event books' properties, checked from a run's tables (and SUMO's own outputs) alone.

docs/design.md ("The event books"): the event books are the truth, so they must be exact on every backend. Checked here:

- ``stop_times_ordered``: per vehicle, stops booked in non-decreasing time;
- ``leg_chain``: per vehicle, each leg starts where the last one ended and no earlier than it
  ended; no leg of negative duration; no leg that carries distance in zero time;
- ``loads``: the load after each stop is boardings minus alightings so far, within [0, capacity];
  each leg carries the load of the stop it left;
- ``sumo_stop_times`` (SUMO runs): every pickup and drop-off time is the ``started`` time of the
  SUMO stop (stop output) during which that person boarded or left that taxi (person output), +-1 s;
- ``driving_in_legs`` (SUMO runs): per taxi, the legs' metres add up to what its odometer ran from
  the window's start to the run's end, +-1 m per leg;
- ``taxi_tripinfo`` (SUMO runs): SUMO's trip output has an entry for every taxi.

``audit_books`` returns ``{"passed": bool, "checks": {name: {"violations": n, "examples": [...]}}}``;
``run`` stores it in the summary and fails loudly when it does not pass.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np
import pandas as pd

from ridepool_sumo.sumo_io.outputs import (
    STOPINFO_FILE,
    TRIPINFO_FILE,
    read_rides,
    read_stopinfo,
    read_tripinfo,
    stop_acts,
)

TIME_TOL_S = 1e-6
SUMO_TIME_TOL_S = 1.0
DIST_TOL_M = 1.0
MAX_EXAMPLES = 5
ODOMETER_FILE = "odometer.csv"


def _finding(bad: pd.DataFrame) -> dict:
    return {"violations": int(len(bad)), "examples": bad.head(MAX_EXAMPLES).to_dict("records")}


def stop_times_ordered(stops: pd.DataFrame) -> dict:
    prev = stops.groupby("vehicle", sort=False)["t_s"].shift()
    bad = stops["t_s"] < prev - TIME_TOL_S
    return _finding(stops.loc[bad, ["vehicle", "t_s", "kind", "request_id"]].assign(previous_t_s=prev[bad]))


def leg_chain(legs: pd.DataFrame) -> dict:
    g = legs.groupby("vehicle", sort=False)
    prev_to, prev_arrive = g["to_node"].shift(), g["t_arrive_s"].shift()
    dur = legs["t_arrive_s"] - legs["t_depart_s"]
    bad = (
        (prev_to.notna() & (legs["from_node"] != prev_to))
        | (legs["t_depart_s"] < prev_arrive - TIME_TOL_S)
        | (dur < -TIME_TOL_S)
        | ((dur <= TIME_TOL_S) & (legs["dist_m"] > DIST_TOL_M))
        | legs["t_depart_s"].isna()
    )
    return _finding(legs.loc[bad].assign(previous_to_node=prev_to[bad], previous_t_arrive_s=prev_arrive[bad]))


def loads(stops: pd.DataFrame, legs: pd.DataFrame, capacity: int) -> dict:
    step = np.select([stops["kind"] == "pickup", stops["kind"] == "dropoff"], [1, -1], 0)
    counted = pd.Series(step, index=stops.index).groupby(stops["vehicle"], sort=False).cumsum()
    bad_stops = stops.loc[
        (counted != stops["load_after"]) | ~stops["load_after"].between(0, capacity),
        ["vehicle", "t_s", "kind", "request_id", "load_after"],
    ]
    # a leg carries the load after the last stop booked at or before its departure (0 before any)
    booked = stops.assign(order=np.arange(len(stops)))[["vehicle", "t_s", "order", "load_after"]].sort_values(
        ["t_s", "order"], kind="stable"
    )
    departing = legs.assign(leg=np.arange(len(legs))).sort_values("t_depart_s", kind="stable")
    joined = pd.merge_asof(departing, booked, left_on="t_depart_s", right_on="t_s", by="vehicle", direction="backward")
    expected = joined["load_after"].fillna(0).to_numpy()
    bad_legs = joined.loc[
        (expected != joined["load"].to_numpy()) | (joined["load"] > capacity).to_numpy(),
        ["vehicle", "t_depart_s", "t_arrive_s", "load", "load_after"],
    ]
    return _finding(
        pd.concat([bad_stops, bad_legs.rename(columns={"load_after": "load_before_leg"})], ignore_index=True)
    )


def sumo_stop_times(requests: pd.DataFrame, sumo_dir: Path) -> dict:
    """Booked pickup / drop-off vs the SUMO stop that performed it (see :func:`_performing_stops`)."""
    stops = _taxi_stops(read_stopinfo(sumo_dir / STOPINFO_FILE))
    rides = read_rides(sumo_dir / TRIPINFO_FILE)
    served = requests[requests["status"] == "served"]
    rows = []
    for rid, vehicle, t_pickup, t_dropoff in zip(
        served["request_id"], served["vehicle"], served["t_pickup_s"], served["t_dropoff_s"]
    ):
        ride = rides.get(int(rid))
        if ride is None:
            rows.append({"request_id": int(rid), "problem": "no SUMO ride"})
            continue
        taxi = ride.taxi
        for act, when, booked in (("pickup", ride.boarded_s, t_pickup), ("dropOff", ride.left_s, t_dropoff)):
            starts = _performing_stops(stops.get(taxi), act, f"p{rid}", when)
            if taxi != int(vehicle) or not any(abs(t - booked) <= SUMO_TIME_TOL_S for t in starts):
                rows.append(
                    {
                        "request_id": int(rid),
                        "act": act,
                        "booked_s": float(booked),
                        "sumo_stop_started_s": starts[0] if starts else None,
                        "sumo_vehicle": taxi,
                    }
                )
    return _finding(pd.DataFrame(rows))


def driving_in_legs(legs: pd.DataFrame, sumo_dir: Path) -> dict:
    odo = pd.read_csv(sumo_dir / ODOMETER_FILE).set_index("vehicle")
    driven = odo["end_m"] - odo["start_m"]
    booked = legs.groupby("vehicle")["dist_m"].sum().reindex(driven.index, fill_value=0.0)
    n_legs = legs.groupby("vehicle").size().reindex(driven.index, fill_value=0)
    gap = driven - booked
    bad = gap.abs() > DIST_TOL_M * (n_legs + 1)
    return _finding(
        pd.DataFrame(
            {
                "vehicle": driven.index[bad],
                "odometer_m": driven[bad].to_numpy(),
                "legs_m": booked[bad].to_numpy(),
                "missing_m": gap[bad].to_numpy(),
            }
        )
    )


def taxi_tripinfo(sumo_dir: Path, n_vehicles: int) -> dict:
    ids = set(read_tripinfo(sumo_dir / TRIPINFO_FILE)["id"])
    missing = [v for v in range(n_vehicles) if f"v{v}" not in ids]
    return _finding(pd.DataFrame({"vehicle": missing}))


def audit_books(tables: dict[str, pd.DataFrame], capacity: int, sumo_dir: Path | None = None) -> dict:
    stops, legs = tables["stops"], tables["legs"]
    checks = {
        "stop_times_ordered": stop_times_ordered(stops),
        "leg_chain": leg_chain(legs),
        "loads": loads(stops, legs, capacity),
    }
    if sumo_dir is not None:
        n_vehicles = int(tables["positions"]["vehicle"].nunique())
        checks["sumo_stop_times"] = sumo_stop_times(tables["requests"], sumo_dir)
        checks["driving_in_legs"] = driving_in_legs(legs, sumo_dir)
        checks["taxi_tripinfo"] = taxi_tripinfo(sumo_dir, n_vehicles)
    return {"passed": all(c["violations"] == 0 for c in checks.values()), "checks": checks}


def failed_checks(audit: dict) -> list[str]:
    return [f"{name}: {c['violations']}" for name, c in audit["checks"].items() if c["violations"]]


class SumoStop(NamedTuple):
    """One taxi stop of SUMO's stop output, as the book check reads it."""

    started: float
    ended: float
    acts: set[str]  # the acts it lists ("pickup p7")
    loaded: int
    unloaded: int
    place: tuple[str, float]  # lane and position


class _StopInParts(NamedTuple):
    """A SUMO stop with its in-place restarts, for one act of one person (:func:`_performing_stops`)."""

    moving: list[float]  # starts of its parts up to the act's time that (un)loaded someone
    listed: bool  # it lists the act and (un)loaded someone
    early: bool  # it (un)loaded more people than it lists acts for
    place: tuple[str, float]


def _taxi_stops(stops: pd.DataFrame) -> dict[int, list[SumoStop]]:
    """Per taxi: its SUMO stops, by start."""
    per: dict[int, list[SumoStop]] = {}
    taxis = stops[stops["id"].str.startswith("v")]
    for vid, lane, pos, started, ended, act_type, loaded, unloaded in zip(
        taxis["id"],
        taxis["lane"],
        taxis["pos"],
        taxis["started"],
        taxis["ended"],
        taxis["act_type"],
        taxis["loaded"],
        taxis["unloaded"],
    ):
        stop = SumoStop(
            float(started), float(ended), stop_acts(act_type), int(loaded), int(unloaded), (lane, float(pos))
        )
        per.setdefault(int(vid[1:]), []).append(stop)
    return {v: sorted(rows, key=lambda r: r.started) for v, rows in per.items()}


def _performing_stops(stops: list[SumoStop] | None, act: str, person: str, when: float) -> list[float]:
    """``started`` of the stops that may have performed ``act`` for ``person``. A stop SUMO restarted
    in place (the next one started within a second of the last one's end: a re-dispatch while the
    taxi stood) is one stop in parts, and SUMO's outputs do not say which part performed an act.
    The stop is the latest one up to ``when`` (the ride's depart for a pickup, when the taxi left
    with the person; its arrival for a drop-off) that lists the act and (un)loaded someone; else (a
    passenger SUMO let board or alight early at a stop for another) the latest one up to ``when``
    that (un)loaded more people than it lists acts for (a stop that only did its own listed acts
    cannot have been this person's), with the stops of that kind just before it at the same place
    (a stop ended by a re-dispatch and begun again there after the taxi stood a while: which of
    them let whom on or off, SUMO's outputs do not say). Returned: the starts of their parts up to
    ``when`` that (un)loaded someone."""
    if not stops:
        return []
    moved = "loaded" if act == "pickup" else "unloaded"
    groups: list[_StopInParts] = []
    for first, last in _in_place(stops):
        if stops[first].started > when + 1e-9:
            break
        parts = stops[first : last + 1]
        acts = set().union(*(p.acts for p in parts))
        moving = [p.started for p in parts if p.started <= when + 1e-9 and getattr(p, moved) > 0]
        early = sum(getattr(p, moved) for p in parts) > sum(a.startswith(f"{act} ") for a in acts)
        listed = bool(moving) and f"{act} {person}" in acts
        groups.append(_StopInParts(moving, listed, bool(moving) and early, parts[-1].place))
    listing = [g.moving for g in groups if g.listed]
    if listing:
        return listing[-1]
    latest = max((k for k, g in enumerate(groups) if g.early), default=None)
    if latest is None:
        return []
    found: list[float] = []
    for group in reversed(groups[: latest + 1]):
        if group.place != groups[latest].place:
            break
        found = (group.moving if group.early else []) + found
    return found


def _in_place(stops: list[SumoStop]) -> list[tuple[int, int]]:
    """(first, last) index of each stop with its in-place restarts (see :func:`_performing_stops`)."""
    out = []
    for i in range(len(stops)):
        if out and stops[i].started - stops[i - 1].ended <= SUMO_TIME_TOL_S:
            out[-1] = (out[-1][0], i)
        else:
            out.append((i, i))
    return out
