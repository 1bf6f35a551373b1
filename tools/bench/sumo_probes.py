"""Benchmark: what lone SUMO taxis realise against the data's daily-mean link times.

Drives probes (random shortest-path routes plus short routes covering every other link) through an
empty Manhattan net and prints realised / target over links and over 1,000 OD routes, with the
speed limits set to length / target time (``--speeds raw``) or to the scenario's calibrated speeds
(``--speeds calibrated``). ``--vtypes FILE`` evaluates another vehicle type (e.g. SUMO's default
car following: a vType without sigma / speedDev), which is how the choice of car-following
parameters in ``sumo_scenarios/manhattan/vtypes.add.xml`` was measured.

    python tools/bench/sumo_probes.py [--vtypes FILE] [--speeds raw|calibrated]
"""

from __future__ import annotations

import argparse
import concurrent.futures
import time

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vtypes", default=None, help="vType file (default: the scenario's)")
    parser.add_argument("--speeds", choices=("raw", "calibrated"), default="raw")
    parser.add_argument("--routes", type=int, default=1000)
    args = parser.parse_args()

    import dataclasses
    from pathlib import Path

    from ridepool_sumo.calibration.routes import covering_routes, random_od_routes
    from ridepool_sumo.calibration.speeds import measure
    from ridepool_sumo.calibration.store import ensure_calibration
    from ridepool_sumo.network import TravelTimes
    from ridepool_sumo.scenario import build_scenario

    scenario = build_scenario("manhattan")
    net = scenario.network
    speeds = net.length_m / net.time_s if args.speeds == "raw" else ensure_calibration(scenario).speeds_for(None)
    if args.vtypes:
        scenario = dataclasses.replace(scenario, vtype_file=Path(args.vtypes))
    travel = TravelTimes(net)
    rng = np.random.default_rng(11)
    turns = scenario.turns()
    od = random_od_routes(travel, args.routes, rng, turns)
    routes = od + covering_routes(travel, od, rng, turns)
    t0 = time.perf_counter()
    with concurrent.futures.ProcessPoolExecutor(2) as pool:
        res = measure(scenario, speeds, routes, pool, batches=2, seed=1)
    driven = res.edge_count > 0
    edge_ratio = res.edge_sum_s[driven] / res.edge_count[driven] / net.time_s[driven]
    route_ratio = res.route_time_s[: len(od)] / np.array([net.time_s[r[1:-1]].sum() for r in od])
    q = lambda x: " / ".join(f"{v:.3f}" for v in np.nanpercentile(x, [10, 50, 90]))  # noqa: E731
    print(
        f"vType {scenario.vtype_file}, speeds {args.speeds}; {len(routes)} probes in {time.perf_counter() - t0:.1f} s"
    )
    print(
        f"realised / target, p10 / median / p90: links {q(edge_ratio)} ({driven.sum()} driven); {len(od)} OD routes {q(route_ratio)}"
    )


if __name__ == "__main__":
    main()
