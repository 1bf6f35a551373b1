"""How a SUMO run's legs compare with the planner's time model: ``python tools/bench/sumo_legs.py RUN``.

Every driven passenger leg of the run's books (stop to another stop) against its planned time
without the per-leg overhead (stop links and the data's daily-mean link times, as a lone taxi
realises them after calibration): the fit realised = a + b x planned overall and by leg length,
the median realised / planned by hour, and realised - planned end of plans with no later insertion.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path)
    args = parser.parse_args()

    from ridepool_sumo.core.stops import StopModel
    from ridepool_sumo.inputs import load_inputs
    from ridepool_sumo.metrics import plan_end_errors
    from ridepool_sumo.results import read_tables

    inputs = load_inputs()
    model = StopModel.on_stop_links(inputs.network, inputs.network.time_s)
    tables = read_tables(args.run, ("legs", "assignments", "stops", "positions"))
    legs = tables["legs"]
    legs = legs[(legs["from_node"] != legs["to_node"]) & ~legs["relocation"]]
    planned = model.leg_times(
        inputs.travel_times,
        legs["t_depart_s"].to_numpy(),
        legs["from_node"].to_numpy(),
        True,
        legs["to_node"].to_numpy(),
    )
    realised = (legs["t_arrive_s"] - legs["t_depart_s"]).to_numpy()
    b, a = np.polyfit(planned, realised, 1)
    print(
        f"{len(legs):,} legs: realised = {a:.1f} s + {b:.3f} x planned; realised - planned p10/50/90 {np.percentile(realised - planned, [10, 50, 90]).round(1)} s"
    )
    dist = legs["dist_m"].to_numpy()
    for lo, hi in [(0, 500), (500, 1000), (1000, 2000), (2000, 4000), (4000, np.inf)]:
        m = (dist >= lo) & (dist < hi)
        if m.sum() > 10:
            bb, aa = np.polyfit(planned[m], realised[m], 1)
            print(
                f"  {lo:>5.0f}-{hi:<5.0f} m {m.sum():>7,} legs: a {aa:6.1f} s, b {bb:.3f}, median realised - planned {np.median(realised[m] - planned[m]):5.1f} s"
            )
    by_hour = pd.Series(realised / planned).groupby((legs["t_depart_s"].to_numpy() // 3600).astype(int)).median()
    print("median realised / planned by hour: " + ", ".join(f"{h:02d}h {r:.3f}" for h, r in by_hour.items()))
    errors = plan_end_errors(tables)
    print(
        f"plan end, realised - planned ({len(errors):,} plans without later insertion): p10/50/90 {np.percentile(errors, [10, 50, 90]).round(1)} s"
    )


if __name__ == "__main__":
    main()
