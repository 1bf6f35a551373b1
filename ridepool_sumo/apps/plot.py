"""Pictures of value tables and of runs.

``python -m ridepool_sumo.plot values FILE --hours 8,13,18 --out DIR``: the learned state values
V(t, z) as zone heatmaps on the TLC taxi-zone polygons, one panel per hour (the value of the
5-minute interval starting on the hour), on one shared colour scale.

``python -m ridepool_sumo.plot run RUN [RUN ...] --out DIR [--hours 8,18] [--format svg]``: per
hour requests / served / rejected and mean wait; the fleet's state over the day (idle, relocating,
to pickup, with passengers); occupancy; maps of rejections and idle vehicles by zone at the chosen
hours. Several runs are drawn side by side or overlaid. Everything is computed from the events.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.collections import PatchCollection  # noqa: E402
from matplotlib.patches import Polygon as PolygonPatch  # noqa: E402

from ridepool_sumo.apps.cli import add_data_dir_option, add_debug_option, guarded, setup_logging  # noqa: E402
from ridepool_sumo.data.zones import ZoneMap  # noqa: E402
from ridepool_sumo.errors import UsageError  # noqa: E402
from ridepool_sumo.inputs import load_map  # noqa: E402
from ridepool_sumo.learning.td import ValueTable  # noqa: E402
from ridepool_sumo.learning.values_io import load_values  # noqa: E402
from ridepool_sumo.paths import (
    check_output,  # noqa: E402
)
from ridepool_sumo.results import read_tables  # noqa: E402
from ridepool_sumo.run_config import DEFAULT_SCENARIO  # noqa: E402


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
        coll = PatchCollection(
            [PolygonPatch(p.get_xy(), closed=True) for p in patches], cmap="viridis", edgecolor="white", linewidth=0.3
        )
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


FLEET_STATES = ("idle", "relocating", "to pickup", "with passengers")
STATE_COLOURS = ("#bdbdbd", "#9e9ac8", "#fdae6b", "#3182bd")


def fleet_states(positions: pd.DataFrame, legs: pd.DataFrame) -> pd.DataFrame:
    """Vehicles per state at each recorded time: with passengers (load > 0), relocating (on a
    relocation leg), to pickup (stops ahead, empty), idle (no stops)."""
    pos = positions.sort_values("t_s", kind="stable")
    reloc = legs.loc[legs["relocation"], ["vehicle", "t_depart_s", "t_arrive_s"]].sort_values("t_depart_s")
    joined = pd.merge_asof(pos, reloc, left_on="t_s", right_on="t_depart_s", by="vehicle", direction="backward")
    relocating = (joined["t_s"] < joined["t_arrive_s"]).to_numpy()
    state = np.select([pos["load"].to_numpy() > 0, relocating, pos["n_stops"].to_numpy() > 0], [3, 1, 2], 0)
    counts = pd.crosstab(pos["t_s"].to_numpy(), state).reindex(columns=range(4), fill_value=0)
    counts.columns = list(FLEET_STATES)
    counts.index.name = "t_s"
    return counts


def hourly_requests(requests: pd.DataFrame) -> pd.DataFrame:
    """Per clock hour of submission: requests, served, rejected, mean wait of the served [min]."""
    hour = (requests["t_submit_s"] // 3600).astype(int)
    served = requests["status"] == "served"
    wait = (requests["t_pickup_s"] - requests["t_submit_s"]).where(served) / 60.0
    frame = pd.DataFrame({"hour": hour, "served": served, "rejected": requests["status"] == "rejected", "wait": wait})
    g = frame.groupby("hour")
    return pd.DataFrame(
        {
            "requests": g.size(),
            "served": g["served"].sum(),
            "rejected": g["rejected"].sum(),
            "mean_wait_min": g["wait"].mean(),
        }
    )


def by_zone_at(values: pd.Series, zones_of: pd.Series, n_zones: int) -> np.ndarray:
    return np.bincount(zones_of.to_numpy(), weights=values.to_numpy(), minlength=n_zones)[:n_zones]


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path


def plot_runs(runs: list[Path], zones: ZoneMap, hours: list[int], out_dir: Path, fmt: str = "png") -> list[Path]:
    """The run figures (see the module docstring); returns the files written."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    names = [Path(r).name for r in runs]
    tables = [read_tables(r, ("requests", "legs", "positions")) for r in runs]
    written = []

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    hourly = [hourly_requests(t["requests"]) for t in tables]
    for name, h in zip(names, hourly):
        (line,) = ax1.plot(h.index, h["requests"], lw=2, label=f"requests ({name})" if len(runs) > 1 else "requests")
        ax1.plot(h.index, h["served"], ls="--", color=line.get_color(), label="served")
        ax1.plot(h.index, h["rejected"], ls=":", color=line.get_color(), label="rejected")
        ax2.plot(h.index, h["mean_wait_min"], marker=".", color=line.get_color(), label=name)
    ax1.set_ylabel("requests per hour")
    ax1.set_title("Requests, served and rejected by hour of submission")
    ax1.legend(fontsize=8, ncol=len(runs))
    ax2.set_ylabel("mean wait of served [min]")
    ax2.set_xlabel("hour of day (of submission)")
    hours_seen = [int(hour) for h in hourly for hour in h.index]
    first, last = min(hours_seen), max(hours_seen)
    ax2.set_xlim(first - 0.5, last + 0.5)
    ax2.set_xticks(range(first, last + 1, 1 if last - first < 12 else 2))
    if len(runs) > 1:
        ax2.legend(fontsize=8)
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
    written.append(_save(fig, out_dir / f"hourly.{fmt}"))

    fig, axes = plt.subplots(len(runs), 1, figsize=(10, 3.2 * len(runs)), squeeze=False, sharex=True)
    for ax, name, t in zip(axes[:, 0], names, tables):
        states = fleet_states(t["positions"], t["legs"])
        ax.stackplot(states.index / 3600.0, states.T.to_numpy(), labels=FLEET_STATES, colors=STATE_COLOURS)
        ax.set_ylabel("vehicles")
        ax.set_title(f"Fleet state: {name}")
        ax.margins(x=0)
    axes[0, 0].legend(loc="upper left", fontsize=8, ncol=4)
    axes[-1, 0].set_xlabel("hour of day")
    written.append(_save(fig, out_dir / f"fleet_state.{fmt}"))

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for name, t in zip(names, tables):
        pos = t["positions"]
        g = pos.groupby("t_s")["load"]
        ax1.plot(g.sum().index / 3600.0, g.sum(), label=name)
        carrying = pos[pos["load"] > 0].groupby("t_s")["load"].mean()
        ax2.plot(carrying.index / 3600.0, carrying, label=name)
    ax1.set_ylabel("passengers on board")
    ax1.set_title("Occupancy")
    ax2.set_ylabel("mean load of vehicles\nwith passengers")
    ax2.set_xlabel("hour of day")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    written.append(_save(fig, out_dir / f"occupancy.{fmt}"))

    patches, owner = _zone_patches(zones)
    for what in ("rejections", "idle vehicles"):
        fig, axes = plt.subplots(len(runs), len(hours), figsize=(3.2 * len(hours), 5.5 * len(runs)), squeeze=False)
        grids = []
        for t in tables:
            req, pos = t["requests"], t["positions"]
            row = []
            for hour in hours:
                if what == "rejections":
                    rej = req[(req["status"] == "rejected") & ((req["t_submit_s"] // 3600) == hour)]
                    row.append(by_zone_at(pd.Series(np.ones(len(rej))), rej["origin_zone"].astype(int), zones.n_zones))
                else:
                    at = pos[
                        pos["t_s"]
                        == pos["t_s"].iloc[np.searchsorted(pos["t_s"].to_numpy(), hour * 3600.0).clip(0, len(pos) - 1)]
                    ]
                    idle = at[(at["load"] == 0) & (at["n_stops"] == 0)]
                    row.append(by_zone_at(pd.Series(np.ones(len(idle))), idle["zone"].astype(int), zones.n_zones))
            grids.append(row)
        vmax = max(1.0, max(float(g.max()) for row in grids for g in row))
        for r, (name, row) in enumerate(zip(names, grids)):
            for c, (hour, values) in enumerate(zip(hours, row)):
                ax = axes[r, c]
                coll = PatchCollection(
                    [PolygonPatch(p.get_xy(), closed=True) for p in patches],
                    cmap="magma_r" if what == "rejections" else "Greens",
                    edgecolor="grey",
                    linewidth=0.3,
                )
                coll.set_array(values[owner])
                coll.set_clim(0.0, vmax)
                ax.add_collection(coll)
                ax.autoscale_view()
                ax.set_aspect(1.0 / np.cos(np.radians(40.78)))
                ax.set_axis_off()
                when = f"{hour:02d}:00-{hour + 1:02d}:00" if what == "rejections" else f"{hour:02d}:00"
                ax.set_title(f"{when}: {values.sum():,.0f}", fontsize=9)
            if len(runs) > 1:  # the run's name down the left of its row
                axes[r, 0].text(
                    -0.05, 0.5, name, rotation=90, ha="right", va="center", fontsize=8, transform=axes[r, 0].transAxes
                )
        fig.colorbar(coll, ax=axes.ravel().tolist(), shrink=0.5, label=f"{what} per zone")
        fig.suptitle(f"{what.capitalize()} by zone" + (f": {names[0]}" if len(runs) == 1 else ""))
        written.append(_save(fig, out_dir / f"map_{what.replace(' ', '_')}.{fmt}"))
    return written


def _hours(text: str) -> list[int]:
    try:
        hours = [int(h) for h in text.split(",") if h.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not comma-separated clock hours: {text!r}") from None
    if not hours or any(not 0 <= h < 24 for h in hours):
        raise argparse.ArgumentTypeError(f"clock hours must be 0..23, got {text!r}")
    return hours


@guarded("python -m ridepool_sumo.plot")
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m ridepool_sumo.plot", description="Pictures of value tables and runs."
    )
    sub = parser.add_subparsers(dest="what", required=True)
    v = sub.add_parser("values", help="zone heatmaps of a value table")
    v.add_argument("file", type=Path, help="value table folder (or its values.parquet)")
    v.add_argument("--hours", type=_hours, default=[8, 13, 18], help="comma-separated clock hours (default 8,13,18)")
    v.add_argument("--out", type=Path, required=True)
    add_data_dir_option(v)
    r = sub.add_parser("run", help="hourly service, fleet state, occupancy and zone maps of runs")
    r.add_argument("runs", type=Path, nargs="+", help="run folders (several: overlaid or side by side)")
    r.add_argument("--hours", type=_hours, default=[8, 18], help="clock hours of the zone maps (default 8,18)")
    r.add_argument("--format", choices=("png", "svg"), default="png", help="image format (default png)")
    r.add_argument(
        "--out",
        type=Path,
        default=None,
        help="folder for the figures (default: RUN/figures for one run, else required)",
    )
    add_data_dir_option(r)
    for sp in sub.choices.values():
        add_debug_option(sp)
    args = parser.parse_args(argv)
    if getattr(args, "out", None) is not None:
        check_output(args.out, "--out")
    setup_logging()
    if args.what == "values":
        table, manifest = load_values(args.file)
        zones = load_map(args.data_dir, scenario=manifest.get("scenario", DEFAULT_SCENARIO)).zones
        written = plot_value_maps(table, zones, args.hours, args.out, f"V(t, z) after {len(table.days)} day(s)")
    else:
        for run in args.runs:
            if not (run / "manifest.json").is_file():
                raise UsageError(f"{run}: not a run folder (no manifest.json)")
        if args.out is None and len(args.runs) > 1:
            raise UsageError("--out is required with several runs")
        cities = {json.loads((run / "manifest.json").read_text())["config"]["scenario"] for run in args.runs}
        if len(cities) > 1:
            raise UsageError(f"runs of different cities ({', '.join(sorted(cities))}): plot each city's runs apart")
        zones = load_map(args.data_dir, scenario=cities.pop()).zones
        written = plot_runs(args.runs, zones, args.hours, args.out or args.runs[0] / "figures", args.format)
    for path in written:
        print(f"written: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
