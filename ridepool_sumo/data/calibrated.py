"""Synthetic-but-calibrated Manhattan-internal demand for one day of 2024 (SYNTHETIC DEMAND).

Trip-level TLC records of February 2024 are not available in the data directory, so individual
requests are synthesized. Every marginal they are drawn from is real:

1. day total = that day's real citywide yellow pickups x the Manhattan-internal share measured in
   the 10k-trip TLC sample for the day type (weekday / weekend);
2. hourly profile = that day's real hourly citywide pickups x the sample's hourly Manhattan-internal
   share (weekday or weekend trips, 3-hour circular window);
3. origin zone per hour = the real hourly pickups of the top zones (x each zone's internal share in
   the sample); the rest of the hour's demand over the other zones by their sample pickup shares;
4. destination | origin = the sample's Manhattan-internal zone-pair counts smoothed by a doubly
   constrained gravity model, deterrence exp(-beta * network travel time), beta fitted so the
   model's mean trip time equals the sample's;
5. submission times: a Poisson process within each (hour, zone); nodes uniform within the zone.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import pandas as pd

from ridepool_sumo.data.requests import make_requests
from ridepool_sumo.data.tlc import draw_nodes
from ridepool_sumo.data.zones import ZoneMap
from ridepool_sumo.errors import DataError
from ridepool_sumo.paths import data_file

SAMPLE_FILE = "trips/tlc_yellow_2024H1_sample10k.parquet"
DAILY_FILE = "trips/yellow_2024-01_04_daily_pickups_citywide.csv"
HOURLY_FILE = "trips/yellow_2024-01_04_hourly_pickups_citywide.csv"
TOP_ZONES_FILE = "trips/yellow_2024-02_03_top20zones_hourly_pickups.csv"
OD_PRIOR_STRENGTH = 10.0
"""Pseudo-trips of the gravity model added to each origin's sample destination counts."""
SHARE_WINDOW_H = 1
"""Half-width of the circular window (hours) for the sample's hourly Manhattan-internal share."""


def _is_weekend(date: dt.date) -> bool:
    return date.weekday() >= 5


def _read_counts(path: Path, time_col: str, value_col: str) -> pd.Series:
    df = pd.read_csv(path)
    for col in (time_col, value_col):
        if col not in df.columns:
            raise DataError(path, "required column is missing", column=col)
    # these files carry local NYC time, although some are suffixed "+00:00": drop the offset
    stamps = pd.to_datetime(df[time_col].astype(str).str.slice(0, 19), format="%Y-%m-%d %H:%M:%S", errors="coerce")
    values = pd.to_numeric(df[value_col], errors="coerce")
    bad = stamps.isna() | values.isna() | (values < 0)
    if bad.any():
        i = int(np.flatnonzero(bad.to_numpy())[0])
        raise DataError(
            path, "unparsable timestamp or count", row=i + 2, column=value_col if stamps.notna().iloc[i] else time_col
        )
    return pd.Series(values.to_numpy(dtype=float), index=stamps)


