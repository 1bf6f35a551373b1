"""Requests from real NYC TLC trip records (yellow or green, parquet or CSV, official column names).

Each trip becomes one request: pickup time = submission time, origin/destination nodes drawn
uniformly among the network nodes of the pickup/drop-off zone (seeded). Rows that cannot become a
Manhattan request are dropped and counted by reason, so a user sees what the day lost.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ridepool_sumo.data.requests import make_requests
from ridepool_sumo.data.zones import ZoneMap
from ridepool_sumo.errors import DataError, read_csv_table

_TIME_COLUMNS = {
    "yellow": ("tpep_pickup_datetime", "tpep_dropoff_datetime"),
    "green": ("lpep_pickup_datetime", "lpep_dropoff_datetime"),
}
MAX_TLC_LOCATION_ID = 263  # 264 / 265 are TLC's "Unknown" / "Outside of NYC"


@dataclass
class TlcLoadReport:
    file: str
    date: str
    rows_in_file: int = 0
    rows_on_date: int = 0
    kept: int = 0
    dropped: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {
            "file": self.file,
            "date": self.date,
            "rows_in_file": self.rows_in_file,
            "rows_on_date": self.rows_on_date,
            "kept": self.kept,
            "dropped": dict(self.dropped),
        }


def read_tlc_file(path: Path) -> pd.DataFrame:
    path = Path(path)
    if not path.is_file():
        raise DataError(
            path,
            "TLC trip file not found (given by --tlc; monthly trip records: https://www.nyc.gov/site/tlc/about/tlc-trip-record-data.page)",
        )
    if path.suffix.lower() == ".csv":
        return read_csv_table(path, "--tlc")
    try:
        return pd.read_parquet(path)
    except (OSError, ValueError) as exc:
        raise DataError(path, f"not a readable parquet file (given by --tlc): {' '.join(str(exc).split())}") from None


def requests_from_tlc(
    path: Path, date: dt.date, zones: ZoneMap, seed: int = 0, trips: pd.DataFrame | None = None
) -> tuple[pd.DataFrame, TlcLoadReport]:
    """Manhattan-internal requests of one local date from a TLC trip file, and what was dropped."""
    path = Path(path)
    df = read_tlc_file(path) if trips is None else trips
    kind = next((k for k, cols in _TIME_COLUMNS.items() if cols[0] in df.columns), None)
    if kind is None:
        raise DataError(path, f"no pickup time column (expected one of {[c[0] for c in _TIME_COLUMNS.values()]})")
    pu_col, do_col = _TIME_COLUMNS[kind]
    for col in (do_col, "PULocationID", "DOLocationID"):
        if col not in df.columns:
            raise DataError(path, "required TLC column is missing", column=col)
    report = TlcLoadReport(file=str(path), date=date.isoformat(), rows_in_file=len(df))

    pickup = pd.to_datetime(df[pu_col], errors="coerce", format="ISO8601")
    dropoff = pd.to_datetime(df[do_col], errors="coerce", format="ISO8601")
    bad_time = pickup.isna() | dropoff.isna()
    report.dropped["unparsable_time"] = int(bad_time.sum())
    on_date = ~bad_time & (pickup.dt.date == date)
    report.rows_on_date = int(on_date.sum())

    pu_id = pd.to_numeric(df["PULocationID"], errors="coerce")
    do_id = pd.to_numeric(df["DOLocationID"], errors="coerce")
    reasons = [
        ("dropoff_before_pickup", dropoff < pickup),
        ("unknown_zone", ~pu_id.between(1, MAX_TLC_LOCATION_ID) | ~do_id.between(1, MAX_TLC_LOCATION_ID)),
    ]
    keep = on_date.to_numpy().copy()
    for name, mask in reasons:
        hit = keep & mask.fillna(True).to_numpy()
        report.dropped[name] = int(hit.sum())
        keep &= ~hit
    o_zone = zones.index_of(pu_id.fillna(-1).to_numpy())
    d_zone = zones.index_of(do_id.fillna(-1).to_numpy())
    outside = keep & ((o_zone < 0) | (d_zone < 0))
    report.dropped["outside_manhattan"] = int(outside.sum())
    keep &= ~outside
    report.kept = int(keep.sum())

    rng = np.random.default_rng(seed)
    midnight = pd.Timestamp(date)
    t_submit = (pickup[keep] - midnight).dt.total_seconds().to_numpy()
    o_zone, d_zone = o_zone[keep], d_zone[keep]
    origin_node = draw_nodes(zones, o_zone, rng)
    requests = make_requests(
        {
            "request_id": np.flatnonzero(keep).astype(np.int64),
            "t_submit_s": t_submit,
            "origin_node": origin_node,
            "dest_node": draw_nodes(zones, d_zone, rng, avoid=origin_node),
            "origin_zone": o_zone,
            "dest_zone": d_zone,
            "date": np.full(report.kept, date.isoformat()),
        },
        provenance={"source": "tlc", "synthetic": False, "seed": seed, **report.as_dict()},
    )
    return requests, report


def draw_nodes(
    zones: ZoneMap, zone_index: np.ndarray, rng: np.random.Generator, avoid: np.ndarray | None = None
) -> np.ndarray:
    """A uniformly random network node of each given zone (vectorized per zone).

    With ``avoid`` (the origins, when drawing destinations) a draw equal to it is redrawn among the
    zone's other nodes, so a same-zone trip never starts and ends at one node unless its zone has one.
    """
    nodes = np.empty(len(zone_index), dtype=np.int32)
    for z in np.unique(zone_index):
        rows = np.flatnonzero(zone_index == z)
        members = zones.zone_nodes[z]
        picks = rng.integers(0, len(members), size=len(rows))
        if avoid is not None and len(members) > 1:
            # draw among the other len-1 nodes: shift indices at/after the avoided one by one
            avoid_pos = np.searchsorted(members, avoid[rows])
            clash = (avoid_pos < len(members)) & (members[np.minimum(avoid_pos, len(members) - 1)] == avoid[rows])
            other = rng.integers(0, len(members) - 1, size=len(rows))
            other = other + (other >= avoid_pos)
            picks = np.where(clash, other, picks)
        nodes[rows] = members[picks]
    return nodes
