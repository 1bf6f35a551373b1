"""An all-pairs rebuild of the planning times, in shares of columns queued on one worker process.

The rebuild runs while SUMO steps on and is swapped in one refresh period later (simulated time,
so runs are reproducible). In a quiet hour SUMO steps a period faster than one process builds the
table, and the run would wait with one core idle. So at the swap, the shares the worker has not
started are split: half go back to it, this process builds the others. A share is the same
numbers whoever builds it. (Two worker processes instead were tried: at the peak they and SUMO
shared two cores, and the hour took 15 % longer.)
"""

from __future__ import annotations

import concurrent.futures
import os

import numpy as np

from ridepool_sumo.data.roads import RoadNetwork
from ridepool_sumo.network.travel_times import all_pairs_columns, all_pairs_columns_to_file, times_from_columns

SHARES = 8


class Rebuild:
    """The table of ``edge_times_s`` on ``network``, queued on ``pool`` in :data:`SHARES` shares."""

    def __init__(
        self, pool: concurrent.futures.ProcessPoolExecutor, network: RoadNetwork, edge_times_s: np.ndarray, tag: str
    ) -> None:
        self.edge_times_s = edge_times_s
        self._pool = pool
        self._args = (network.n_nodes, network.edge_from, network.edge_to, edge_times_s)
        cuts = np.linspace(0, network.n_nodes, SHARES + 1).astype(int).tolist()
        self._bounds = list(zip(cuts[:-1], cuts[1:]))
        self._paths = [f"{tag}-{k}.npy" for k in range(SHARES)]
        self._futures = [self._submit(k) for k in range(SHARES)]

    def _submit(self, k: int) -> concurrent.futures.Future:
        return self._pool.submit(all_pairs_columns_to_file, *self._args, *self._bounds[k], self._paths[k])

    def table(self) -> np.ndarray:
        """The time table [from, to], waiting for the worker's shares and building half of those it
        has not started here."""
        idle = sorted(k for k in reversed(range(SHARES)) if self._futures[k].cancel())
        for k in idle[: len(idle) // 2]:
            self._futures[k] = self._submit(k)
        here = {k: all_pairs_columns(*self._args, *self._bounds[k]) for k in idle[len(idle) // 2 :]}
        shares = []
        for k in range(SHARES):
            if k in here:
                shares.append(here[k])
            else:
                path = self._futures[k].result()
                shares.append(np.load(path))
                os.remove(path)
        return times_from_columns(shares)

    def discard(self) -> None:
        """A rebuild nobody will use (the run ended): cancel what has not started, remove the rest's files."""
        for future in self._futures:
            if not future.cancel():
                os.remove(future.result())
