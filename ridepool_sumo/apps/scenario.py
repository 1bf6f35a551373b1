"""``python -m ridepool_sumo.scenario new|build|calibrate NAME``: make a city's scenario from its
files; build a scenario; calibrate its link speeds to the data (a background scenario's volumes
need no calibration: :mod:`ridepool_sumo.traffic.volumes`)."""

from __future__ import annotations

import argparse
import sys

from ridepool_sumo.apps.cli import add_data_dir_option, add_debug_option, guarded, setup_logging
from ridepool_sumo.apps.scenario_new import add_parser as add_new_parser
from ridepool_sumo.apps.scenario_new import new_scenario
from ridepool_sumo.scenario.build import build_scenario


@guarded("python -m ridepool_sumo.scenario")
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m ridepool_sumo.scenario", description="Make, build and calibrate scenarios."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    b = sub.add_parser("build", help="build the scenario's net (only when inputs changed)")
    b.add_argument("name")
    b.add_argument("--force", action="store_true", help="rebuild even if up to date")
    c = sub.add_parser(
        "calibrate",
        help="calibrate per-edge speeds (daily and every clock hour's) and the leg model to the data's link times",
    )
    c.add_argument("name")
    c.add_argument(
        "--hourly",
        action="store_true",
        help="also every clock hour's link times (for --sumo-hourly-speeds; implied by background traffic)",
    )
    c.add_argument(
        "--workers", type=int, default=None, help="parallel SUMO runs of the calibration's batches (default: all cores)"
    )
    c.add_argument("--force", action="store_true", help="recalibrate the speeds even if up to date")
    n = add_new_parser(sub)
    for sp in (b, c):
        add_data_dir_option(sp)
    for sp in (b, c, n):
        add_debug_option(sp)
    args = parser.parse_args(argv)
    setup_logging()
    if args.command == "new":
        folder = new_scenario(args, argv if argv is not None else sys.argv[1:])
        print(f"next: python -m ridepool_sumo.run --scenario {folder.name} --date DATE --policy myopic")
        return 0
    scenario = build_scenario(args.name, args.data_dir, force=args.force and args.command == "build")
    print(
        f"scenario {scenario.name}: {scenario.net_file} ({scenario.network.n_nodes} nodes, {scenario.network.n_edges} edges, {len(scenario.closed_edges)} closed)"
    )
    if args.command == "build":
        print(
            f"the network alone (no vehicles): sumo-gui -c {scenario.net_file.with_suffix('').with_suffix('.sumocfg')}"
        )
        print("to watch a run on it: python -m ridepool_sumo.replay RUN")
        return 0
    calibrate(scenario, args)
    return 0


def calibrate(scenario, args: argparse.Namespace) -> None:
    from ridepool_sumo.calibration.store import calibrate_scenario, calibration_dir, ensure_calibration
    from ridepool_sumo.errors import UsageError

    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers must be at least 1, got {args.workers}")
    hourly = args.hourly or scenario.traffic == "background"
    if args.force:
        calibrate_scenario(scenario, hourly, workers=args.workers)
    else:
        ensure_calibration(scenario, hourly, workers=args.workers)
    report = calibration_dir(scenario) / "report.md"
    print(report.read_text())
    print(f"speeds stored in {report.parent}")


if __name__ == "__main__":
    sys.exit(main())