@dataclass
class CalibrationInputs:
    """The real aggregates the generator is calibrated to, loaded once and reused for many days."""

    data_dir: Path
    zones: ZoneMap
    zone_time_s: np.ndarray  # (Z, Z) mean network travel time between zone nodes

    @cached_property
    def sample(self) -> pd.DataFrame:
        path = data_file(self.data_dir, SAMPLE_FILE)
        s = pd.read_parquet(path, columns=["tpep_pickup_datetime", "PULocationID", "DOLocationID"])
        s["o"] = self.zones.index_of(s["PULocationID"].to_numpy())
        s["d"] = self.zones.index_of(s["DOLocationID"].to_numpy())
        s["internal"] = (s["o"] >= 0) & (s["d"] >= 0)
        s["weekend"] = s["tpep_pickup_datetime"].dt.day_of_week >= 5
        s["hour"] = s["tpep_pickup_datetime"].dt.hour
        return s

    @cached_property
    def daily(self) -> pd.Series:
        return _read_counts(data_file(self.data_dir, DAILY_FILE), "TimePeriod", "Volume")

    @cached_property
    def hourly(self) -> pd.Series:
        return _read_counts(data_file(self.data_dir, HOURLY_FILE), "TimePeriod", "Volume")

    @cached_property
    def top_zone_hourly(self) -> pd.DataFrame:
        path = data_file(self.data_dir, TOP_ZONES_FILE)
        df = pd.read_csv(path)
        for col in ("timestamp", "PULocationID", "pickups"):
            if col not in df.columns:
                raise DataError(path, "required column is missing", column=col)
        df["timestamp"] = pd.to_datetime(df["timestamp"], errors="coerce")
        if df["timestamp"].isna().any() or df["pickups"].isna().any():
            i = int(np.flatnonzero((df["timestamp"].isna() | df["pickups"].isna()).to_numpy())[0])
            raise DataError(path, "unparsable timestamp or pickups", row=i + 2)
        df["zone"] = self.zones.index_of(df["PULocationID"].to_numpy())
        return df[df["zone"] >= 0]

    # -- shares measured in the sample ---------------------------------------------------------
    def internal_share(self, weekend: bool) -> float:
        s = self.sample[self.sample["weekend"] == weekend]
        return float(s["internal"].mean())

    def hourly_internal_share(self, weekend: bool) -> np.ndarray:
        s = self.sample[self.sample["weekend"] == weekend]
        n_all = np.bincount(s["hour"], minlength=24).astype(float)
        n_int = np.bincount(s.loc[s["internal"], "hour"], minlength=24).astype(float)
        w = np.arange(-SHARE_WINDOW_H, SHARE_WINDOW_H + 1)
        window = lambda x: np.array([x[(h + w) % 24].sum() for h in range(24)])  # noqa: E731
        return window(n_int) / window(n_all)

    def zone_internal_share(self) -> np.ndarray:
        """Per origin zone: the sample share of its pickups that end in Manhattan."""
        s = self.sample[self.sample["o"] >= 0]
        n_all = np.bincount(s["o"], minlength=self.zones.n_zones).astype(float)
        n_int = np.bincount(s.loc[s["internal"], "o"], minlength=self.zones.n_zones).astype(float)
        return np.divide(n_int, n_all, out=np.zeros_like(n_all), where=n_all > 0)

    @cached_property
    def od_counts(self) -> np.ndarray:
        s = self.sample[self.sample["internal"]]
        z = self.zones.n_zones
        return np.bincount(s["o"] * z + s["d"], minlength=z * z).reshape(z, z).astype(float)

    @cached_property
    def destination_probabilities(self) -> np.ndarray:
        """P(d | o): sample counts plus OD_PRIOR_STRENGTH pseudo-trips spread by the gravity model."""
        gravity = fit_gravity(self.od_counts, self.zone_time_s)
        row = gravity / gravity.sum(axis=1, keepdims=True)
        post = self.od_counts + OD_PRIOR_STRENGTH * row
        return post / post.sum(axis=1, keepdims=True)

    # -- the day's expected demand -------------------------------------------------------------
    @cached_property
    def covered_dates(self) -> tuple[dt.date, dt.date]:
        """First and last date with daily, hourly and zone-hour counts: the days it can make."""
        firsts = (
            self.daily.index.min().date(),
            self.hourly.index.min().date(),
            self.top_zone_hourly["timestamp"].min().date(),
        )
        lasts = (
            self.daily.index.max().date(),
            self.hourly.index.max().date(),
            self.top_zone_hourly["timestamp"].max().date(),
        )
        return max(firsts), min(lasts)

    def expected_day_total(self, date: dt.date) -> float:
        first, last = self.covered_dates
        day = pd.Timestamp(date)
        if not first <= date <= last or day not in self.daily.index:
            raise DataError(
                self.data_dir / "trips",
                f"--date {date}: the calibrated demand covers {first}..{last} (the days of {DAILY_FILE.split('/')[-1]}, "
                f"{HOURLY_FILE.split('/')[-1]} and {TOP_ZONES_FILE.split('/')[-1]}); for other days give --tlc or --demand",
            )
        return float(self.daily[day]) * self.internal_share(_is_weekend(date))

    def expected_hourly(self, date: dt.date) -> np.ndarray:
        total = self.expected_day_total(date)  # first: its message says which dates the data cover
        day = pd.Timestamp(date)
        hours = pd.date_range(day, periods=24, freq="h")
        missing = hours.difference(self.hourly.index)
        if len(missing):
            raise DataError(self.data_dir / HOURLY_FILE, f"no hourly count for {missing[0]}")
        weight = self.hourly.reindex(hours).to_numpy() * self.hourly_internal_share(_is_weekend(date))
        return total * weight / weight.sum()

    def expected_zone_hour(self, date: dt.date) -> np.ndarray:
        """(24, Z) expected Manhattan-internal pickups per hour and origin zone."""
        lam_h = self.expected_hourly(date)
        z = self.zones.n_zones
        top = self.top_zone_hourly
        day = top[top["timestamp"].dt.date == date]
        if day.empty:
            raise DataError(self.data_dir / TOP_ZONES_FILE, f"no zone-hour counts for {date}")
        top_counts = np.zeros((24, z))
        np.add.at(
            top_counts, (day["timestamp"].dt.hour.to_numpy(), day["zone"].to_numpy()), day["pickups"].to_numpy(float)
        )
        is_top = np.zeros(z, dtype=bool)
        is_top[day["zone"].unique()] = True
        top_internal = top_counts * self.zone_internal_share()[None, :]
        # never let the top zones claim more than 95 % of an hour (they carry ~64 % on average)
        scale = np.minimum(1.0, 0.95 * lam_h / np.maximum(top_internal.sum(axis=1), 1e-9))
        top_internal *= scale[:, None]
        rest_share = np.bincount(self.sample.loc[self.sample["internal"], "o"], minlength=z).astype(float)
        rest_share[is_top] = 0.0
        rest_share /= rest_share.sum()
        rest = (lam_h - top_internal.sum(axis=1))[:, None] * rest_share[None, :]
        return top_internal + rest


