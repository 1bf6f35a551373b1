"""The forecast stack of the next swap: the layers whose link times moved rebuilt in the worker
(one :class:`~ridepool_sumo.sim.sumo.rebuild.Rebuild` each), the others kept from the stack."""

from __future__ import annotations

import concurrent.futures

import numpy as np

from ridepool_sumo.data.roads import RoadNetwork
from ridepool_sumo.forecast.stack import ForecastStack
from ridepool_sumo.sim.sumo.rebuild import Rebuild


class StackRebuild:
    """Layers starting at ``starts`` with link times ``wanted`` (layers, edges): a layer already in
    ``stack`` keeps its times on every link that moved by at most ``deadband`` (relative), and is
    rebuilt only if some link moved; a layer new to the stack is built."""

    def __init__(
        self,
        pool: concurrent.futures.ProcessPoolExecutor,
        network: RoadNetwork,
        stack: ForecastStack,
        starts: np.ndarray,
        wanted: np.ndarray,
        deadband: float,
        tag: str,
    ) -> None:
        self.starts = starts
        self.edge_times = wanted.copy()
        self._rebuilds: dict[int, Rebuild] = {}
        for k, start in enumerate(starts.tolist()):
            old = stack.edge_times_of(start)
            if old is not None:
                moved = np.abs(wanted[k] / old - 1.0) > deadband
                self.edge_times[k] = np.where(moved, wanted[k], old)
                if not moved.any():
                    continue
            self._rebuilds[k] = Rebuild(pool, network, self.edge_times[k], f"{tag}-{k}")
        self.changes = bool(self._rebuilds) or stack.layer_start_s != float(starts[0])
        self.tables = len(self._rebuilds)

    def install(self, stack: ForecastStack) -> None:
        """The new stack, a new array (kept layers copied), swapped in."""
        n = stack.base.n_nodes
        layers = np.empty((len(self.starts), n, n), np.float32)
        for k, start in enumerate(self.starts.tolist()):
            layers[k] = self._rebuilds[k].table() if k in self._rebuilds else stack.layer_of(start)
        stack.install(float(self.starts[0]), layers, self.edge_times)

    def discard(self) -> None:
        for rebuild in self._rebuilds.values():
            rebuild.discard()
