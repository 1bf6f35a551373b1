"""Benchmark of the travel-time oracle on the Manhattan network.

Prints: cold build time (empty cache), reload time from the cache, table memory, and vectorized
lookups per second. Targets (issue 2): build <= 15 s cold, <= 1 s from cache, >= 1e7 lookups/s.

    python tools/bench/travel_times.py [--data-dir DIR]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data-dir", default=None)
    parser.add_argument("--lookups", type=int, default=20_000_000)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as cache:
        os.environ["RIDEPOOL_CACHE"] = cache
        from ridepool_sumo.data.roads import load_road_network
        from ridepool_sumo.network import TravelTimes
        from ridepool_sumo.paths import resolve_data_dir

        net = load_road_network(resolve_data_dir(args.data_dir))
        t0 = time.perf_counter()
        tt = TravelTimes(net)
        cold = time.perf_counter() - t0
        t0 = time.perf_counter()
        tt = TravelTimes(net)
        warm = time.perf_counter() - t0
    mem = sum(a.nbytes for a in (tt.time_s, tt.next_hop)) / 2**20
    rng = np.random.default_rng(0)
    o = rng.integers(0, net.n_nodes, args.lookups).astype(np.int32)
    d = rng.integers(0, net.n_nodes, args.lookups).astype(np.int32)
    t0 = time.perf_counter()
    vals = tt.time_s[o, d]
    look = time.perf_counter() - t0
    print(f"nodes {net.n_nodes}, edges {net.n_edges}")
    print(f"cold build (incl. first-call compile if not cached): {cold:.2f} s")
    print(f"reload from cache: {warm:.3f} s")
    print(f"tables in memory: {mem:.0f} MiB (time float32, next hop int32)")
    print(f"vectorized lookups: {args.lookups / look / 1e6:.1f} M/s (checksum {float(vals.sum()):.4g})")


if __name__ == "__main__":
    main()