def zone_travel_times(time_s: np.ndarray, zones: ZoneMap) -> np.ndarray:
    """(Z, Z) mean shortest travel time between the nodes of two zones (a request's expected time)."""
    member = np.zeros((zones.n_zones, time_s.shape[0]))
    for z, nodes in enumerate(zones.zone_nodes):
        member[z, nodes] = 1.0 / len(nodes)
    return member @ time_s.astype(np.float64) @ member.T


def fit_gravity(od_counts: np.ndarray, cost: np.ndarray, iterations: int = 200) -> np.ndarray:
    """Doubly constrained gravity model T = a_o b_d exp(-beta c) matching the sample's marginals.

    beta is chosen so the model's mean trip cost equals the sample's (Hyman's condition); rows or
    columns with zero marginal keep a tiny floor so that every zone has a defined distribution.
    """
    total = od_counts.sum()
    prod = np.maximum(od_counts.sum(axis=1), 1e-3)
    attr = np.maximum(od_counts.sum(axis=0), 1e-3)
    target_cost = float((od_counts * cost).sum() / total)

    def balanced(beta: float) -> np.ndarray:
        f = np.exp(-beta * cost)
        b = np.ones_like(attr)
        for _ in range(iterations):
            a = prod / (f @ b)
            b = attr / (f.T @ a)
        return a[:, None] * f * b[None, :]

    def mean_cost_gap(beta: float) -> float:
        t = balanced(beta)
        return float((t * cost).sum() / t.sum()) - target_cost

    from scipy.optimize import brentq  # here: scipy.optimize adds 0.45 s to every process's start

    beta = brentq(mean_cost_gap, 1e-6, 0.05, xtol=1e-7)
    return balanced(beta)


def generate_calibrated_day(inputs: CalibrationInputs, date: dt.date, seed: int) -> pd.DataFrame:
    """One synthetic day of requests calibrated to the real 2024 aggregates (see module docstring)."""
    rng = np.random.default_rng([seed, date.toordinal()])
    lam = inputs.expected_zone_hour(date)
    counts = rng.poisson(lam)
    hour, o_zone = np.nonzero(counts)
    reps = counts[hour, o_zone]
    hour, o_zone = np.repeat(hour, reps), np.repeat(o_zone, reps).astype(np.int32)
    t_submit = hour * 3600.0 + rng.uniform(0.0, 3600.0, size=len(hour))
    cdf = np.cumsum(inputs.destination_probabilities, axis=1)
    cdf[:, -1] = 1.0
    u = rng.uniform(size=len(o_zone))
    d_zone = np.minimum((cdf[o_zone] <= u[:, None]).sum(axis=1), cdf.shape[1] - 1).astype(np.int32)
    order = np.argsort(t_submit, kind="stable")
    t_submit, o_zone, d_zone = t_submit[order], o_zone[order], d_zone[order]
    origin = draw_nodes(inputs.zones, o_zone, rng)
    weekend = _is_weekend(date)
    return make_requests(
        {
            "request_id": np.arange(len(t_submit), dtype=np.int64),
            "t_submit_s": t_submit,
            "origin_node": origin,
            "dest_node": draw_nodes(inputs.zones, d_zone, rng, avoid=origin),
            "origin_zone": o_zone,
            "dest_zone": d_zone,
            "date": np.full(len(t_submit), date.isoformat()),
        },
        provenance={
            "source": "calibrated-feb2024-generator",
            "synthetic": True,
            "note": "SYNTHETIC requests calibrated to real 2024 TLC aggregates (trip-level records unavailable)",
            "date": date.isoformat(),
            "seed": seed,
            "expected_total": round(inputs.expected_day_total(date), 1),
            "manhattan_internal_share": round(inputs.internal_share(weekend), 5),
            "day_type": "weekend" if weekend else "weekday",
        },
    )
