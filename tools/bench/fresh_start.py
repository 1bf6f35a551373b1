"""Benchmark: how long a fresh clone takes to start simulating each shipped scenario.

Clones this checkout's HEAD into a temporary folder (no build, no cache: what a new user has) and,
in a fresh process there per scenario (a city scenario on a day of its trips), times everything a SUMO run does before SUMO's first step:
loading the inputs and demand, building the SUMO net and the planner's tables, reading the
committed calibration (speeds, leg model), writing the background trips (their volumes need no
calibration) and starting SUMO. Prints one line per scenario with the seconds and the calibration
folder the run used (goal: <= 60 s each; a run never calibrates). The first step of a background run simulates its
30 min warm-up of traffic before the window (about 2 min here at the evening peak).

    python tools/bench/fresh_start.py [--fleet 2000] [--start 17:00] [--scenario NAME ...]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CHILD = """
import json, sys, time
from pathlib import Path
sys.meta_path = [f for f in sys.meta_path if "editable" not in repr(f).lower()]  # the clone's code, not the install's
sys.path.insert(0, ".")
t0 = time.perf_counter()
import libsumo
import numpy as np
import ridepool_sumo
from ridepool_sumo.core.state import FleetState, RequestBook
from ridepool_sumo.run_config import make_run_config
from ridepool_sumo.sim.simulation import make_backend, prepare_run
assert Path(ridepool_sumo.__file__).resolve().is_relative_to(Path.cwd().resolve()), ridepool_sumo.__file__


class Started(Exception):
    pass


def first_step(*args, **kwargs):
    raise Started  # SUMO is about to simulate (a background run's warm-up, else the window)


config = make_run_config(json.loads(sys.argv[1]))
run = prepare_run(config)
start, end = config.window_s()
backend = make_backend(config, run.inputs, run.params, Path(sys.argv[2]), start)
book = RequestBook.from_requests(run.requests, run.inputs.travel_times.time_s, run.params)
window = np.flatnonzero((book.t_submit >= start) & (book.t_submit < end))
libsumo.simulationStep = first_step
try:
    backend.start(FleetState.create(run.nodes, run.params.capacity, start), book, start, end, window)
except Started:
    pass
started = time.perf_counter() - t0
manifest = backend.run_info().manifest
libsumo.close()
print(json.dumps({"seconds": started, "calibration": manifest["calibration_folder"],
                  "background_trips": manifest["background_trips"]}))
"""


def date_for(name: str, default: str) -> str:
    """``default``, or for a city scenario whose trips file has no trips that day its last day."""
    import pandas as pd

    from ridepool_sumo.scenario import SCENARIOS_DIR
    from ridepool_sumo.scenario.spec import read_spec

    city = read_spec(name, SCENARIOS_DIR).city
    if city is None or city.trips_file.suffix != ".parquet":
        return default
    days = pd.read_parquet(city.trips_file, columns=["date"])["date"].astype(str)
    return default if (days == default).any() else str(days.max())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fleet", type=int, default=2000)
    parser.add_argument("--date", default="2024-02-22")
    parser.add_argument("--start", default="17:00")
    parser.add_argument("--scenario", nargs="*", default=None, help="default: every shipped scenario")
    args = parser.parse_args()
    names = args.scenario or sorted(p.parent.name for p in (ROOT / "sumo_scenarios").glob("*/scenario.toml"))
    hh, mm = map(int, args.start.split(":"))
    end = f"{hh:02d}:{mm + 1:02d}" if mm < 59 else f"{hh + 1:02d}:00"
    with tempfile.TemporaryDirectory() as tmp:
        clone = Path(tmp) / "clone"
        subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
        data = os.environ.get("RIDEPOOL_DATA") or str(ROOT.parent / "shared" / "data")
        print(f"fresh clone of {ROOT} at HEAD, an empty cache each; window {args.start}-{end}, {args.fleet} taxis")
        for name in names:
            config = {"date": date_for(name, args.date), "start": args.start, "end": end, "fleet": args.fleet}
            config.update(backend="sumo", scenario=name)
            env = {
                **os.environ,
                "RIDEPOOL_DATA": data,
                "RIDEPOOL_CACHE": str(Path(tmp) / f"cache-{name}"),
            }  # each empty
            res = subprocess.run(
                [sys.executable, "-c", CHILD, json.dumps(config), str(Path(tmp) / name)],
                cwd=clone,
                env=env,
                capture_output=True,
                text=True,
            )
            if res.returncode != 0:
                print(
                    f"{name:34s} FAILED: {res.stderr.strip().splitlines()[-1] if res.stderr.strip() else res.returncode}"
                )
                continue
            out = json.loads(res.stdout.strip().splitlines()[-1])
            used = out["calibration"] + (
                f", {out['background_trips']:,} background trips" if out["background_trips"] else ""
            )
            print(f"{name:34s} {out['seconds']:6.1f} s to SUMO's first step   ({used})")


if __name__ == "__main__":
    main()
