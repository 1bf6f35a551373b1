"""Run one simulation from the command line (a thin shell over :mod:`ridepool_sumo.sim.simulation`).

``python -m ridepool_sumo.run --backend static --policy myopic --fleet 1000 --date 2024-02-22
--start 17:00 --end 18:00 --seed 0 --out results/demo``
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ridepool_sumo.apps.cli import add_config_options, add_debug_option, config_values, guarded, setup_logging
from ridepool_sumo.audit import failed_checks
from ridepool_sumo.metrics import kpi_table
from ridepool_sumo.paths import check_output
from ridepool_sumo.run_config import make_run_config
from ridepool_sumo.sim.simulation import default_out, execute_run, validate

RUN_DEFAULTS = {"date": "2024-02-22"}
"""The run command's own default: the paper's first test day."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m ridepool_sumo.run", description="Simulate one day (or window) of pooled ride-hailing dispatch."
    )
    add_config_options(p, RUN_DEFAULTS)
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="run folder (default: results/<date>_<window>_<backend>_<policy>_f<fleet>_s<seed>)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing run folder")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (logs only)")
    add_debug_option(p)
    return p


@guarded("python -m ridepool_sumo.run")
def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging()
    config = make_run_config(config_values(args, RUN_DEFAULTS))
    validate(config)
    out = check_output(args.out or default_out(config), "--out", config.data_dir)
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
