"""Estimate λ of NM-RL (paper Eq. 7) from logged candidate evaluations.

    λ = E[γ^{Δt'} V(S'_v) - γ^{Δt} V(S_v)] / E[c(v, ξ) - c(v, ξ')]

over every feasible (vehicle, request) candidate the NM-RL policy evaluated. The expectations
depend on λ through the decisions already taken (which vehicles end where), so ``--iterate K``
re-runs with each estimate until λ reproduces itself (a fixed point of Eq. 7).

    python -m ridepool_sumo.estimate_lambda --date 2024-02-22 --fleet 1000 [--lambda L0] [--iterate K]
    python -m ridepool_sumo.estimate_lambda --from-run RUN
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import pandas as pd

from ridepool_sumo.apps.cli import add_data_dir_option, add_debug_option, guarded, setup_logging
from ridepool_sumo.learning.values_io import write_lambda
from ridepool_sumo.paths import check_output
from ridepool_sumo.run_config import DEFAULT_SCENARIO, make_run_config
from ridepool_sumo.sim.simulation import execute_run, values_folder


def lambda_from_assignments(assignments: pd.DataFrame) -> tuple[float, float, float, int]:
    """(λ, mean future gain, mean cost gain, candidates) from an NM-RL run's assignments table."""
    needed = ("candidates_future_gain_sum", "candidates_cost_gain_sum", "n_candidates")
    missing = [c for c in needed if c not in assignments.columns]
    if missing:
        raise ValueError(f"assignments lack {missing}: estimate λ from a run with --policy nm-rl")
    n = int(assignments["n_candidates"].sum())
    future = float(assignments["candidates_future_gain_sum"].sum()) / n
    cost = float(assignments["candidates_cost_gain_sum"].sum()) / n
    return future / cost, future, cost, n


@guarded("python -m ridepool_sumo.estimate_lambda")
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m ridepool_sumo.estimate_lambda", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--from-run", type=Path, default=None, help="an existing nm-rl run folder")
    parser.add_argument("--date", default="2024-02-22")
    parser.add_argument("--fleet", type=int, default=1000)
    parser.add_argument("--start", default="00:00")
    parser.add_argument("--end", default="24:00")
    parser.add_argument("--values", default=None, help="value table folder (default: the scenario's)")
    parser.add_argument("--scenario", default=DEFAULT_SCENARIO, help="the city (a scenario under sumo_scenarios/)")
    parser.add_argument(
        "--lambda",
        dest="lam",
        type=float,
        default=None,
        help="λ of the (first) nm-rl run (default: the current default)",
    )
    parser.add_argument(
        "--iterate", type=int, default=1, help="runs, each with the previous estimate (fixed-point search)"
    )
    parser.add_argument("--out", type=Path, default=None, help="keep the (last) nm-rl run here")
    parser.add_argument(
        "--write",
        action="store_true",
        help="record the (last) estimate in the value table's manifest: nm-rl's λ with it",
    )
    add_data_dir_option(parser)
    add_debug_option(parser)
    args = parser.parse_args(argv)
    if args.out is not None:
        check_output(args.out, "--out", args.data_dir)
    setup_logging()
    if args.from_run is not None:
        report(*lambda_from_assignments(pd.read_parquet(args.from_run / "events" / "assignments.parquet")))
        return 0
    lam = args.lam
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(max(1, args.iterate)):
            config = make_run_config(
                {
                    "date": args.date,
                    "start": args.start,
                    "end": args.end,
                    "fleet": args.fleet,
                    "policy": "nm-rl",
                    "values": args.values,
                    "scenario": args.scenario,
                    "lam": lam,
                    "data_dir": args.data_dir,
                }
            )
            run, _ = execute_run(config, args.out or Path(tmp) / f"nm-rl-{i}", overwrite=True)
            used = lam
            lam, future, cost, n = lambda_from_assignments(
                pd.read_parquet(Path(run) / "events" / "assignments.parquet")
            )
            print(f"run {i + 1} with λ = {used if used is not None else 'default'}:")
            report(lam, future, cost, n)
    if args.write:
        folder = values_folder(config)
        made = "python -m ridepool_sumo.estimate_lambda " + " ".join(argv if argv is not None else sys.argv[1:])
        write_lambda(folder, lam, {"made_by": made, "candidates": n, "future_gain": future, "cost_gain": cost})
        print(f"λ = {lam:.5f} written to {folder / 'manifest.json'}")
    return 0


def report(lam: float, future: float, cost: float, n: int) -> None:
    print(f"candidates: {n:,}; E[future gain] = {future:.5f}; E[c(ξ) - c(ξ')] = {cost:.2f}")
    print(f"λ = {lam:.5f}")


if __name__ == "__main__":
    sys.exit(main())
