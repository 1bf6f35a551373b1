"""The Manhattan road network of Alonso-Mora et al. (2017): nodes, directed links, link travel times.

The 24 hourly columns of ``week.csv`` are not in clock order. Their network-mean travel time is
lowest in column 0 and highest in columns 4-14, which as clock hours would make 04:00 the slowest
hour of the day. Correlating the column profile with the real hourly taxi demand of February 2024
weekdays over all 24 circular shifts peaks at a shift of 5 (r = 0.85, against -0.09 unshifted; see
:func:`estimate_hourly_column_offset`, checked by a test): column ``k`` holds clock hour
``(k + 5) mod 24`` (a UTC-vs-EST artefact of the original processing, EST = UTC-5). Hourly times
are therefore exposed by clock hour through :meth:`RoadNetwork.hourly_time_s`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import pandas as pd
from pyproj import Transformer

from ridepool_sumo.errors import DataError, check_unique, read_numeric_csv
from ridepool_sumo.paths import data_file

HOURLY_COLUMN_OFFSET = 5
"""Column k of the hourly link-time files is clock hour (k + HOURLY_COLUMN_OFFSET) mod 24."""

MIN_EDGE_TIME_S = 1.0
MAX_SPEED_MPS = 25.0
MIN_EDGE_LENGTH_M = 1.0
EARTH_RADIUS_M = 6_371_008.8
UTM18N = "EPSG:32618"
DAY_TYPES = {"week": "manhattan/week.csv", "sat": "manhattan/sat.csv", "sun": "manhattan/sun.csv"}


def haversine_m(lat1: np.ndarray, lon1: np.ndarray, lat2: np.ndarray, lon2: np.ndarray) -> np.ndarray:
    p1, p2 = np.radians(lat1), np.radians(lat2)
    dphi, dlmb = p2 - p1, np.radians(lon2 - lon1)
    a = np.sin(dphi / 2) ** 2 + np.cos(p1) * np.cos(p2) * np.sin(dlmb / 2) ** 2
    return 2 * EARTH_RADIUS_M * np.arcsin(np.sqrt(a))


def floor_edge_times(times_s: np.ndarray, length_m: np.ndarray) -> np.ndarray:
    """No link faster than 1 s or 25 m/s: the data has zero times on near-duplicate nodes."""
    floor = np.maximum(MIN_EDGE_TIME_S, length_m / MAX_SPEED_MPS)
    if times_s.ndim == 2:
        floor = floor[:, None]
    return np.maximum(times_s, floor)


@dataclass(frozen=True, eq=False)
class RoadNetwork:
    """Directed road graph; nodes are addressed by index 0..N-1, ``node_id`` keeps the file's ids."""

    node_id: np.ndarray  # int64 (N,)
    lat: np.ndarray  # float64 (N,)
    lon: np.ndarray
    x_m: np.ndarray  # UTM 18N easting
    y_m: np.ndarray  # UTM 18N northing
    edge_id: np.ndarray  # int64 (E,)
    edge_from: np.ndarray  # int32 node index (E,)
    edge_to: np.ndarray
    length_m: np.ndarray  # float64 (E,)
    time_s: np.ndarray  # float64 (E,) daily mean, floored
    hourly_by_column_s: np.ndarray = field(repr=False)  # float64 (E, 24) floored, file column order
    day_type: str = "week"
    hourly_column_offset: int = HOURLY_COLUMN_OFFSET  # column k is clock hour (k + offset) mod 24
    crs: str = UTM18N  # x_m, y_m are this projection's coordinates plus crs_offset_m
    crs_offset_m: tuple[float, float] = (0.0, 0.0)

    @property
    def n_nodes(self) -> int:
        return len(self.node_id)

    @property
    def n_edges(self) -> int:
        return len(self.edge_id)

    def hourly_time_s(self, clock_hour: int) -> np.ndarray:
        """Link times for a clock hour (0..23), undoing the files' column shift."""
        if not 0 <= clock_hour < 24:
            raise ValueError(f"clock hour must be 0..23, got {clock_hour}")
        return self.hourly_by_column_s[:, self.column_of(clock_hour)]

    def column_of(self, clock_hour: int) -> int:
        """The column of ``hourly_by_column_s`` that holds a clock hour."""
        return (clock_hour - self.hourly_column_offset) % 24

    def project(self, lon: np.ndarray, lat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Longitude/latitude to the network's metric coordinates (those of ``x_m``, ``y_m``)."""
        x, y = Transformer.from_crs("EPSG:4326", self.crs, always_xy=True).transform(lon, lat)
        return np.asarray(x) + self.crs_offset_m[0], np.asarray(y) + self.crs_offset_m[1]

    @cached_property
    def node_index(self) -> dict[int, int]:
        return {int(n): i for i, n in enumerate(self.node_id)}

    def to_networkx(self, edge_times: np.ndarray | None = None):
        """A networkx DiGraph on node indices with ``time`` and ``length`` edge attributes."""
        import networkx as nx

        times = self.time_s if edge_times is None else edge_times
        g = nx.DiGraph()
        g.add_nodes_from(range(self.n_nodes))
        g.add_weighted_edges_from(zip(self.edge_from.tolist(), self.edge_to.tolist(), times.tolist()), weight="time")
        for u, v, length in zip(self.edge_from.tolist(), self.edge_to.tolist(), self.length_m.tolist()):
            g[u][v]["length"] = length
        return g


def load_road_network(data_dir: Path, day_type: str = "week") -> RoadNetwork:
    """Load and validate ``points.csv``, ``edges.csv`` and the hourly time file of ``day_type``."""
    if day_type not in DAY_TYPES:
        raise ValueError(f"day_type must be one of {sorted(DAY_TYPES)}, got {day_type!r}")
    points_path = data_file(data_dir, "manhattan/points.csv")
    edges_path = data_file(data_dir, "manhattan/edges.csv")
    times_path = data_file(data_dir, DAY_TYPES[day_type])

    points = read_numeric_csv(points_path, ["id", "lat", "lon"], integer={"id"})
    check_unique(points_path, points["id"].to_numpy(), "id")
    bad_coord = ~points["lat"].between(-90, 90) | ~points["lon"].between(-180, 180)
    if bad_coord.any():
        i = int(np.flatnonzero(bad_coord.to_numpy())[0])
        raise DataError(points_path, "latitude/longitude out of range", row=i + 1, column="lat")

    edges = read_numeric_csv(
        edges_path, ["edge_id", "from_node", "to_node"], integer={"edge_id", "from_node", "to_node"}
    )
    check_unique(edges_path, edges["edge_id"].to_numpy(), "edge_id")
    node_ids = points["id"].to_numpy()
    order = np.argsort(node_ids)
    sorted_ids = node_ids[order]

    def to_index(col: str) -> np.ndarray:
        ids = edges[col].to_numpy()
        pos = np.clip(np.searchsorted(sorted_ids, ids), 0, len(sorted_ids) - 1)
        unknown = sorted_ids[pos] != ids
        if unknown.any():
            i = int(np.flatnonzero(unknown)[0])
            raise DataError(edges_path, f"unknown node id {ids[i]} (not in {points_path.name})", row=i + 1, column=col)
        return order[pos].astype(np.int32)

    e_from, e_to = to_index("from_node"), to_index("to_node")
    loops = e_from == e_to
    if loops.any():
        i = int(np.flatnonzero(loops)[0])
        raise DataError(edges_path, "self-loop edge", row=i + 1, column="to_node")
    pair = pd.Series(e_from.astype(np.int64) * len(node_ids) + e_to).duplicated()
    if pair.any():
        i = int(np.flatnonzero(pair.to_numpy())[0])
        raise DataError(edges_path, "duplicate directed edge (same from_node and to_node)", row=i + 1, column="to_node")

    hour_cols = [f"h{k}" for k in range(24)]
    times = read_numeric_csv(times_path, ["edge_id", *hour_cols], integer={"edge_id"}, nonnegative=set(hour_cols))
    check_unique(times_path, times["edge_id"].to_numpy(), "edge_id")
    times = times.set_index("edge_id")
    missing = ~edges["edge_id"].isin(times.index)
    if missing.any():
        i = int(np.flatnonzero(missing.to_numpy())[0])
        raise DataError(times_path, f"no travel times for edge_id {edges['edge_id'].iloc[i]} of {edges_path.name}")
    extra = ~times.index.isin(edges["edge_id"])
    if extra.any():
        i = int(np.flatnonzero(extra)[0])
        raise DataError(
            times_path, f"unknown edge_id {times.index[i]} (not in {edges_path.name})", row=i + 1, column="edge_id"
        )
    hourly = times.loc[edges["edge_id"], hour_cols].to_numpy(dtype=float)

    lat, lon = points["lat"].to_numpy(), points["lon"].to_numpy()
    length = np.maximum(MIN_EDGE_LENGTH_M, haversine_m(lat[e_from], lon[e_from], lat[e_to], lon[e_to]))
    x, y = Transformer.from_crs("EPSG:4326", UTM18N, always_xy=True).transform(lon, lat)
    return RoadNetwork(
        node_id=node_ids.astype(np.int64),
        lat=lat,
        lon=lon,
        x_m=np.asarray(x),
        y_m=np.asarray(y),
        edge_id=edges["edge_id"].to_numpy().astype(np.int64),
        edge_from=e_from,
        edge_to=e_to,
        length_m=length,
        time_s=floor_edge_times(hourly.mean(axis=1), length),
        hourly_by_column_s=floor_edge_times(hourly, length),
        day_type=day_type,
    )


def estimate_hourly_column_offset(
    hourly_by_column_s: np.ndarray, demand_by_clock_hour: np.ndarray
) -> tuple[int, np.ndarray]:
    """Shift s maximising corr(network-mean time of column k, demand at clock hour (k+s) mod 24).

    Congestion follows demand, so the right alignment of the columns is the shift at which the
    network's mean link time best correlates with real hourly trip counts. Returns (s, r per shift).
    """
    profile = hourly_by_column_s.mean(axis=0)
    demand = np.asarray(demand_by_clock_hour, dtype=float)
    r = np.array([np.corrcoef(profile, np.roll(demand, -s))[0, 1] for s in range(24)])
    return int(np.argmax(r)), r
