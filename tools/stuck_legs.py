"""Where taxis stood: the legs of SUMO runs that took over ``--min-s`` at under ``--max-mps``, with
the link each stood on longest (from the run's FCD) and whether SUMO's FCD saw the taxi at all
(a taxi parked at a stop it cannot pull out of is not in it), and the late drop-offs beside them.

    python tools/stuck_legs.py RUN_DIR [RUN_DIR ...] [--min-s 1200] [--max-mps 1.5]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd

from ridepool_sumo.scenario import build_scenario
from ridepool_sumo.sim.sumo.session import FCD_PERIOD_S
from ridepool_sumo.sumo_io.outputs import FCD_FILE


def stuck_legs(run: Path, min_s: float, max_mps: float) -> pd.DataFrame:
    """The run's slow legs with the link each taxi stood on longest and the share of the leg's
    FCD samples SUMO wrote for it."""
    legs = pd.read_parquet(run / "events" / "legs.parquet")
    took = legs["t_arrive_s"] - legs["t_depart_s"]
    slow = legs[(took > min_s) & (legs["dist_m"] / np.maximum(took, 1.0) < max_mps)]
    fcd = pd.read_parquet(
        run / "sumo" / FCD_FILE,
        columns=["t_s", "vehicle", "edge", "pos_m"],
        filters=[("vehicle", "in", sorted(set(slow["vehicle"].tolist())) or [-1])],
    )
    rows = []
    for leg in slow.itertuples():
        seen = fcd[(fcd["vehicle"] == leg.vehicle) & fcd["t_s"].between(leg.t_depart_s, leg.t_arrive_s)]
        span = leg.t_arrive_s - leg.t_depart_s
        edge, stood = "", 0.0
        if len(seen):
            runs = seen.groupby((seen["edge"] != seen["edge"].shift()).cumsum())
            spans = runs["t_s"].agg(lambda t: t.max() - t.min())
            edge, stood = str(runs["edge"].first()[spans.idxmax()]), float(spans.max())
        rows.append(
            {
                "vehicle": int(leg.vehicle),
                "depart_s": leg.t_depart_s,
                "took_s": span,
                "fcd_share": len(seen) * FCD_PERIOD_S / span,
                "stood_on": edge,
                "stood_s": stood,
            }
        )
    return pd.DataFrame(rows, columns=["vehicle", "depart_s", "took_s", "fcd_share", "stood_on", "stood_s"])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", type=Path, nargs="+")
    p.add_argument("--min-s", type=float, default=1200.0, help="a leg that took longer than this")
    p.add_argument("--max-mps", type=float, default=1.5, help="at under this mean speed")
    args = p.parse_args()
    for run in args.runs:
        requests = pd.read_parquet(run / "events" / "requests.parquet")
        served = requests[requests["status"] == "served"]
        late = served["t_dropoff_s"] - served["latest_dropoff_s"]
        legs = stuck_legs(run, args.min_s, args.max_mps)
        print(
            f"{run.name}: {len(legs)} slow legs ({int((legs['fcd_share'] < 0.5).sum())} mostly absent from SUMO's FCD);"
            f" drop-offs over 10 / 30 min late: {int((late > 600).sum())} / {int((late > 1800).sum())} of {len(served):,}"
        )
        config = json.loads((run / "manifest.json").read_text())["config"]
        if len(legs) and config.get("scenario"):
            scenario = build_scenario(config["scenario"])
            net, ids = scenario.network, {e: k for k, e in enumerate(scenario.sumo_edge_ids)}
            where = legs[legs["stood_on"] != ""].groupby("stood_on").size().sort_values(ascending=False).head(5)
            for edge, n in where.items():
                k = ids[edge]
                print(f"  {n} stood longest on link {edge} ({net.length_m[k]:.0f} m, into node {int(net.edge_to[k])})")


if __name__ == "__main__":
    main()
