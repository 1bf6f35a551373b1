"""``python -m ridepool_sumo.scenario new|build|calibrate NAME``: make a city's scenario from its
files; build a scenario; calibrate its link speeds to the data (and, for a background-traffic
scenario, its background volumes per hour)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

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
        help="calibrate per-edge speeds and the leg model to the data's link times; background scenarios: also the hourly background volumes",
    )
    c.add_argument("name")
    c.add_argument(
        "--hourly",
        action="store_true",
        help="also every clock hour's link times (for --sumo-hourly-speeds; implied by background traffic)",
    )
    c.add_argument(
        "--workers",
        type=int,
        default=None,
        help="parallel SUMO runs: the speed calibration's batches, the background hours of a proxy round (default: all cores)",
    )
    c.add_argument("--force", action="store_true", help="recalibrate the speeds even if up to date")
    c.add_argument(
        "--hours",
        default=None,
        help="background volumes: the clock hours START-END to calibrate (default 0-24, or with --with-fleet the calibration_fleet's window)",
    )
    c.add_argument(
        "--rounds",
        type=int,
        default=None,
        help="background volumes: at most this many SUMO runs of each hour in all, stored ones counted (default 4); calling again resumes",
    )
    c.add_argument(
        "--tolerance",
        type=float,
        default=None,
        metavar="FRACTION",
        help="background volumes: an hour is done when its route median is within 1 ± FRACTION (default 0.05; the goal is 0.10, "
        "a cheaper stop where a round is a long fleet run)",
    )
    c.add_argument(
        "--start-volume",
        type=float,
        default=None,
        metavar="TRIPS",
        help="background volumes: the hours not calibrated yet start at TRIPS background trips an hour (default: the nearest "
        "calibrated hour's volume scaled by the first guesses; start below the tipping point where that is far)",
    )
    c.add_argument(
        "--start-from",
        type=Path,
        default=None,
        metavar="VOLUMES_JSON",
        help="background volumes: the hours not calibrated yet start at the volumes of a calibration stored elsewhere (its volumes.json: "
        "another machine's build, or a study's copy, results/STUDY/calibration/background-KEY/volumes.json); the rounds still measure them",
    )
    c.add_argument(
        "--adopt",
        type=Path,
        default=None,
        metavar="VOLUMES_JSON",
        help="background volumes: store a calibration found elsewhere as it is, without SUMO runs, where its key is this scenario's "
        "key here (same build, speeds, data and settings): e.g. a study's copy, to rerun the study without the calibration's hours",
    )
    c.add_argument(
        "--with-fleet",
        action="store_true",
        help="background volumes: then refine each hour with runs of the controller and the scenario's [background] calibration_fleet "
        "(hours with a stored proxy calibration skip the proxy rounds; one hour at a time, ~6-13 min per peak hour and round here; "
        "with the fleet's window = [START, END], one run per round from START, stopped at the end of the first hour outside the tolerance; hours stored with the fleet continue their rounds)",
    )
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
    import dataclasses

    from ridepool_sumo.apps.calibrate.measures import controller_fleet_run
    from ridepool_sumo.apps.calibrate.rounds import calibrate_volumes, calibrate_with_fleet
    from ridepool_sumo.apps.calibrate.store import adopt, volumes_from
    from ridepool_sumo.calibration.probes import worker_count
    from ridepool_sumo.calibration.store import calibrate_scenario, calibration_dir, ensure_calibration
    from ridepool_sumo.traffic.volumes import VolumeSettings, background_dir, stored_hours

    check_calibrate_options(scenario, args)
    adopted = adopt(scenario, args.adopt) if args.adopt else None  # its key is known before the speeds are calibrated
    fleet = scenario.background and scenario.background.calibration_fleet
    proxy_starts, fleet_starts = (
        volumes_from(args.start_from, fleet and fleet.as_dict()) if args.start_from else (None, None)
    )  # checked before any SUMO run
    hourly = args.hourly or scenario.traffic == "background"
    if args.force:
        calibrate_scenario(scenario, hourly, workers=args.workers)
    else:
        ensure_calibration(scenario, hourly, workers=args.workers)
    report = calibration_dir(scenario) / "report.md"
    print(report.read_text())
    print(f"speeds stored in {report.parent}")
    if scenario.traffic != "background":
        return
    if adopted is not None:
        print((adopted / "report.md").read_text())
        print(f"background volumes adopted from {args.adopt} into {adopted}")
        return
    given = {k: v for k, v in (("rounds", args.rounds), ("tolerance", args.tolerance)) if v is not None}
    settings = dataclasses.replace(VolumeSettings(), **given)
    hours = calibrate_hours(scenario, args)
    if args.start_volume is not None:
        proxy_starts = dict.fromkeys(hours, args.start_volume)
    if not args.with_fleet or any(h not in stored_hours(scenario, settings) for h in hours):
        calibrate_volumes(
            scenario, hours, settings, args.data_dir, workers=worker_count(args.workers), start_volumes=proxy_starts
        )
    if args.with_fleet:
        calibrate_with_fleet(
            scenario,
            hours,
            controller_fleet_run(scenario, settings.seed, args.data_dir),
            settings,
            start_volumes=fleet_starts,
        )
    folder = background_dir(scenario, settings)
    print((folder / "report.md").read_text())
    print(f"background volumes stored in {folder}")


def check_calibrate_options(scenario, args: argparse.Namespace) -> None:
    """Every calibrate option checked before the first (long) SUMO run."""
    from ridepool_sumo.errors import UsageError

    bg, where = scenario.background, f"sumo_scenarios/{scenario.name}/scenario.toml (or what it extends)"
    if bg and (any(f != 1.0 for f in bg.hour_factors()) or len(scenario.closed_edges)):
        raise UsageError(
            f"scenario {scenario.name}: its volume factors or closures are a what-if on calibrated volumes; calibrate the scenario it extends"
        )
    if args.rounds is not None and args.rounds < 1:
        raise UsageError(f"--rounds must be at least 1, got {args.rounds}")
    if args.tolerance is not None and not 0 < args.tolerance < 1:
        raise UsageError(f"--tolerance must be a fraction between 0 and 1 (e.g. 0.05), got {args.tolerance:g}")
    if args.start_volume is not None and not args.start_volume > 0:
        raise UsageError(f"--start-volume must be a positive number of trips an hour, got {args.start_volume:g}")
    if args.start_volume is not None and args.start_from is not None:
        raise UsageError("--start-volume and --start-from both say where the rounds start: give one of them")
    if args.start_volume is not None and args.with_fleet:
        raise UsageError(
            "--start-volume sets where the proxy rounds start; --with-fleet starts from the stored proxy volumes: give one of them"
        )
    if args.adopt is not None:
        others = [
            o
            for o, given in (
                ("--start-volume", args.start_volume),
                ("--start-from", args.start_from),
                ("--with-fleet", args.with_fleet or None),
                ("--hours", args.hours),
                ("--rounds", args.rounds),
                ("--tolerance", args.tolerance),
            )
            if given is not None
        ]
        if scenario.traffic != "background":
            raise UsageError(f"--adopt: scenario {scenario.name} has no background traffic to adopt volumes for")
        if others:
            raise UsageError(
                f"--adopt stores the file's hours as they were found, without rounds: {others[0]} has nothing to do with it"
            )
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers must be at least 1, got {args.workers}")
    if args.with_fleet and (bg is None or bg.calibration_fleet is None):
        raise UsageError(
            f'--with-fleet: {where} has no [traffic] mode = "background" with a [background] calibration_fleet = {{ size = ..., policy = ..., date = ... }}'
        )
    hours, window = calibrate_hours(scenario, args), bg.calibration_fleet.window_hours() if args.with_fleet else None
    if window is not None and hours != window:
        raise UsageError(
            f"--hours {args.hours}: {where} calibrates with its fleet over clock hours {window.start}-{window.stop} in one run (calibration_fleet window); give those or leave --hours out"
        )


def calibrate_hours(scenario, args: argparse.Namespace) -> range:
    """``--hours``, by default the whole day, or with ``--with-fleet`` the calibration fleet's window."""
    from ridepool_sumo.apps.calibrate.search import parse_hours

    fleet = scenario.background.calibration_fleet if scenario.background else None
    window = fleet.window_hours() if fleet and args.with_fleet else None
    return parse_hours(args.hours) if args.hours is not None else window or range(24)


if __name__ == "__main__":
    sys.exit(main())
