"""Run one simulation from the command line (a thin shell over :mod:`ridepool_sumo.sim.simulation`).

``python -m ridepool_sumo.run --backend static --policy myopic --fleet 1000 --date 2024-02-22
--start 17:00 --end 18:00 --seed 0 --out results/demo``
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from ridepool_sumo.apps.cli import add_data_dir_option, add_debug_option, guarded, positive_int, setup_logging
from ridepool_sumo.audit import failed_checks
from ridepool_sumo.errors import UsageError
from ridepool_sumo.metrics import kpi_table
from ridepool_sumo.policies import POLICIES
from ridepool_sumo.policies.rebalancing import REBALANCERS
from ridepool_sumo.scenario.build import SCENARIOS_DIR
from ridepool_sumo.sim.simulation import BACKENDS, RunConfig, default_out, execute_run, validate


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m ridepool_sumo.run", description="Simulate one day (or window) of pooled ride-hailing dispatch."
    )
    p.add_argument(
        "--backend", choices=BACKENDS, default="static", help="what moves the vehicles (default: static link times)"
    )
    p.add_argument(
        "--policy",
        choices=sorted(POLICIES),
        default="myopic",
        help="matching policy (default myopic; nm-rl uses --values)",
    )
    p.add_argument("--fleet", type=positive_int, default=1000, help="number of vehicles (default 1000)")
    p.add_argument("--date", default="2024-02-22", help="service date YYYY-MM-DD (default: the paper's first test day)")
    p.add_argument("--start", default="00:00", help="window start HH:MM; earlier requests are not simulated")
    p.add_argument(
        "--end", default="24:00", help="window end HH:MM; later requests are not simulated, the fleet drains"
    )
    p.add_argument("--seed", type=int, default=0, help="seed of demand synthesis and initial positions")
    p.add_argument("--beta", type=float, default=None, help="override the policy's β (NM-beta lookahead weight)")
    p.add_argument("--rebalancing", choices=REBALANCERS, default="none", help="idle-vehicle rebalancing (default none)")
    p.add_argument(
        "--rebalance-every",
        dest="rebalance_every_s",
        type=float,
        default=30.0,
        help="τ: seconds between rebalancing rounds",
    )
    p.add_argument(
        "--values", default=None, help="nm-rl / rl rebalancing: value table folder (default: the shipped 14-day table)"
    )
    p.add_argument(
        "--lambda",
        dest="lam",
        type=float,
        default=None,
        help="nm-rl: λ scaling the immediate cost gain (default: measured)",
    )
    p.add_argument(
        "--positions-period",
        dest="positions_period_s",
        type=float,
        default=30.0,
        help="seconds between recorded vehicle positions",
    )
    p.add_argument(
        "--link-times",
        choices=("daily", "hourly"),
        default="daily",
        help="static link times: daily mean (paper) or by clock hour",
    )
    known = ", ".join(sorted(d.name for d in SCENARIOS_DIR.iterdir() if (d / "scenario.toml").is_file()))
    p.add_argument(
        "--scenario", default="manhattan", help=f"SUMO scenario under sumo_scenarios/ (backend sumo): {known}"
    )
    p.add_argument(
        "--tt",
        dest="plan_times",
        choices=("sumo", "static"),
        default="sumo",
        help="backend sumo: plan with SUMO-measured (default) or static link times",
    )
    p.add_argument(
        "--tt-refresh-min",
        type=float,
        default=5.0,
        help="backend sumo: minutes between travel-time refreshes from SUMO",
    )
    p.add_argument(
        "--sumo-hourly-speeds",
        action="store_true",
        help="backend sumo: set link speeds from the data's hourly times every hour",
    )
    p.add_argument(
        "--demand", dest="demand_file", default=None, help="Requests parquet/CSV (default: calibrated generator)"
    )
    p.add_argument(
        "--tlc", dest="tlc_file", default=None, help="real TLC trip-record file to take the day's requests from"
    )
    p.add_argument(
        "--initial-positions", default=None, help="CSV vehicle,node_id of start positions (default: random nodes)"
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="run folder (default: results/<date>_<window>_<backend>_<policy>_f<fleet>_s<seed>)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing run folder")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (logs only)")
    add_data_dir_option(p)
    add_debug_option(p)
    return p


@guarded("python -m ridepool_sumo.run")
def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging()
    fields = {f.name for f in dataclasses.fields(RunConfig)}
    config = RunConfig(**{k: v for k, v in vars(args).items() if k in fields})
    try:
        validate(config)
    except UsageError as exc:
        parser.error(str(exc))
    out = args.out or default_out(config)
    folder, summary = execute_run(config, out, overwrite=args.overwrite, progress=not args.no_progress)
    print()
    print(kpi_table({f"{config.backend}/{config.policy}/{config.fleet}": summary}))
    for reason, n in summary.get("dropped_requests", {}).items():
        print(f"dropped from the demand: {n:,} ({reason.replace('_', ' ')})")
    print(f"\nwall time {summary['wall_time_s']:.1f} s; run folder: {folder}")
    failed = failed_checks(summary["checks"])
    if failed:
        print(
            f"BOOK CHECKS FAILED ({', '.join(failed)}); details: python -m ridepool_sumo.check {folder}",
            file=sys.stderr,
        )
        return 1
    print("book checks: all passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
