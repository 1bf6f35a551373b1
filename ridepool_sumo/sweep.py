"""Many runs through one executor interface (DESIGN.md, "Many runs").

``python -m ridepool_sumo.sweep --policies myopic,nm-beta,nm-rl --fleets 700,1000,1500,2000
--dates 2024-02-22 --out results/sweep`` runs the grid (a local process pool by default) and
prints / writes (``comparison.csv``) the KPIs of every run.

A run is a pure function of its config, so a sweep is a map of :func:`execute_task` over tasks.
:class:`LocalExecutor` maps over a local process pool (the default); any object with the same
``map`` method can stand in for it, e.g. a thin wrapper over an existing distributed engine.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import itertools
import logging
import os
import sys
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
from tqdm import tqdm

from ridepool_sumo.cli import add_data_dir_option, setup_logging
from ridepool_sumo.metrics import KPI_ROWS
from ridepool_sumo.run import RunConfig, default_out, execute_run

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RunTask:
    config: RunConfig
    out: str
    overwrite: bool = False


def execute_task(task: RunTask) -> tuple[str, dict]:
    """Run one task in this process; returns (run folder, summary)."""
    folder, summary = execute_run(task.config, Path(task.out), overwrite=task.overwrite, progress=False)
    return str(folder), summary


class LocalExecutor:
    """A process pool on this machine; results come back in task order."""

    def __init__(self, workers: int | None = None):
        self.workers = max(1, workers or (os.cpu_count() or 1))

    def map(self, fn: Callable, items: Iterable, desc: str = "runs") -> list:
        items = list(items)
        if self.workers == 1 or len(items) == 1:
            return [fn(item) for item in tqdm(items, desc=desc, unit="run")]
        with concurrent.futures.ProcessPoolExecutor(max_workers=min(self.workers, len(items))) as pool:
            futures = [pool.submit(fn, item) for item in items]
            for _ in tqdm(concurrent.futures.as_completed(futures), total=len(futures), desc=desc, unit="run"):
                pass
            return [f.result() for f in futures]


def run_many(tasks: list[RunTask], executor: LocalExecutor | None = None) -> list[tuple[str, dict]]:
    return (executor or LocalExecutor()).map(execute_task, tasks)


def _csv_list(text: str, cast=str) -> list:
    return [cast(x.strip()) for x in text.split(",") if x.strip()]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m ridepool_sumo.sweep", description="Run a grid of simulations and compare their KPIs.")
    p.add_argument("--policies", default="myopic", help="comma-separated policies")
    p.add_argument("--fleets", default="1000", help="comma-separated fleet sizes")
    p.add_argument("--dates", default="2024-02-22", help="comma-separated dates")
    p.add_argument("--backends", default="static", help="comma-separated backends (static, sumo)")
    p.add_argument("--rebalancing", default="none", help="comma-separated rebalancing policies (none, rejection, rl)")
    p.add_argument("--start", default="00:00")
    p.add_argument("--end", default="24:00")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--lambda", dest="lam", type=float, default=None, help="λ of the nm-rl runs (default: the measured one)")
    p.add_argument("--workers", type=int, default=None, help="parallel runs (default: all cores)")
    p.add_argument("--out", type=Path, required=True, help="folder for the run folders and comparison.csv")
    p.add_argument("--overwrite", action="store_true")
    add_data_dir_option(p)
    args = p.parse_args(argv)
    setup_logging()
    grid = itertools.product(_csv_list(args.dates), _csv_list(args.backends), _csv_list(args.policies), _csv_list(args.rebalancing), _csv_list(args.fleets, int))
    tasks = []
    for date, backend, policy, rebalancing, fleet in grid:
        config = RunConfig(date=date, start=args.start, end=args.end, fleet=fleet, policy=policy, rebalancing=rebalancing, backend=backend, seed=args.seed, lam=args.lam, data_dir=args.data_dir)
        tasks.append(RunTask(config, str(args.out / default_out(config).name), overwrite=args.overwrite))
    results = run_many(tasks, LocalExecutor(args.workers))
    rows = []
    for task, (folder, summary) in zip(tasks, results):
        c = task.config
        rows.append({"date": c.date, "backend": c.backend, "policy": c.policy, "rebalancing": c.rebalancing, "fleet": c.fleet, **{k: summary.get(k) for k, _, _ in KPI_ROWS}, "wall_time_s": summary["wall_time_s"], "run": folder})
    table = pd.DataFrame(rows)
    table.to_csv(args.out / "comparison.csv", index=False)
    show = table.assign(service_rate=table["service_rate"] * 100, mean_wait_min=table["mean_wait_s"] / 60, mean_in_vehicle_min=table["mean_in_vehicle_s"] / 60)
    cols = ["date", "backend", "policy", "rebalancing", "fleet", "service_rate", "mean_wait_min", "mean_in_vehicle_min", "vmt_per_passenger_min", "relocation_vehicle_minutes", "wall_time_s"]
    print(show[cols].to_string(index=False, float_format=lambda x: f"{x:.2f}"))
    print(f"written: {args.out / 'comparison.csv'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
