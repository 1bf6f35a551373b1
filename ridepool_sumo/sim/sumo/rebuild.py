"""An all-pairs rebuild of the planning times, in shares of columns queued on one worker process.

The rebuild runs while SUMO steps on and is swapped in one refresh period later (simulated time,
so runs are reproducible). In a quiet hour SUMO steps a period faster than one process builds the
table, and the run would wait with one core idle. So at the swap, the shares the worker has not
started are split: half go back to it, this process builds the others. A share is the same
numbers whoever builds it, written in place into one table file on a RAM disk, read once at the
swap. (Two worker processes instead were tried: at the peak they and SUMO shared two cores, and
the hour took 15 % longer.)
"""

from __future__ import annotations

import concurrent.futures
import os

import numpy as np

from ridepool_sumo.data.roads import RoadNetwork
from ridepool_sumo.network.travel_times import all_pairs_columns_into, new_table_file

SHARES = 8


class Rebuild:
    """The table of ``edge_times_s`` on ``network``, queued on ``pool`` in :data:`SHARES` shares,
    built into the file ``<tag>.npy``."""

    def __init__(
        self, pool: concurrent.futures.ProcessPoolExecutor, network: RoadNetwork, edge_times_s: np.ndarray, tag: str
    ) -> None:
        self.edge_times_s = edge_times_s
        self._pool = pool
        self._path = f"{tag}.npy"
        new_table_file(self._path, network.n_nodes)
        self._args = (self._path, network.n_nodes, network.edge_from, network.edge_to, edge_times_s)
        cuts = np.linspace(0, network.n_nodes, SHARES + 1).astype(int).tolist()
        self._bounds = list(zip(cuts[:-1], cuts[1:]))
        self._futures = [self._submit(k) for k in range(SHARES)]

    def _submit(self, k: int) -> concurrent.futures.Future:
        return self._pool.submit(all_pairs_columns_into, *self._args, *self._bounds[k])

    def table(self) -> np.ndarray:
        """The time table [from, to], waiting for the worker's shares and building half of those it
        has not started here."""
        idle = sorted(k for k in reversed(range(SHARES)) if self._futures[k].cancel())
        here = idle[len(idle) // 2 :]
        for k in idle[: len(idle) // 2]:
            self._futures[k] = self._submit(k)
        try:
            for k in here:
                all_pairs_columns_into(*self._args, *self._bounds[k])
            for k in range(SHARES):
                if k not in here:
                    self._futures[k].result()
            return np.load(self._path)  # a copy: the planner's random reads from a mapped file are many times slower
        finally:
            os.remove(self._path)

    def discard(self) -> None:
        """A rebuild nobody will use (the run ended): cancel what has not started, remove the file."""
        concurrent.futures.wait([f for f in self._futures if not f.cancel()])
        os.remove(self._path)
