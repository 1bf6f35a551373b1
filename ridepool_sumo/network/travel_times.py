"""All-pairs travel-time oracle: dense times and next hops, cached on disk.

Planning asks for millions of node-to-node times per simulated hour, so they are precomputed as a
dense float32 matrix ``time_s[from, to]`` (67 MB for Manhattan). Dijkstra runs once from every node
on the *reversed* graph: its distance row for target ``j`` is the column ``time(·, j)`` and its
predecessor row is the first hop of every node towards ``j``, so one all-pairs run yields both the
times and a next-hop table for moving vehicles along paths (their distances are summed link by link
as they drive, so no all-pairs length table is kept). Tables are cached under a hash of the graph and edge times,
so the static simulator and SUMO refreshes with recurring edge times reload in well under a second.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from ridepool_sumo.data.roads import RoadNetwork
from ridepool_sumo.network.dijkstra import dijkstra_rows
from ridepool_sumo.paths import cache_dir, usual_mode

log = logging.getLogger(__name__)
_TABLES = ("time_s", "next_hop")
_CACHE_FORMAT = "tt-v1"


class TravelTimes:
    """Shortest travel times and next hops between all node pairs of a network.

    ``time_s[i, j]`` (float32, s), ``next_hop[i, j]`` (int32, -1 on the diagonal). ``refresh``
    swaps in new edge times in place.
    """

    def __init__(self, network: RoadNetwork, edge_times_s: np.ndarray | None = None, use_cache: bool = True):
        self.network = network
        self.use_cache = use_cache
        order = np.lexsort((network.edge_to, network.edge_from))
        self._csr_order = order
        self.csr_indptr = np.searchsorted(network.edge_from[order], np.arange(network.n_nodes + 1)).astype(np.int64)
        self.csr_to = network.edge_to[order].astype(np.int32)
        self.csr_length_m = network.length_m[order].astype(np.float64)
        self.refresh(network.time_s if edge_times_s is None else edge_times_s)

    # -- building -------------------------------------------------------------------------------
    def refresh(self, edge_times_s: np.ndarray) -> None:
        """Rebuild (or reload from cache) for new edge times, e.g. SUMO-measured ones."""
        edge_times_s = np.asarray(edge_times_s, dtype=np.float64)
        if edge_times_s.shape != (self.network.n_edges,):
            raise ValueError(f"expected {self.network.n_edges} edge times, got shape {edge_times_s.shape}")
        if not np.all(np.isfinite(edge_times_s)) or (edge_times_s <= 0).any():
            raise ValueError("edge times must be finite and positive")
        self.edge_times_s = edge_times_s
        self.csr_time_s = edge_times_s[self._csr_order]
        self.key = self._cache_key(edge_times_s)
        folder = cache_dir() / "travel_times" / self.key if self.use_cache else None
        if folder is not None and all((folder / f"{t}.npy").is_file() for t in _TABLES):
            tables = {t: np.load(folder / f"{t}.npy") for t in _TABLES}
            log.info("travel times loaded from cache %s", folder)
        else:
            if folder is not None:
                log.info(
                    "building all-pairs travel times and paths for %d nodes (once per set of link times, about 30 s; cached in %s)",
                    self.network.n_nodes,
                    folder,
                )
            t0 = time.perf_counter()
            tables = self._compute(edge_times_s)
            if folder is not None:
                _save_atomically(folder, tables)
                log.info("travel times built in %.0f s", time.perf_counter() - t0)
        self.time_s: np.ndarray = tables["time_s"]
        self.next_hop: np.ndarray = tables["next_hop"]

    def _cache_key(self, edge_times_s: np.ndarray) -> str:
        h = hashlib.sha256(_CACHE_FORMAT.encode())
        for arr in (self.network.edge_from, self.network.edge_to, self.network.length_m, edge_times_s):
            h.update(np.ascontiguousarray(arr).tobytes())
        return h.hexdigest()[:24]

    def replace_times(self, time_s: np.ndarray, edge_times_s: np.ndarray) -> None:
        """Swap in a time matrix computed elsewhere (see :func:`all_pairs_columns`) for planning.

        Only ``time_s`` changes; ``next_hop`` keeps describing the last full build,
        which is right for a backend that routes its vehicles itself (SUMO).
        """
        if time_s.shape != self.time_s.shape:
            raise ValueError(f"time matrix shape {time_s.shape} != {self.time_s.shape}")
        self.time_s = time_s
        self.edge_times_s = np.asarray(edge_times_s, dtype=np.float64)
        self.csr_time_s = self.edge_times_s[self._csr_order]
        self.key = self._cache_key(self.edge_times_s)

    def _compute(self, edge_times_s: np.ndarray) -> dict[str, np.ndarray]:
        net = self.network
        reverse = _reverse_graph(net.n_nodes, net.edge_from, net.edge_to, edge_times_s)
        dist_rev, pred_rev = dijkstra(reverse, directed=True, return_predecessors=True)
        _check_connected(dist_rev)
        time_s = np.ascontiguousarray(dist_rev.T, dtype=np.float32)
        next_hop = np.ascontiguousarray(pred_rev.T, dtype=np.int32)
        next_hop[next_hop < 0] = -1
        return {"time_s": time_s, "next_hop": next_hop}

    # -- queries --------------------------------------------------------------------------------
    @property
    def n_nodes(self) -> int:
        return self.network.n_nodes

    # one layer for the whole day: the interface of :class:`~ridepool_sumo.network.hourly.HourlyTravelTimes`
    layer_start_s = 0.0
    layer_len_s = np.inf

    @property
    def time_layers(self) -> np.ndarray:
        return self.time_s[None]

    @property
    def next_hop_layers(self) -> np.ndarray:
        return self.next_hop[None]

    def path(self, origin: int, destination: int) -> list[int]:
        """Node indices of the shortest path, both ends included."""
        nodes = [int(origin)]
        while nodes[-1] != destination:
            nodes.append(int(self.next_hop[nodes[-1], destination]))
        return nodes


def _reverse_graph(n_nodes: int, edge_from, edge_to, edge_times_s) -> sp.csr_matrix:
    """The graph with every link reversed: a search from j on it finds the times of all nodes to j."""
    return sp.csr_matrix((np.asarray(edge_times_s, np.float64), (edge_to, edge_from)), shape=(n_nodes, n_nodes))


def _check_connected(times: np.ndarray) -> None:
    if not np.isfinite(times).all():
        raise ValueError("road network is not strongly connected: some node pairs have no path")


def all_pairs_columns(
    n_nodes: int, edge_from: np.ndarray, edge_to: np.ndarray, edge_times_s: np.ndarray, first: int, last: int
) -> np.ndarray:
    """The times to nodes ``first .. last - 1`` from every node, one row per target (columns of the
    table, float32), by the compiled Dijkstra (scipy's distances, faster); a plain function, so
    that a worker process can build a share."""
    reverse = _reverse_graph(n_nodes, edge_from, edge_to, edge_times_s)
    return dijkstra_rows(reverse.indptr.astype(np.int64), reverse.indices.astype(np.int64), reverse.data, first, last)


def all_pairs_columns_into(
    path: str, n_nodes: int, edge_from: np.ndarray, edge_to: np.ndarray, edge_times_s: np.ndarray, first: int, last: int
) -> None:
    """:func:`all_pairs_columns` written into columns ``first .. last - 1`` of the time table
    [from, to] in the .npy file at ``path`` (:func:`new_table_file`), mapped shared: every process
    that builds a share writes its columns in place, so nobody copies the table back through a pipe
    or transposes it afterwards."""
    columns = all_pairs_columns(n_nodes, edge_from, edge_to, edge_times_s, first, last)
    _check_connected(columns)
    write_transposed(np.load(path, mmap_mode="r+"), first, columns)


def new_table_file(path: str, n_nodes: int) -> None:
    """An n x n float32 time table in the .npy file at ``path``, for :func:`all_pairs_columns_into`."""
    np.lib.format.open_memmap(path, mode="w+", dtype=np.float32, shape=(n_nodes, n_nodes)).flush()


def write_transposed(out: np.ndarray, first: int, rows: np.ndarray, block: int = 256) -> None:
    """``out[:, first + k] = rows[k]``, a block of rows at a time: numpy's whole-table transposing
    copy, or one strided write, is many times slower."""
    for i in range(0, len(rows), block):
        part = rows[i : i + block]
        out[:, first + i : first + i + len(part)] = part.T


def _save_atomically(folder: Path, tables: dict[str, np.ndarray]) -> None:
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = usual_mode(Path(tempfile.mkdtemp(prefix=folder.name + ".", dir=folder.parent)))
    try:
        for name, arr in tables.items():
            np.save(tmp / f"{name}.npy", arr)
        if folder.exists():  # another process finished first; its tables are identical
            shutil.rmtree(tmp)
        else:
            os.replace(tmp, folder)
    except OSError:
        shutil.rmtree(tmp, ignore_errors=True)
        if not folder.exists():
            raise
