"""Benchmark: a full day on the static-link-time simulator (issue 3 target >= 1,000 requests/s).

Runs 2024-02-22 (calibrated demand), 2,000 vehicles, myopic by default, and prints requests per
second of wall time, the time per 30 s step (mean, p99), the split of wall time and peak memory.

    python tools/bench/static_day.py [--fleet 2000] [--policy myopic] [--rebalancing rl] [--date 2024-02-22]
        [--link-times hourly]
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path


def add_run_options(parser: argparse.ArgumentParser, start: str, end: str) -> None:
    """The options of a static run the benchmarks share (``tools/bench/insertion_kernel.py`` too)."""
    parser.add_argument("--fleet", type=int, default=2000)
    parser.add_argument("--policy", default="myopic")
    parser.add_argument("--rebalancing", default="none", help="none, rejection or rl")
    parser.add_argument("--date", default="2024-02-22")
    parser.add_argument("--start", default=start)
    parser.add_argument("--end", default=end)
    parser.add_argument("--link-times", default="daily", choices=("daily", "hourly"))
    parser.add_argument("--data-dir", default=None)


def run_config(args: argparse.Namespace):
    """The :class:`~ridepool_sumo.run_config.RunConfig` of those options."""
    from ridepool_sumo.run_config import RunConfig

    return RunConfig(
        date=args.date,
        start=args.start,
        end=args.end,
        fleet=args.fleet,
        policy=args.policy,
        rebalancing=args.rebalancing,
        link_times=args.link_times,
        data_dir=args.data_dir,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_run_options(parser, "00:00", "24:00")
    args = parser.parse_args()

    from ridepool_sumo.inputs import load_inputs
    from ridepool_sumo.metrics import kpi_table
    from ridepool_sumo.run_config import RunConfig
    from ridepool_sumo.sim.simulation import day_type_of, execute_run

    inputs = load_inputs(args.data_dir, day_type_of(args.date))
    config = run_config(args)
    # warm-up: compile the kernels on a 5-minute window so the day measures steady-state speed
    with tempfile.TemporaryDirectory() as tmp:
        execute_run(
            RunConfig(date=args.date, start="08:00", end="08:05", fleet=50),
            Path(tmp) / "warm",
            progress=False,
            inputs=inputs,
        )
        t0 = time.perf_counter()
        _, summary = execute_run(config, Path(tmp) / "run", progress=True, inputs=inputs)
        wall = time.perf_counter() - t0
    tm = summary["timings"]
    print(
        f"\n{args.date} {args.start}-{args.end}, fleet {args.fleet}, policy {args.policy}, rebalancing {args.rebalancing}, link times {args.link_times}"
    )
    print(f"requests: {summary['requests']:,}  wall (incl. demand, events, writing): {wall:.1f} s")
    print(f"requests/s: {summary['requests'] / wall:,.0f}")
    print(
        f"per 30 s step: mean {1000 * tm['step_mean_s']:.2f} ms, p99 {1000 * tm['step_p99_s']:.2f} ms over {tm['steps']} steps"
    )
    print(
        f"split: matching {tm['matching_s']:.1f} s, vehicle movement {tm['backend_s']:.1f} s, recording {tm['recording_s']:.1f} s"
    )
    print(f"peak memory (max RSS): {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")
    print()
    print(kpi_table({f"{args.policy}/{args.fleet}": summary}))


if __name__ == "__main__":
    main()
