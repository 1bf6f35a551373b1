"""Zones of any city: a GeoJSON or shapefile of polygons with an id field.

GeoJSON is longitude/latitude by its standard; a shapefile's coordinates are taken in the
projection its ``.prj`` names (longitude/latitude without one). Ids may be numbers or text: zones
are ordered by id (numerically when every id is a whole number), a value table's rows follow that
order, and a zone's id is kept as its name. Nodes are assigned to zones by the rule of
:mod:`.zones`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import shape

from ridepool_sumo.data.roads import RoadNetwork
from ridepool_sumo.data.zones import ZoneMap, zone_map
from ridepool_sumo.errors import DataError

ZONE_SUFFIXES = (".geojson", ".json", ".shp")


def read_zone_file(path: Path, id_field: str) -> tuple[list, list[shapely.Geometry]]:
    """The id and polygon (longitude/latitude) of every feature, in file order."""
    path = Path(path)
    if path.suffix.lower() not in ZONE_SUFFIXES:
        raise DataError(path, f"zones must be GeoJSON or a shapefile ({', '.join(ZONE_SUFFIXES)})")
    if not path.is_file():
        raise DataError(path, "file not found")
    features = _shapefile_features(path) if path.suffix.lower() == ".shp" else _geojson_features(path)
    ids, polys = [], []
    for i, (props, geometry) in enumerate(features):
        if props.get(id_field) in (None, ""):
            raise DataError(path, f"feature without a {id_field!r} property", row=i + 1, column=id_field)
        geom = shape(geometry)
        if geom.is_empty or not geom.is_valid or geom.geom_type not in ("Polygon", "MultiPolygon"):
            raise DataError(path, "not a valid (multi)polygon", row=i + 1, column="geometry")
        ids.append(props[id_field])
        polys.append(geom)
    if not ids:
        raise DataError(path, "no zones")
    return ids, polys


def city_zone_map(network: RoadNetwork, path: Path, id_field: str, node_names: list[str]) -> ZoneMap:
    """The zones of ``path`` and every node's zone; numeric ids are kept, text ids numbered 1..Z."""
    ids, polys = read_zone_file(path, id_field)
    whole = all(isinstance(i, int) or (isinstance(i, str) and i.strip().lstrip("-").isdigit()) for i in ids)
    keys = [int(i) for i in ids] if whole else [str(i) for i in ids]
    order = sorted(range(len(keys)), key=keys.__getitem__)
    sorted_keys = [keys[k] for k in order]
    for a, b in zip(sorted_keys, sorted_keys[1:]):
        if a == b:
            raise DataError(path, f"zone id {a!r} appears twice", column=id_field)
    location_id = np.array(sorted_keys if whole else range(1, len(keys) + 1), dtype=np.int64)
    names = [str(keys[k]) for k in order]
    return zone_map(network, location_id, names, [polys[k] for k in order], path, "zone", node_names)


def _geojson_features(path: Path) -> list[tuple[dict, dict]]:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        return [(f.get("properties") or {}, f["geometry"]) for f in doc["features"]]
    except (ValueError, KeyError, TypeError) as exc:
        raise DataError(path, f"not a GeoJSON FeatureCollection: {exc}") from None


def _shapefile_features(path: Path) -> list[tuple[dict, dict]]:
    import shapefile
    from pyproj import CRS, Transformer

    try:
        with shapefile.Reader(str(path)) as reader:
            rows = [(rec.record.as_dict(), rec.shape.__geo_interface__) for rec in reader.iterShapeRecords()]
    except shapefile.ShapefileException as exc:
        raise DataError(path, f"not a readable shapefile: {exc}") from None
    prj = path.with_suffix(".prj")
    if not prj.is_file():
        return rows
    to_lonlat = Transformer.from_crs(CRS.from_wkt(prj.read_text()), "EPSG:4326", always_xy=True).transform
    return [
        (props, shapely.geometry.mapping(shapely.transform(shape(geom), lambda xy: np.column_stack(to_lonlat(*xy.T)))))
        for props, geom in rows
    ]


def grid_zones(network: RoadNetwork, cell_m: float) -> dict:
    """Square zones of ``cell_m`` metres over the network (those holding a node), as a GeoJSON
    FeatureCollection with ids 1..Z row by row from the south-west: zones for a city that has none."""
    from pyproj import Transformer

    x0, y0 = network.x_m.min() - 1.0, network.y_m.min() - 1.0
    col = ((network.x_m - x0) // cell_m).astype(int)
    row = ((network.y_m - y0) // cell_m).astype(int)
    cells = sorted(set(zip(row.tolist(), col.tolist())))
    to_lonlat = Transformer.from_crs(network.crs, "EPSG:4326", always_xy=True).transform
    dx, dy = network.crs_offset_m
    features = []
    for k, (r, c) in enumerate(cells):
        xs = x0 + cell_m * np.array([c, c + 1, c + 1, c, c]) - dx
        ys = y0 + cell_m * np.array([r, r, r + 1, r + 1, r]) - dy
        lon, lat = to_lonlat(xs, ys)
        ring = [[round(float(a), 7), round(float(b), 7)] for a, b in zip(lon, lat)]
        features.append(
            {"type": "Feature", "properties": {"id": k + 1}, "geometry": {"type": "Polygon", "coordinates": [ring]}}
        )
    return {"type": "FeatureCollection", "features": features}
