"""A road network from any SUMO net, so that the static backend and SUMO drive the same edges.

Links are the net's normal edges that some lane of lets a taxi through, kept where a taxi can get
from every one of them to every other along SUMO's connections (the largest strongly connected set
of edges: the all-pairs tables and SUMO's router then agree that every stop is reachable). Nodes are
the junctions those edges join. A link's time is its length over its speed limit (free flow), or a
user table's times where it has them (:func:`read_link_times`; ``scenario new`` measures one in
SUMO for a city that has none: :mod:`ridepool_sumo.calibration.free_flow`).

Positions: a geo-referenced net gives every junction's longitude and latitude and keeps the net's
own metric coordinates (``RoadNetwork.project`` maps longitude/latitude to them, for zones and trip
coordinates). A net without a geo-reference (``netgenerate``) is placed with its origin at a point
in Midtown Manhattan, on UTM 18N, so that a generated test city has real coordinates too.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from ridepool_sumo.data.roads import UTM18N, RoadNetwork, floor_edge_times
from ridepool_sumo.errors import DataError, check_cells, read_table

TAXI_CLASS = "taxi"
UNREFERENCED_ORIGIN_M = (585_500.0, 4_512_000.0)
"""Where a net without a geo-reference is placed (UTM 18N easting, northing of its origin)."""
LINK_TIME_COLUMNS = ("edge", "seconds")
"""A link-time table's columns, and ``hour`` (clock hour 0..23) where its times differ by hour."""


@dataclass(frozen=True, eq=False)
class SumoNetwork:
    """The road network of a SUMO net, with the SUMO ids of its links and nodes (aligned)."""

    network: RoadNetwork
    sumo_edge_ids: list[str]
    junction_ids: list[str]
    edges_left_out: int  # normal taxi edges outside the largest strongly connected set
    stop_lanes: np.ndarray  # per link: the rightmost lane a taxi may use (where it stops)
    speed_limits_mps: np.ndarray  # per link


def load_sumo_network(net_file: Path, link_times: Path | None = None) -> SumoNetwork:
    """The taxi network of ``net_file`` (rule in the module docstring); ``link_times``: a CSV or
    parquet table ``edge, seconds[, hour]`` (:func:`read_link_times`; other links keep free flow)."""
    import sumolib

    net = sumolib.net.readNet(str(net_file))
    taxi_edges = [e for e in net.getEdges() if e.getFunction() == "" and e.allows(TAXI_CLASS)]
    if not taxi_edges:
        raise DataError(net_file, "no edge a taxi may drive on")
    edges = _largest_connected(taxi_edges)
    names = sorted({e.getFromNode().getID() for e in edges} | {e.getToNode().getID() for e in edges})
    index = {n: i for i, n in enumerate(names)}
    xy = np.array([net.getNode(n).getCoord()[:2] for n in names], dtype=float)
    if net.hasGeoProj():
        lon, lat = np.array([net.convertXY2LonLat(x, y) for x, y in xy]).T
        crs, offset = str(net._location["projParameter"]), tuple(float(v) for v in net.getLocationOffset())
        x_m, y_m = xy[:, 0], xy[:, 1]
    else:
        from pyproj import Transformer

        crs, offset = UTM18N, (0.0, 0.0)
        x_m, y_m = xy[:, 0] + UNREFERENCED_ORIGIN_M[0], xy[:, 1] + UNREFERENCED_ORIGIN_M[1]
        lon, lat = Transformer.from_crs(UTM18N, "EPSG:4326", always_xy=True).transform(x_m, y_m)
    length = np.array([e.getLength() for e in edges])  # SUMO's own (no floor: stops sit within it)
    limits = np.array([e.getSpeed() for e in edges], dtype=float)
    free_flow = length / limits
    edge_ids = [e.getID() for e in edges]
    hourly = np.repeat(free_flow[:, None], 24, axis=1)
    if link_times is not None:
        hourly = read_link_times(link_times, edge_ids, hourly)
    network = RoadNetwork(
        node_id=np.arange(1, len(names) + 1, dtype=np.int64),
        lat=np.asarray(lat, dtype=float),
        lon=np.asarray(lon, dtype=float),
        x_m=x_m,
        y_m=y_m,
        edge_id=np.arange(1, len(edges) + 1, dtype=np.int64),
        edge_from=np.array([index[e.getFromNode().getID()] for e in edges], dtype=np.int32),
        edge_to=np.array([index[e.getToNode().getID()] for e in edges], dtype=np.int32),
        length_m=length,
        time_s=floor_edge_times(hourly.mean(axis=1), length),
        hourly_by_column_s=floor_edge_times(hourly, length),
        hourly_column_offset=0,
        crs=crs,
        crs_offset_m=offset,
    )
    stop_lanes = np.array([next(i for i, lane in enumerate(e.getLanes()) if lane.allows(TAXI_CLASS)) for e in edges])
    return SumoNetwork(network, edge_ids, names, len(taxi_edges) - len(edges), stop_lanes, limits)


def _largest_connected(edges: list) -> list:
    """The edges of the largest set in which each reaches each along the net's connections."""
    position = {e.getID(): k for k, e in enumerate(edges)}
    pairs = [(k, position[o.getID()]) for k, e in enumerate(edges) for o in e.getOutgoing() if o.getID() in position]
    rows, cols = (np.array(side, dtype=np.int64) for side in zip(*pairs)) if pairs else (np.zeros(0), np.zeros(0))
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(len(edges), len(edges)))
    _, label = connected_components(graph, directed=True, connection="strong")
    largest = np.bincount(label).argmax()
    return [e for k, e in enumerate(edges) if label[k] == largest]


def read_link_times(path: Path, edge_ids: list[str], hourly_s: np.ndarray) -> np.ndarray:
    """``hourly_s`` (edges x 24 clock hours) with the table's times where it gives them (a row
    without an ``hour`` column: every hour); a row naming an edge the taxi network lacks, an hour
    outside 0..23 or a time that is not positive is refused, naming the row."""
    table, first_row = read_table(path, "[network] link_times")
    missing = [c for c in LINK_TIME_COLUMNS if c not in table.columns]
    if missing:
        raise DataError(path, f"missing column(s) {missing}; a link-time table has {list(LINK_TIME_COLUMNS)}")
    position = {e: k for k, e in enumerate(edge_ids)}
    edge = table["edge"].astype(str).map(position)
    every_hour = "hour" not in table.columns
    hour = pd.Series(0, index=table.index) if every_hour else pd.to_numeric(table["hour"], errors="coerce")
    seconds = pd.to_numeric(table["seconds"], errors="coerce")
    checks = [
        ("edge", edge.isna(), "an edge of the net a taxi can use"),
        ("hour", ~hour.isin(range(24)), "a clock hour 0..23"),
        ("seconds", ~(seconds > 0) | ~np.isfinite(seconds), "a positive number of seconds"),
    ]
    check_cells(path, table, checks, first_row)
    out = hourly_s.copy()
    rows = edge.to_numpy(dtype=np.int64)
    if every_hour:
        out[rows, :] = seconds.to_numpy(dtype=float)[:, None]
    else:
        out[rows, hour.to_numpy(dtype=np.int64)] = seconds.to_numpy(dtype=float)
    return out
