"""All-pairs shortest times by Dijkstra from every node, compiled (times only, no paths).

A SUMO run with congestion-aware planning rebuilds the all-pairs table every few simulated
minutes in a worker process; at night SUMO steps a period faster than scipy's Dijkstra builds
the table, and the run waits. This one is faster (a binary heap with lazy deletion
over the CSR arrays). Its distances equal scipy's to the last bit: a node's distance is the
minimum over its in-neighbours of (their distance + the link time), whatever the order of the
search, so any correct Dijkstra finds the same float sums. Paths (next hops) are left to scipy,
whose choice among equal-time paths depends on its search order.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def dijkstra_rows(indptr: np.ndarray, indices: np.ndarray, weights: np.ndarray, first: int, last: int) -> np.ndarray:
    """``out[s - first, i]`` = shortest time from ``s`` to ``i`` over the CSR graph for the sources
    ``first <= s < last`` (float32; inf where none), so that shares can be built apart."""
    n = len(indptr) - 1
    out = np.empty((last - first, n), np.float32)
    dist = np.empty(n)
    done = np.zeros(n, np.bool_)
    heap_d = np.empty(len(indices) + n)
    heap_v = np.empty(len(indices) + n, np.int64)
    for s in range(first, last):
        dist[:] = np.inf
        done[:] = False
        dist[s] = 0.0
        heap_d[0], heap_v[0], size = 0.0, s, 1
        while size:
            d, u = heap_d[0], heap_v[0]
            size -= 1
            _sift_down(heap_d, heap_v, size)
            if done[u]:
                continue
            done[u] = True
            for k in range(indptr[u], indptr[u + 1]):
                v = indices[k]
                nd = d + weights[k]
                if nd < dist[v]:
                    dist[v] = nd
                    _push(heap_d, heap_v, size, nd, v)
                    size += 1
        for i in range(n):
            out[s - first, i] = dist[i]
    return out


@numba.njit(cache=True, inline="always")
def _push(heap_d, heap_v, size, d, v):
    i = size
    while i > 0:
        parent = (i - 1) // 2
        if heap_d[parent] <= d:
            break
        heap_d[i], heap_v[i] = heap_d[parent], heap_v[parent]
        i = parent
    heap_d[i], heap_v[i] = d, v


@numba.njit(cache=True, inline="always")
def _sift_down(heap_d, heap_v, size):
    """Move the last element (index ``size``) to the root's place and restore the heap."""
    d, v = heap_d[size], heap_v[size]
    i = 0
    while True:
        child = 2 * i + 1
        if child >= size:
            break
        if child + 1 < size and heap_d[child + 1] < heap_d[child]:
            child += 1
        if heap_d[child] >= d:
            break
        heap_d[i], heap_v[i] = heap_d[child], heap_v[child]
        i = child
    heap_d[i], heap_v[i] = d, v
