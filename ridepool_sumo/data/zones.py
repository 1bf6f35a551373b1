"""The 69 Manhattan TLC taxi zones and the zone of every network node.

Zones are indexed 0..68 in ascending LocationID order, a fixed order every value table and report
uses. Node rule: a node covered by one polygon belongs to it; a node on a border (covered by
several, as the TLC polygons share edges) goes to the lowest LocationID; a node outside every
polygon goes to the nearest zone if it is within 50 m, else loading fails. Six zones hold no node
(islands, Marble Hill); they stay in the index and requests there use the node nearest to the
zone's representative point.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import shape

from ridepool_sumo.data.roads import RoadNetwork
from ridepool_sumo.errors import DataError
from ridepool_sumo.paths import data_file

ZONES_FILE = "taxi_zones/manhattan_zones_wgs84.geojson"
MAX_OUTSIDE_DISTANCE_M = 50.0
N_MANHATTAN_ZONES = 69


@dataclass(frozen=True, eq=False)
class ZoneMap:
    location_id: np.ndarray  # int64 (Z,) ascending; zone index = position
    name: list[str]
    polygons_wgs84: list  # shapely geometries, same order
    node_zone: np.ndarray  # int32 (N,) zone index of each node
    node_status: np.ndarray  # str (N,) interior / boundary / outside_nearest
    zone_nodes: list[np.ndarray]  # node indices per zone (nearest node for empty zones)
    empty_zone: np.ndarray  # bool (Z,) zone contains no node

    @property
    def n_zones(self) -> int:
        return len(self.location_id)

    def index_of(self, location_ids: np.ndarray) -> np.ndarray:
        """Zone index of each LocationID; -1 where it is not a Manhattan zone."""
        ids = np.asarray(location_ids, dtype=np.int64)
        pos = np.clip(np.searchsorted(self.location_id, ids), 0, self.n_zones - 1)
        return np.where(self.location_id[pos] == ids, pos, -1).astype(np.int32)


def load_zone_polygons(data_dir: Path) -> tuple[np.ndarray, list[str], list]:
    path = data_file(data_dir, ZONES_FILE)
    with open(path, encoding="utf-8") as fh:
        features = json.load(fh)["features"]
    rows = []
    for i, feat in enumerate(features):
        props = feat.get("properties") or {}
        if "LocationID" not in props:
            raise DataError(path, "feature without LocationID", row=i, column="LocationID")
        geom = shape(feat["geometry"])
        if geom.is_empty or not geom.is_valid:
            raise DataError(path, "empty or invalid polygon", row=i, column="geometry")
        rows.append((int(props["LocationID"]), str(props.get("Zone", "")), geom))
    rows.sort(key=lambda r: r[0])
    ids = np.array([r[0] for r in rows], dtype=np.int64)
    if len(np.unique(ids)) != len(ids):
        raise DataError(path, "duplicate LocationID among features", column="LocationID")
    return ids, [r[1] for r in rows], [r[2] for r in rows]


def build_zone_map(network: RoadNetwork, data_dir: Path) -> ZoneMap:
    """Assign every node of ``network`` to a Manhattan zone (rule in the module docstring)."""
    ids, names, polys = load_zone_polygons(data_dir)
    return zone_map(network, ids, names, polys, data_file(data_dir, "manhattan/points.csv"), "Manhattan zone")


def zone_map(
    network: RoadNetwork,
    ids: np.ndarray,
    names: list[str],
    polys: list,
    nodes_file: Path | str,
    what: str = "zone",
    node_names: list[str] | None = None,
) -> ZoneMap:
    """Every node's zone by the module docstring's rule; ``ids`` ascending, polygons in longitude and
    latitude; a node too far outside every zone is refused, naming ``nodes_file`` and the node (its
    row there, or its name in ``node_names``)."""
    n_zones = len(ids)
    points = shapely.points(network.lon, network.lat)
    tree = shapely.STRtree(polys)
    node_idx, zone_idx = tree.query(points, predicate="covered_by")
    # lowest id wins on shared borders: zones are sorted by id, so take the minimum index
    node_zone = np.full(network.n_nodes, n_zones, dtype=np.int64)
    np.minimum.at(node_zone, node_idx, zone_idx)
    n_cover = np.bincount(node_idx, minlength=network.n_nodes)
    status = np.where(n_cover > 1, "boundary", "interior").astype(object)

    polys_m = [shapely.transform(p, lambda xy: np.column_stack(network.project(xy[:, 0], xy[:, 1]))) for p in polys]
    outside = np.flatnonzero(n_cover == 0)
    if len(outside):
        pts_m = shapely.points(network.x_m[outside], network.y_m[outside])
        dist = np.stack([shapely.distance(pts_m, p) for p in polys_m], axis=1)
        nearest = dist.argmin(axis=1)
        too_far = dist[np.arange(len(outside)), nearest] > MAX_OUTSIDE_DISTANCE_M
        if too_far.any():
            k = outside[np.flatnonzero(too_far)[0]]
            node = network.node_id[k] if node_names is None else repr(node_names[k])
            raise DataError(
                nodes_file,
                f"node {node} lies {dist[np.flatnonzero(too_far)[0]].min():.0f} m outside every "
                f"{what} (limit {MAX_OUTSIDE_DISTANCE_M:.0f} m)",
                row=int(k) + 1 if node_names is None else None,
            )
        node_zone[outside] = nearest
        status[outside] = "outside_nearest"

    zone_nodes: list[np.ndarray] = []
    empty = np.zeros(n_zones, dtype=bool)
    for z in range(n_zones):
        members = np.flatnonzero(node_zone == z).astype(np.int32)
        if len(members) == 0:
            empty[z] = True
            rep = polys_m[z].representative_point()
            d2 = (network.x_m - rep.x) ** 2 + (network.y_m - rep.y) ** 2
            members = np.array([int(np.argmin(d2))], dtype=np.int32)
        zone_nodes.append(members)
    return ZoneMap(
        location_id=ids,
        name=names,
        polygons_wgs84=polys,
        node_zone=node_zone.astype(np.int32),
        node_status=status.astype(str),
        zone_nodes=zone_nodes,
        empty_zone=empty,
    )
