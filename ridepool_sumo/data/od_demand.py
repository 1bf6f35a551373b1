"""Trips for a city that brings an hourly OD matrix, or no demand at all (a gravity model).

**OD matrix** (CSV or parquet ``hour, origin_zone, dest_zone, trips``): ``trips`` is the expected
number of requests of that zone pair in that clock hour. Each date draws a Poisson count per row
(seeded by the seed and the date), with submission times uniform within the hour; the trip's nodes
are drawn in its zones when it is run (:mod:`.trip_file`).

**Gravity model**: ``trips_per_day`` requests, spread over the clock hours by :data:`DAY_PROFILE`;
between zones i and j in proportion to m_i m_j exp(-t_ij / tau), where a zone's mass m is its
number of network nodes (a stand-in for street density, so for activity) and t_ij the mean
free-flow time between their nodes (tau = 600 s; a zone to itself only where it has two nodes).
It is a documented synthesis for trying a city, not a measurement of its demand.
"""

from __future__ import annotations

import datetime as dt
import zlib
from pathlib import Path

import numpy as np
import pandas as pd

from ridepool_sumo.data.zones import ZoneMap
from ridepool_sumo.errors import DataError, check_cells, read_table

OD_COLUMNS = ("hour", "origin_zone", "dest_zone", "trips")
GRAVITY_TAU_S = 600.0
DAY_PROFILE = np.array(
    [
        1.7,
        1.1,
        0.7,
        0.5,
        0.5,
        1.0,
        2.3,
        4.6,
        6.3,
        5.7,
        4.8,
        4.8,
        5.3,
        5.3,
        5.5,
        5.9,
        6.5,
        7.2,
        7.3,
        6.5,
        5.5,
        4.6,
        3.8,
        2.6,
    ]
)
"""Shares (%) of a weekday's requests by clock hour: a stylised two-peak urban profile (night low,
morning peak 8-9 h, evening peak 17-19 h), not measured in any city; sums to 100."""


def gravity_od(zones: ZoneMap, zone_times_s: np.ndarray, trips_per_day: float) -> pd.DataFrame:
    """The gravity model's hourly OD matrix (rule in the module docstring)."""
    mass = np.array([0.0 if empty else len(nodes) for nodes, empty in zip(zones.zone_nodes, zones.empty_zone)])
    weight = np.outer(mass, mass) * np.exp(-zone_times_s / GRAVITY_TAU_S)
    np.fill_diagonal(weight, np.where(mass >= 2, np.diag(weight), 0.0))
    share = weight / weight.sum()
    o, d = np.nonzero(share)
    hours = np.arange(24)
    return pd.DataFrame(
        {
            "hour": np.repeat(hours, len(o)),
            "origin_zone": np.tile(np.asarray(zones.name)[o], 24),
            "dest_zone": np.tile(np.asarray(zones.name)[d], 24),
            "trips": (trips_per_day * DAY_PROFILE[:, None] / DAY_PROFILE.sum() * share[o, d][None, :]).ravel(),
        }
    )


def read_od(path: Path, zones: ZoneMap) -> pd.DataFrame:
    """An hourly OD matrix file, checked (a bad cell is one line naming the row and column)."""
    table, first_row = read_table(path, "--od")
    missing = [c for c in OD_COLUMNS if c not in table.columns]
    if missing:
        raise DataError(path, f"missing column(s) {missing}; an OD matrix has {list(OD_COLUMNS)}")
    known = set(zones.name)
    hour = pd.to_numeric(table["hour"], errors="coerce")
    trips = pd.to_numeric(table["trips"], errors="coerce")
    checks = [
        ("hour", ~hour.isin(range(24)), "a clock hour 0..23"),
        ("origin_zone", ~table["origin_zone"].astype(str).isin(known), "a zone of the zones file"),
        ("dest_zone", ~table["dest_zone"].astype(str).isin(known), "a zone of the zones file"),
        ("trips", ~(trips >= 0) | ~np.isfinite(trips), "an expected number of trips (>= 0)"),
    ]
    check_cells(path, table, checks, first_row)
    return pd.DataFrame(
        {
            "hour": hour.astype(int),
            "origin_zone": table["origin_zone"].astype(str),
            "dest_zone": table["dest_zone"].astype(str),
            "trips": trips.astype(float),
        }
    )


def trips_from_od(od: pd.DataFrame, dates: list[str], seed: int = 0) -> pd.DataFrame:
    """A trips table (``date, time, origin_zone, dest_zone``) of every date: Poisson counts per OD
    row and hour, times uniform within the hour; the same seed and date give the same trips."""
    days = []
    for date in dates:
        dt.date.fromisoformat(date)
        rng = np.random.default_rng([seed, zlib.crc32(date.encode())])
        count = rng.poisson(od["trips"].to_numpy())
        rows = np.repeat(np.arange(len(od)), count)
        t = od["hour"].to_numpy()[rows] * 3600.0 + rng.uniform(0.0, 3600.0, len(rows))
        days.append(
            pd.DataFrame(
                {
                    "date": date,
                    "time": np.floor(t).astype(np.int32),
                    "origin_zone": od["origin_zone"].to_numpy()[rows],
                    "dest_zone": od["dest_zone"].to_numpy()[rows],
                }
            ).sort_values("time", kind="stable")
        )
    return pd.concat(days, ignore_index=True)
