"""Late drop-offs of runs under two definitions of the promise: the run's own latest drop-off (from
the direct time the planner had at submission: node to node in the static simulator, stop to stop
on SUMO's planning times in a SUMO run) and the world-independent one (node to node on the data's
times of the submission's clock hour, the same number for a request in every world).

    python tools/promise_definitions.py RUN_DIR [RUN_DIR ...]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd

from ridepool_sumo.core.params import ServiceParams
from ridepool_sumo.inputs import load_inputs
from ridepool_sumo.metrics import LATE_TOLERANCE_S
from ridepool_sumo.network import TravelTimes


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", type=Path)
    args = p.parse_args()
    params, tables = ServiceParams(), {}
    print(
        f"{'run':72s} {'served':>7s} {'late, own':>10s} {'late, data':>11s} {'direct own - data [s] mean / p90':>34s}"
    )
    for run in args.runs:
        config = json.loads((run / "manifest.json").read_text())["config"]
        net = load_inputs(scenario=config["scenario"]).network
        served = pd.read_parquet(run / "events" / "requests.parquet").query("status == 'served'")
        hours = (served["t_submit_s"].to_numpy() // 3600).astype(int) % 24
        data_direct = np.empty(len(served))
        for h in np.unique(hours):
            if h not in tables:
                tables[h] = TravelTimes(net, net.hourly_time_s(int(h))).time_s
            at = hours == h
            data_direct[at] = tables[h][served["origin_node"].to_numpy()[at], served["dest_node"].to_numpy()[at]]
        deadline = params.latest_dropoff(served["t_submit_s"].to_numpy(), data_direct)
        t_drop = served["t_dropoff_s"].to_numpy()
        own = int((t_drop > served["latest_dropoff_s"].to_numpy() + LATE_TOLERANCE_S).sum())
        data = int((t_drop > deadline + LATE_TOLERANCE_S).sum())
        diff = served["direct_s"].to_numpy() - data_direct
        n = len(served)
        print(
            f"{run.name:72s} {n:>7,} {own:>5,} {own / n:>4.1%} {data:>6,} {data / n:>4.1%}"
            f" {diff.mean():>20.1f} / {np.quantile(diff, 0.9):.1f}"
        )


if __name__ == "__main__":
    main()
