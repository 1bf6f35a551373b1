"""How far SUMO's legs run over the plan: each passenger leg of a SUMO run against the time the
planner's model gives it on the data's times of its departure hour (stop to stop, the scenario's
stop model and leg overhead), by planned length. A leg late by a few per cent on every plan is a
margin's work; a long tail is queues no margin covers.

    python tools/leg_errors.py RUN_DIR [RUN_DIR ...] [--hours 16-20]

The planner of a ``--tt sumo`` run planned with its last period's realised times, not the data's,
so in the background world this is the error against the data's promise, not the plan's.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd

from ridepool_sumo.calibration.store import require_calibration
from ridepool_sumo.core.stops import StopModel
from ridepool_sumo.network import TravelTimes
from ridepool_sumo.scenario import build_scenario

PLANNED_BINS_S = (0, 60, 120, 240, 480, 900, 10**5)


def leg_errors(run: Path, first_hour: int, end_hour: int) -> pd.DataFrame:
    """The run's passenger legs departing in [first_hour, end_hour) with ``planned_s`` and ``real_s``."""
    config = json.loads((run / "manifest.json").read_text())["config"]
    scenario = build_scenario(config["scenario"])
    net = scenario.planning_network
    overhead = require_calibration(scenario).leg_overhead_s
    legs = pd.read_parquet(run / "events" / "legs.parquet")
    hour = (legs["t_depart_s"] // 3600).astype(int)
    legs = legs[hour.between(first_hour, end_hour - 1) & ~legs["relocation"] & (legs["from_node"] != legs["to_node"])]
    parts = []
    for h, part in legs.groupby(legs["t_depart_s"] // 3600):
        edge_times = net.hourly_time_s(int(h) % 24)
        model = StopModel.on_stop_links(net, edge_times, overhead)
        planned = model.leg_times(
            TravelTimes(net, edge_times),
            part["t_depart_s"].to_numpy(),
            part["from_node"].to_numpy(),
            np.ones(len(part), np.bool_),
            part["to_node"].to_numpy(),
        )
        parts.append(part.assign(planned_s=planned, real_s=part["t_arrive_s"] - part["t_depart_s"]))
    return pd.concat(parts, ignore_index=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", type=Path, nargs="+")
    p.add_argument("--hours", default="16-20", help="departure hours FIRST-END (end excluded)")
    args = p.parse_args()
    first, end = (int(x) for x in args.hours.split("-"))
    for run in args.runs:
        legs = leg_errors(run, first, end)
        over = legs["real_s"] - legs["planned_s"]
        p10, p50, p90, p99 = np.percentile(over, [10, 50, 90, 99])
        print(
            f"{run.name}: {len(legs):,} legs, realised - planned mean {over.mean():.1f} s,"
            f" p10 / median / p90 / p99 {p10:.0f} / {p50:.0f} / {p90:.0f} / {p99:.0f} s"
        )
        by = legs.assign(over=over, ratio=legs["real_s"] / legs["planned_s"])
        by["planned"] = pd.cut(by["planned_s"], PLANNED_BINS_S)
        table = by.groupby("planned", observed=True).agg(
            legs=("over", "size"),
            mean_over_s=("over", "mean"),
            p90_over_s=("over", lambda s: s.quantile(0.9)),
            mean_ratio=("ratio", "mean"),
            p90_ratio=("ratio", lambda s: s.quantile(0.9)),
        )
        print(table.round(2).to_string())


if __name__ == "__main__":
    main()
