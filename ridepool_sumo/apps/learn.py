"""Learn V(t, z) offline: simulate the learning days with a large fleet, then n-step TD.

``python -m ridepool_sumo.learn --backend static --fleet 7000 --policy myopic --dates D1,D2,...
--out values/NAME`` runs one full day per date (in parallel, local process pool) and learns from
them in date order; ``--from-runs DIR ...`` learns from existing run folders instead. Static runs
are read from their events, SUMO runs from their FCD output plus the assignment log.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from ridepool_sumo.apps.cli import add_data_dir_option, add_debug_option, guarded, positive_int, setup_logging
from ridepool_sumo.apps.study.executors import LocalExecutor
from ridepool_sumo.apps.study.grid import run_name
from ridepool_sumo.apps.study.runner import run_configs
from ridepool_sumo.data.trip_file import trip_dates
from ridepool_sumo.data.zones import ZoneMap
from ridepool_sumo.errors import UsageError
from ridepool_sumo.inputs import load_inputs
from ridepool_sumo.learning.dates import LEARNING_DATES
from ridepool_sumo.learning.episodes import Episodes, episodes_from_events, episodes_from_fcd
from ridepool_sumo.learning.td import TDConfig, ValueTable, learn_day
from ridepool_sumo.learning.values_io import save_values
from ridepool_sumo.paths import SCENARIOS_DIR, check_output
from ridepool_sumo.results import git_commit, package_versions, read_tables
from ridepool_sumo.run_config import DEFAULT_SCENARIO, RunConfig, make_run_config
from ridepool_sumo.scenario.spec import read_spec
from ridepool_sumo.sumo_io.outputs import FCD_FILE

log = logging.getLogger(__name__)
DEFAULT_FLEET = 7000
DEFAULT_POLICY = "myopic"
DEFAULT_BACKEND = "static"


def episodes_of_run(run_dir: Path, manifest: dict, zones: ZoneMap, config: TDConfig) -> Episodes:
    """One reader per source: a SUMO run's FCD (+ assignments), any other run's events."""
    date = manifest["config"]["date"]
    if manifest["backend"] == "sumo":
        from ridepool_sumo.scenario import build_scenario
        from ridepool_sumo.sim.sumo.statistics import fcd_nodes

        scenario = build_scenario(manifest["config"].get("scenario", "manhattan"), manifest.get("data_dir"))
        tables = read_tables(run_dir, ("assignments",))
        fcd = pd.read_parquet(Path(run_dir) / "sumo" / FCD_FILE)
        ep = episodes_from_fcd(
            fcd,
            fcd_nodes(scenario, fcd),
            tables["assignments"],
            zones.node_zone,
            manifest["config"]["fleet"],
            date,
            config.interval_s,
            config.n_intervals,
        )
    else:
        ep = episodes_from_events(
            read_tables(run_dir, ("positions", "assignments")), date, config.interval_s, config.n_intervals
        )
    return ep


def learn_from_runs(run_dirs: list[Path], zones: ZoneMap, config: TDConfig) -> tuple[ValueTable, list[dict]]:
    """Learn one table from runs taken in date order; returns it and per-day records."""
    manifests = [(json.loads((Path(d) / "manifest.json").read_text()), Path(d)) for d in run_dirs]
    table = ValueTable.zeros(zones.n_zones, config)
    records = []
    for manifest, run_dir in sorted(manifests, key=lambda m: m[0]["config"]["date"]):
        date = manifest["config"]["date"]
        t0 = time.perf_counter()
        episodes = episodes_of_run(run_dir, manifest, zones, config)
        t1 = time.perf_counter()
        learn_day(table, episodes)
        t2 = time.perf_counter()
        summary = json.loads((run_dir / "summary.json").read_text())
        records.append(
            {
                "date": date,
                "run": str(run_dir),
                "backend": manifest["backend"],
                "fleet": manifest["config"]["fleet"],
                "policy": manifest["config"]["policy"],
                "requests": summary["requests"],
                "rejected": summary["rejected"],
                "event_digests": manifest.get("event_digests", {}),
                "read_s": round(t1 - t0, 3),
                "learn_s": round(t2 - t1, 3),
                "max_value_after": float(table.value.max()),
            }
        )
        log.info(
            "%s: %d rejected of %d; episodes read %.1f s, learned %.2f s; max V %.3f",
            date,
            summary["rejected"],
            summary["requests"],
            t1 - t0,
            t2 - t1,
            table.value.max(),
        )
    return table, records


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m ridepool_sumo.learn", description=__doc__.splitlines()[0])
    p.add_argument("--backend", choices=("static", "sumo"), default=DEFAULT_BACKEND)
    p.add_argument(
        "--fleet",
        type=int,
        default=DEFAULT_FLEET,
        help=f"fleet of the learning runs (default {DEFAULT_FLEET}: no rejections)",
    )
    p.add_argument("--policy", default=DEFAULT_POLICY, help="fixed policy of the learning runs")
    p.add_argument(
        "--dates",
        default=None,
        help="comma-separated dates (default: the paper's 14 learning days; a city: its trips file's dates)",
    )
    p.add_argument(
        "--scenario", default=DEFAULT_SCENARIO, help="the city of the learning runs (a scenario under sumo_scenarios/)"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--start",
        default="00:00",
        help="window of the learning runs (default the whole day; a window learns only its intervals)",
    )
    p.add_argument("--end", default="24:00")
    p.add_argument("--n", type=int, default=TDConfig.n, help="steps of the TD return")
    p.add_argument("--gamma", type=float, default=TDConfig.gamma, help="discount per 5-minute interval")
    p.add_argument(
        "--from-runs", nargs="+", type=Path, default=None, help="learn from these run folders instead of simulating"
    )
    p.add_argument(
        "--runs-dir",
        type=Path,
        default=None,
        help="keep (and reuse) the learning runs here (default: a temporary folder)",
    )
    p.add_argument("--workers", type=positive_int, default=None, help="parallel simulations (default: all cores)")
    p.add_argument("--out", type=Path, required=True, help="value table folder to write")
    add_data_dir_option(p)
    add_debug_option(p)
    return p


def learning_configs(args: argparse.Namespace, interval_s: float) -> dict[str, RunConfig]:
    """The learning runs, one per ``--dates`` date, by run name (each checked: a bad date is one line)."""
    dates = [d.strip() for d in args.dates.split(",") if d.strip()] if args.dates else default_dates(args.scenario)
    if not dates:
        raise UsageError(
            f"--dates: scenario {args.scenario}'s trips have no dates (one day for all); name the days to learn on"
        )
    common = {
        "start": args.start,
        "end": args.end,
        "fleet": args.fleet,
        "policy": args.policy,
        "backend": args.backend,
        "scenario": args.scenario,
    }
    made = (
        make_run_config(
            {"date": d, **common, "seed": args.seed, "positions_period_s": interval_s, "data_dir": args.data_dir}
        )
        for d in dates
    )
    return {run_name(c): c for c in made}


def default_dates(scenario: str) -> list[str]:
    """The paper's learning days, or every date of a city's trips file."""
    city = read_spec(scenario, SCENARIOS_DIR).city
    return list(LEARNING_DATES) if city is None else trip_dates(city.trips_file)


@guarded(
    "python -m ridepool_sumo.learn",
    on_interrupt="no value table written (finished learning runs are kept with --runs-dir)",
)
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    check_output(args.out, "--out", args.data_dir)
    setup_logging()
    config = TDConfig(n=args.n, gamma=args.gamma)
    configs = {} if args.from_runs else learning_configs(args, config.interval_s)  # checked before anything runs
    inputs = load_inputs(args.data_dir, scenario=args.scenario)
    with tempfile.TemporaryDirectory(prefix="learning-runs-") as tmp:
        if args.from_runs:
            run_dirs = list(args.from_runs)
            simulated = None
        else:
            root = args.runs_dir or Path(tmp)
            t0 = time.perf_counter()
            done = run_configs(configs, root, LocalExecutor(args.workers), desc="learning runs")
            if done.failed:
                raise SystemExit(f"learning run {next(iter(done.failed))} failed: {next(iter(done.failed.values()))}")
            run_dirs = [root / name for name in configs]
            simulated = time.perf_counter() - t0
        table, records = learn_from_runs(run_dirs, inputs.zones, config)
        manifest = {
            "made_by": "python -m ridepool_sumo.learn " + " ".join(argv if argv is not None else sys.argv[1:]),
            "backend": args.backend if not args.from_runs else sorted({r["backend"] for r in records}),
            "fleet": args.fleet if not args.from_runs else sorted({r["fleet"] for r in records}),
            "policy": args.policy if not args.from_runs else sorted({r["policy"] for r in records}),
            "dates": [r["date"] for r in records],
            "seed": args.seed,
            "scenario": args.scenario,
            "window": [args.start, args.end],
            "source_runs": records,
            "simulation_wall_s": simulated,
            "versions": package_versions(),
            "git_commit": git_commit(),
        }
        save_values(table, args.out, manifest, inputs.zones.location_id)
    learn_times = [r["learn_s"] + r["read_s"] for r in records]
    print(
        f"value table: {args.out} ({len(records)} days; max V {table.value.max():.3f}; visited states {int((table.count > 0).sum())} of {table.count.size})"
    )
    print(
        f"learning per day: mean {np.mean(learn_times):.2f} s (read episodes + TD); rejections per day: {[r['rejected'] for r in records]}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
