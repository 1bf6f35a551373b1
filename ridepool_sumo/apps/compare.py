"""Side-by-side KPIs of several runs: ``python -m ridepool_sumo.compare RUN_A RUN_B ... [--csv FILE]``.

Typical use: the static-link-time baseline against SUMO for the same scenario, date, window,
fleet, seed and policy. Differences in those settings are printed, so a comparison of unlike runs
is visible as such.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import pandas as pd

from ridepool_sumo.apps.cli import add_debug_option, guarded
from ridepool_sumo.errors import DataError
from ridepool_sumo.metrics import KPI_ROWS, kpi_table, kpis_by_hour
from ridepool_sumo.paths import check_output
from ridepool_sumo.results import read_tables

SAME_KEYS = ("date", "start", "end", "fleet", "seed", "policy", "backend", "plan_times", "demand_file", "tlc_file")


def load_summaries(runs: list[Path]) -> tuple[dict[str, dict], dict[str, dict]]:
    summaries, configs = {}, {}
    for run in runs:
        run = Path(run)
        for name in ("summary.json", "manifest.json"):
            if not (run / name).is_file():
                raise DataError(run, f"not a run folder ({name} missing)")
        label = run.name
        summaries[label] = json.loads((run / "summary.json").read_text())
        configs[label] = json.loads((run / "manifest.json").read_text())["config"]
    return summaries, configs


def short_labels(names: list[str], width: int = 24) -> list[str]:
    """The run names, or A, B, C, ... when some name would make a column wider than ``width``."""
    if all(len(n) <= width for n in names):
        return names
    return [chr(ord("A") + i) if i < 26 else f"R{i + 1}" for i in range(len(names))]


def comparison_frame(summaries: dict[str, dict]) -> pd.DataFrame:
    keys = [k for k, _, _ in KPI_ROWS] + ["wall_time_s"]
    return pd.DataFrame({name: {k: s.get(k) for k in keys} for name, s in summaries.items()})


@guarded("python -m ridepool_sumo.compare")
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ridepool_sumo.compare", description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--csv", type=Path, default=None, help="also write the table as CSV")
    parser.add_argument("--by-hour", action="store_true", help="also KPIs per clock hour of submission, run beside run")
    add_debug_option(parser)
    args = parser.parse_args(argv)
    if args.csv is not None:
        check_output(args.csv, "--csv")
    summaries, configs = load_summaries(args.runs)
    labels = short_labels(list(summaries))
    if labels != list(summaries):
        print("runs:")
        for label, name in zip(labels, summaries):
            print(f"  {label} = {name}")
    differing = {
        k: [configs[n].get(k) for n in configs]
        for k in SAME_KEYS
        if len({json.dumps(configs[n].get(k)) for n in configs}) > 1
    }
    if differing:
        print(f"settings that differ ({' | '.join(labels)}):")
        for key, values in differing.items():
            print(f"  {key:>12}: " + " | ".join(map(str, values)))
    print(kpi_table(dict(zip(labels, summaries.values()))))
    if args.by_hour:
        print()
        print(hourly_comparison(args.runs).to_string(float_format=lambda x: f"{x:.3f}"))
    if args.csv:
        comparison_frame(summaries).to_csv(args.csv)
        print(f"written: {args.csv}")
    return 0


def hourly_comparison(runs: list[Path]) -> pd.DataFrame:
    """:func:`kpis_by_hour` of each run, columns (KPI, run)."""
    frames = {Path(r).name: kpis_by_hour(read_tables(Path(r), ("requests", "legs"))) for r in runs}
    joined = pd.concat(frames, axis=1).swaplevel(axis=1)
    return joined[[(kpi, run) for kpi in next(iter(frames.values())).columns for run in frames]]


if __name__ == "__main__":
    sys.exit(main())
