"""Pictures: ``python -m ridepool_sumo.plot values FILE --hours 8,13,18 --out DIR``.

Draws the learned state values V(t, z) as zone heatmaps on the TLC taxi-zone polygons, one panel
per hour (the value of the 5-minute interval starting on the hour), on one shared colour scale.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import PatchCollection  # noqa: E402
from matplotlib.patches import Polygon as PolygonPatch  # noqa: E402

from ridepool_sumo.cli import add_data_dir_option, setup_logging  # noqa: E402
from ridepool_sumo.data.roads import load_road_network  # noqa: E402
from ridepool_sumo.data.zones import ZoneMap, build_zone_map  # noqa: E402
from ridepool_sumo.learning.td import ValueTable  # noqa: E402
from ridepool_sumo.learning.values_io import load_values  # noqa: E402
from ridepool_sumo.paths import resolve_data_dir  # noqa: E402


def _zone_patches(zones: ZoneMap) -> tuple[list[PolygonPatch], list[int]]:
    patches, owner = [], []
    for z, geom in enumerate(zones.polygons_wgs84):
        for poly in getattr(geom, "geoms", [geom]):
            patches.append(PolygonPatch(np.asarray(poly.exterior.coords), closed=True))
            owner.append(z)
    return patches, owner


def plot_value_maps(table: ValueTable, zones: ZoneMap, hours: list[int], out_dir: Path, title: str = "") -> list[Path]:
    """One PNG per hour plus a side-by-side panel; returns the files written."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    per_hour = 3600.0 / table.config.interval_s
    rows = [int(round(h * per_hour)) for h in hours]
    vmax = float(max(table.value[rows].max(), 1e-9))
    patches, owner = _zone_patches(zones)
    written = []

    def draw(ax, row: int, hour: int):
        coll = PatchCollection([PolygonPatch(p.get_xy(), closed=True) for p in patches], cmap="viridis", edgecolor="white", linewidth=0.3)
        coll.set_array(table.value[row, owner])
        coll.set_clim(0.0, vmax)
        ax.add_collection(coll)
        ax.autoscale_view()
        ax.set_aspect(1.0 / np.cos(np.radians(40.78)))
        ax.set_axis_off()
        ax.set_title(f"{hour:02d}:00  (max {table.value[row].max():.2f})")
        return coll

    fig, axes = plt.subplots(1, len(hours), figsize=(4 * len(hours), 7), squeeze=False)
    for ax, row, hour in zip(axes[0], rows, hours):
        coll = draw(ax, row, hour)
    fig.colorbar(coll, ax=axes[0].tolist(), shrink=0.6, label="state value V(t, z)")
    if title:
        fig.suptitle(title)
    panel = out_dir / f"values_{'_'.join(f'{h:02d}' for h in hours)}.png"
    fig.savefig(panel, dpi=120, bbox_inches="tight")
    plt.close(fig)
    written.append(panel)
    for row, hour in zip(rows, hours):
        fig, ax = plt.subplots(figsize=(4, 7))
        coll = draw(ax, row, hour)
        fig.colorbar(coll, ax=ax, shrink=0.6, label="V(t, z)")
        path = out_dir / f"values_{hour:02d}00.png"
        fig.savefig(path, dpi=120, bbox_inches="tight")
        plt.close(fig)
        written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ridepool_sumo.plot", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="what", required=True)
    v = sub.add_parser("values", help="zone heatmaps of a value table")
    v.add_argument("file", type=Path, help="value table folder (or its values.parquet)")
    v.add_argument("--hours", default="8,13,18", help="comma-separated clock hours (default 8,13,18)")
    v.add_argument("--out", type=Path, required=True)
    add_data_dir_option(v)
    args = parser.parse_args(argv)
    setup_logging()
    hours = [int(h) for h in args.hours.split(",")]
    if any(not 0 <= h < 24 for h in hours):
        parser.error("--hours must be clock hours 0..23")
    table, manifest = load_values(args.file)
    root = resolve_data_dir(args.data_dir)
    zones = build_zone_map(load_road_network(root), root)
    title = f"V(t, z) after {len(table.days)} day(s)"
    for path in plot_value_maps(table, zones, hours, args.out, title):
        print(f"written: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
