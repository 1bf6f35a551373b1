"""Benchmark: SUMO options against the wall time of the background traffic alone (no fleet).

One hour of a background scenario's calibrated volume (after the calibration's 30 min warm-up,
the stall rule's relief every 30 s as in a run), once per option set: wall time, minutes per
simulated hour, SUMO's vehicle updates per second, and what the traffic realised (median and
p10/p90 of realised/data over 1,000 random routes and over edges by flow; the finished trips and
their mean duration). An option set that leaves every figure of the realised traffic equal to the
first set's keeps the calibration valid; one that changes them needs a calibration of its own.

    python tools/bench/sumo_background_options.py [--scenario manhattan-background] [--hour 17] \\
        [--sets "as run" "astar=--routing-algorithm astar" "step 2 s=--step-length 2"]
"""

from __future__ import annotations

import argparse
import shlex
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

DEFAULT_SETS = (
    "as run",
    "A* routing=--routing-algorithm astar",
    "action step 2 s=--default.action-step-length 2",
    "mesoscopic=--mesosim",
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="manhattan-background")
    parser.add_argument("--hour", type=int, default=17, help="the clock hour simulated (its calibrated volume)")
    parser.add_argument("--volume", type=float, default=None, help="trips per hour instead of the calibrated volume")
    parser.add_argument(
        "--sets", nargs="+", default=list(DEFAULT_SETS), help='option sets, each "NAME" or "NAME=SUMO OPTIONS"'
    )
    args = parser.parse_args()

    import numpy as np

    from ridepool_sumo.apps.calibrate.measures import route_sets, simulate_hours
    from ridepool_sumo.calibration.store import ensure_calibration
    from ridepool_sumo.scenario import build_scenario
    from ridepool_sumo.traffic.match import match_of
    from ridepool_sumo.traffic.volumes import VolumeSettings, calibrated_volumes
    from ridepool_sumo.traffic.world import BackgroundWorld, free_flow_hour, free_flow_times

    scenario, settings, hours = build_scenario(args.scenario), VolumeSettings(), range(args.hour, args.hour + 1)
    volumes = np.zeros(24)
    volumes[args.hour] = (
        args.volume if args.volume is not None else calibrated_volumes(scenario, [args.hour], settings)[args.hour]
    )
    world = BackgroundWorld.of(scenario)
    speeds = ensure_calibration(scenario, hourly=True).speeds_for(free_flow_hour(scenario))
    routes = route_sets(scenario, hours, settings)[args.hour]
    target, free_flow = scenario.network.hourly_time_s(args.hour), free_flow_times(scenario)
    simulated_h = (len(hours) * 3600.0 + settings.warmup_s) / 3600.0
    print(
        f"{args.scenario}, {args.hour:02d}:00, {volumes[args.hour]:,.0f} trips/h, {settings.warmup_s / 60:.0f} min warm-up; {simulated_h:.1f} h simulated per set"
    )
    print(
        f"{'option set':<24} {'wall s':>7} {'min/h':>6} {'UPS':>8}  {'routes p10/med/p90':<18}  {'edges p10/med/p90':<18}  {'finished':>8} {'mean trip s':>11}"
    )
    for spec in args.sets:
        name, _, options = spec.partition("=")
        with tempfile.TemporaryDirectory() as tmp:
            folder = Path(tmp)
            stats = folder / "statistics.xml"
            trips = folder / "tripinfo.xml"
            t0 = time.perf_counter()
            realised, entered = simulate_hours(
                world,
                volumes,
                hours,
                speeds,
                settings,
                0.0,
                folder,
                ("--statistic-output", str(stats), "--tripinfo-output", str(trips), *shlex.split(options)),
            )[args.hour]
            wall = time.perf_counter() - t0
            m = match_of(realised, entered, target, free_flow, routes)
            ups = float(ET.parse(stats).getroot().find("performance").get("vehicleUpdatesPerSecond"))
            durations = [float(t.get("duration")) for t in ET.parse(trips).getroot().iter("tripinfo")]
        q = lambda x: "/".join(f"{v:.2f}" for v in x)  # noqa: E731
        print(
            f"{name.strip():<24} {wall:7.0f} {wall / 60 / simulated_h:6.2f} {ups:8.0f}  {q(m.routes):<18}  {q(m.edges):<18}  {len(durations):8d} {np.mean(durations):11.1f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
