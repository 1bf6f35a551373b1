"""Benchmark: the insertion kernel alone, on a real fleet state (issue 34's profile).

Runs the static simulator over a window (default 2024-02-22 16:00-17:00, 2,000 vehicles, myopic,
daily link times; the options of ``static_day.py``), keeps the arguments of the last search of the window's next-to-last step (as
the fleet was then), and times that search again: with every old route recomputed, with the step's route cache valid, and with the cache
valid but the processor's caches flushed (what a search meets after the Python between two
searches). Prints microseconds per search (medians) and what the state holds.

    python tools/bench/insertion_kernel.py [--fleet 2000] [--end 17:00] [--repeat 200]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from static_day import add_run_options, run_config  # this folder's shared options


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_run_options(parser, "16:00", "17:00")
    parser.add_argument("--repeat", type=int, default=200)
    args = parser.parse_args()

    import ridepool_sumo.core.insertion as insertion
    from ridepool_sumo.policies.cost_based import CostIncreasePolicy
    from ridepool_sumo.sim.simulation import execute_run

    CostIncreasePolicy.choice_rule = lambda self: None  # each search through Python, where it can be kept

    kernel = insertion._insertion_search
    last: list[tuple] = []

    def keeping_the_last(*kernel_args):
        count = kernel(*kernel_args)
        last[:] = [kernel_args]
        return count

    def as_it_was(kernel_args: tuple) -> tuple:
        """The last search's arguments with the fleet's arrays as they were (the run drains after
        it): copies of all but the large tables, which do not change."""
        return tuple(
            type(a)(*(x.copy() for x in a))
            if isinstance(a, insertion.RouteCache)
            else a.copy()
            if isinstance(a, np.ndarray) and a.size < 1_000_000
            else a
            for a in kernel_args
        )

    insertion._insertion_search = keeping_the_last  # the search calls it through the module
    last_copy: list[tuple] = []
    step_end = insertion.InsertionSearch.open_step

    def copying_before_the_step(self, now):  # the previous step's last search, before it changes
        if last:
            last_copy[:] = [as_it_was(last[0])]
        step_end(self, now)

    insertion.InsertionSearch.open_step = copying_before_the_step
    config = run_config(args)
    with tempfile.TemporaryDirectory() as tmp:
        execute_run(config, Path(tmp) / "run", progress=False)
    insertion._insertion_search = kernel
    insertion.InsertionSearch.open_step = step_end
    kernel_args = last_copy[0]
    cache = next(a for a in kernel_args if isinstance(a, insertion.RouteCache))
    n_stops = kernel_args[13]
    flush = np.ones(16 << 20)  # 128 MB, more than the last-level cache

    def timed(valid: bool, cold: bool) -> float:
        samples = []
        for _ in range(args.repeat):
            if not valid:
                cache.valid[:] = False
            if cold:
                np.add(flush, 1.0, out=flush)
            t0 = time.perf_counter()
            kernel(*kernel_args)
            samples.append(time.perf_counter() - t0)
        return 1e6 * statistics.median(samples)

    cache.valid[:] = False
    candidates = kernel(*kernel_args)
    print(
        f"{args.date} {args.start}-{args.end}, fleet {args.fleet}, link times {args.link_times}: a search near the window's end"
    )
    print(f"vehicles by number of stops: {np.bincount(n_stops).tolist()}; candidates: {candidates}")
    print(f"every old route recomputed: {timed(valid=False, cold=False):8.1f} us per search")
    print(f"route cache valid:          {timed(valid=True, cold=False):8.1f} us per search")
    print(f"cache valid, caches cold:   {timed(valid=True, cold=True):8.1f} us per search")


if __name__ == "__main__":
    main()
