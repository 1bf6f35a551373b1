"""Benchmark: this project's dispatch against RidePy's C++ core on the same peak-hour requests.

Both simulate the same requests (2024-02-22 17:00-18:00 by default, this project's demand), the
same fleet at the same start nodes, on the same graph with the data's daily link times, capacity 6,
and the same deadlines (latest pickup, latest drop-off). RidePy inserts each request at once by
brute force (minimising total travel time); this project matches every 30 s (myopic). Prints the
CPU seconds of each simulation (events in memory; no writing) and their ratio.

RidePy lives in its own environment (it pins other versions of pandas and friends and builds
against Boost's headers), e.g. ``python -m venv /tmp/ridepy && /tmp/ridepy/bin/pip install ridepy``:

    python tools/bench/ridepy_peak.py --ridepy-python /tmp/ridepy/bin/python [--fleet 2000]
        [--start 17:00 --end 18:00]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
from static_day import add_run_options, run_config


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_run_options(parser, "17:00", "18:00")
    parser.add_argument("--ridepy-python", required=True, help="a Python with ridepy installed")
    args = parser.parse_args()

    from ridepool_sumo.core.state import RequestBook
    from ridepool_sumo.inputs import load_inputs
    from ridepool_sumo.run_config import RunConfig
    from ridepool_sumo.sim.simulation import day_type_of, make_backend, prepare_run

    inputs = load_inputs(args.data_dir, day_type_of(args.date))
    warm = prepare_run(RunConfig(date=args.date, start="08:00", end="08:05", fleet=50), inputs)
    warm.simulate(make_backend(warm.config, inputs, warm.params, Path(), 0.0), progress=False)  # compile first

    run = prepare_run(run_config(args), inputs)
    start_s, end_s = run.config.window_s()
    cpu0 = time.process_time()
    output = run.simulate(make_backend(run.config, inputs, run.params, Path(), start_s), progress=False)
    ours_cpu = time.process_time() - cpu0
    served = int((output.tables["requests"]["status"] == "served").sum())

    book = RequestBook.from_requests(run.requests, inputs.travel_times.time_s, run.params)
    window = (book.t_submit >= start_s) & (book.t_submit < end_s)
    net = inputs.network
    with tempfile.TemporaryDirectory() as tmp:
        case = Path(tmp) / "case.npz"
        np.savez(
            case,
            n_nodes=net.n_nodes,
            edge_from=net.edge_from,
            edge_to=net.edge_to,
            edge_time_s=net.time_s,
            initial_nodes=run.nodes,
            capacity=run.params.capacity,
            request_id=np.arange(int(window.sum())),
            **{f: getattr(book, f)[window] for f in ("t_submit", "origin", "dest", "latest_pickup", "latest_dropoff")},
        )
        side = Path(__file__).with_name("ridepy_side.py")
        done = subprocess.run([args.ridepy_python, str(side), str(case)], capture_output=True, text=True, check=True)
    ridepy = json.loads(done.stdout.strip().splitlines()[-1])
    print(f"{args.date} {args.start}-{args.end}, fleet {args.fleet}, {int(window.sum()):,} requests")
    print(f"{'':24}{'CPU s':>10}{'served':>10}")
    print(f"{'ridepool-sumo (myopic)':24}{ours_cpu:10.1f}{served:10,}")
    print(f"{'RidePy (brute force)':24}{ridepy['cpu_s']:10.1f}{ridepy['accepted']:10,}")
    print(f"RidePy's CPU seconds / ours: {ridepy['cpu_s'] / ours_cpu:.0f}x")


if __name__ == "__main__":
    main()
