"""A city's trips file (CSV or parquet) to the day's Requests table.

One row per ride request. ``time``: seconds after midnight, a clock time ``HH:MM[:SS]``, or a date
and time (``2024-05-02 08:15:00``, whose date is then the trip's). ``date`` (optional,
``YYYY-MM-DD``): the trip's day; a file with dates gives each run the rows of its ``--date``, a file
without is one day that every date runs. Where a trip starts and ends, one pair of columns:

- ``origin_lon, origin_lat, dest_lon, dest_lat``: the nearest node (refused beyond 250 m);
- ``origin_node, dest_node``: SUMO junction ids;
- ``origin_edge, dest_edge``: SUMO edge ids; the trip is at the edge's downstream junction;
- ``origin_zone, dest_zone``: zone ids; the node is drawn uniformly among the zone's nodes
  (seeded by the run's seed, a destination other than the origin where the zone has one).

``id`` (optional): the request id, else the row's position. A trip from a node to itself asks for no
ride and is dropped and counted. A bad cell is one line naming the file, row and column.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from ridepool_sumo.data.requests import DAY_S, drop_self_loops, make_requests
from ridepool_sumo.data.roads import RoadNetwork
from ridepool_sumo.data.sumo_net import SumoNetwork
from ridepool_sumo.data.tlc import draw_nodes
from ridepool_sumo.data.zones import ZoneMap
from ridepool_sumo.errors import DataError, check_cells, read_table

MAX_SNAP_M = 250.0
PLACES = {
    "coordinates": ("origin_lon", "origin_lat", "dest_lon", "dest_lat"),
    "node": ("origin_node", "dest_node"),
    "edge": ("origin_edge", "dest_edge"),
    "zone": ("origin_zone", "dest_zone"),
}


def trip_requests(
    path: Path, date: str, network: RoadNetwork, zones: ZoneMap, ids: SumoNetwork, seed: int = 0
) -> pd.DataFrame:
    """The Requests table of ``date`` from the trips file (rules in the module docstring)."""
    table, first_row = read_table(path, "[demand] trips")
    kind = next((k for k, cols in PLACES.items() if all(c in table.columns for c in cols)), None)
    if "time" not in table.columns or kind is None:
        places = "; ".join(", ".join(cols) for cols in PLACES.values())
        raise DataError(path, f"a trips file has a 'time' column and one of these column sets: {places}")
    t_s, day = _times(table, path, first_row)
    if day is not None:
        keep = (day == date).to_numpy()
        if not keep.any():
            shown = ", ".join(sorted(day.dropna().unique())[:5])
            raise DataError(path, f"no trips on {date}; the file has trips on {shown}", column="date")
        table, t_s, rows = table.loc[keep], t_s[keep], np.flatnonzero(keep) + first_row
    else:
        rows = np.arange(len(table)) + first_row
    if table.empty:
        raise DataError(path, "no trips")
    origin, dest, o_zone, d_zone = _places(kind, table, rows, path, network, zones, ids, seed)
    request_id = _request_ids(table, rows, path)
    requests = make_requests(
        {
            "request_id": request_id,
            "t_submit_s": t_s,
            "origin_node": origin,
            "dest_node": dest,
            "origin_zone": o_zone,
            "dest_zone": d_zone,
            "date": np.full(len(t_s), date),
        },
        {"source": "trips", "file": str(path), "places": kind, "seed": seed},
    )
    return drop_self_loops(requests)


def trip_dates(path: Path) -> list[str]:
    """The dates a trips file has trips on (none: it is one day for any date)."""
    table, first_row = read_table(path, "[demand] trips")
    if "time" not in table.columns:
        raise DataError(path, "a trips file has a 'time' column")
    day = _times(table, path, first_row)[1]
    return [] if day is None else sorted(day.dropna().unique())


def _times(table: pd.DataFrame, path: Path, first_row: int) -> tuple[np.ndarray, pd.Series | None]:
    raw = table["time"]
    day = table["date"].astype(str) if "date" in table.columns else None
    seconds = pd.to_numeric(raw, errors="coerce").to_numpy(dtype=float, copy=True)
    text = np.isnan(seconds)
    if text.any():
        clock = pd.to_timedelta(raw[text].astype(str).map(_as_clock), errors="coerce")
        stamp = pd.to_datetime(raw[text].where(clock.isna()), errors="coerce", format="mixed")
        seconds[text] = np.where(
            clock.notna(), clock.dt.total_seconds(), (stamp - stamp.dt.normalize()).dt.total_seconds()
        )
        if stamp.notna().any():
            day = (day if day is not None else pd.Series([None] * len(table), index=table.index)).copy()
            day[stamp.index[stamp.notna()]] = stamp[stamp.notna()].dt.strftime("%Y-%m-%d")
    if day is not None and (day.isna() | (day == "nan")).any():
        i = int(np.flatnonzero((day.isna() | (day == "nan")).to_numpy())[0])
        raise DataError(path, "no date, while other trips have dates", row=i + first_row, column="time")
    bad = ~np.isfinite(seconds) | (seconds < 0) | (seconds >= DAY_S)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise DataError(
            path,
            f"{raw.iloc[i]!r} is not a time of day (seconds 0..86399, HH:MM[:SS] or a date and time)",
            row=i + first_row,
            column="time",
        )
    return seconds, day


def _as_clock(text: str) -> str | None:
    parts = text.strip().split(":")
    if len(parts) in (2, 3) and all(p.isdigit() for p in parts):
        return ":".join([*parts, "00"][:3])
    return None


def _places(kind, table, rows, path, network, zones, ids, seed):
    o_col, d_col = PLACES[kind][0], PLACES[kind][-2 if kind == "coordinates" else 1]
    if kind == "coordinates":
        origin = _snap(table, "origin", rows, path, network)
        dest = _snap(table, "dest", rows, path, network)
    elif kind in ("node", "edge"):
        names = ids.junction_ids if kind == "node" else ids.sumo_edge_ids
        lookup = {name: k for k, name in enumerate(names)}
        origin, dest = (_lookup(table, col, rows, path, lookup, kind) for col in (o_col, d_col))
        if kind == "edge":
            origin, dest = network.edge_to[origin], network.edge_to[dest]
    else:
        lookup = {name: k for k, name in enumerate(zones.name)}
        o_zone = _lookup(table, o_col, rows, path, lookup, "zone")
        d_zone = _lookup(table, d_col, rows, path, lookup, "zone")
        rng = np.random.default_rng([seed, 2])
        origin = draw_nodes(zones, o_zone, rng)
        dest = draw_nodes(zones, d_zone, rng, avoid=origin)
    return origin, dest, zones.node_zone[origin], zones.node_zone[dest]


def _snap(table, end, rows, path, network) -> np.ndarray:
    lon_col, lat_col = f"{end}_lon", f"{end}_lat"
    lon = pd.to_numeric(table[lon_col], errors="coerce").to_numpy(dtype=float)
    lat = pd.to_numeric(table[lat_col], errors="coerce").to_numpy(dtype=float)
    for col, values, limit in ((lon_col, lon, 180), (lat_col, lat, 90)):
        bad = ~(np.abs(values) <= limit)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise DataError(path, f"{table[col].iloc[i]!r} is not a {col[-3:]}", row=int(rows[i]), column=col)
    x, y = network.project(lon, lat)
    dist, node = cKDTree(np.column_stack([network.x_m, network.y_m])).query(np.column_stack([x, y]))
    far = dist > MAX_SNAP_M
    if far.any():
        i = int(np.flatnonzero(far)[0])
        raise DataError(
            path,
            f"({lon[i]}, {lat[i]}) lies {dist[i]:.0f} m from the nearest node a taxi reaches (limit {MAX_SNAP_M:.0f} m)",
            row=int(rows[i]),
            column=lon_col,
        )
    return node.astype(np.int32)


def _lookup(table, col, rows, path, lookup: dict[str, int], kind: str) -> np.ndarray:
    names = table[col].astype(str).str.strip()
    index = names.map(lookup)
    if index.isna().any():
        i = int(np.flatnonzero(index.isna().to_numpy())[0])
        where = "zone of the zones file" if kind == "zone" else f"{kind} of the taxi network"
        raise DataError(path, f"{names.iloc[i]!r} is not a {where}", row=int(rows[i]), column=col)
    return index.to_numpy(dtype=np.int32)


def _request_ids(table, rows, path) -> np.ndarray:
    if "id" not in table.columns:
        return np.arange(len(table), dtype=np.int64)
    ids = pd.to_numeric(table["id"], errors="coerce")
    checks = [("id", ids.isna() | (ids % 1 != 0), "a whole number"), ("id", ids.duplicated(), "unique (it repeats)")]
    check_cells(path, table, checks, rows=rows)
    return ids.to_numpy(dtype=np.int64)
