"""Small real inputs for tests: random strongly connected road graphs and their travel times."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd

from ridepool_sumo.data.roads import RoadNetwork
from ridepool_sumo.network import TravelTimes


def random_network(n_nodes: int, seed: int, extra_edges: int | None = None, extent_m: float = 3000.0) -> RoadNetwork:
    """A strongly connected random directed graph: a ring through all nodes plus random chords."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(0, extent_m, n_nodes)
    y = rng.uniform(0, extent_m, n_nodes)
    perm = rng.permutation(n_nodes)
    pairs = {(int(perm[k]), int(perm[(k + 1) % n_nodes])) for k in range(n_nodes)}
    for _ in range(extra_edges if extra_edges is not None else 2 * n_nodes):
        u, v = (int(a) for a in rng.integers(0, n_nodes, 2))
        if u != v:
            pairs.add((u, v))
    pairs = sorted(pairs)
    e_from = np.array([p[0] for p in pairs], dtype=np.int32)
    e_to = np.array([p[1] for p in pairs], dtype=np.int32)
    length = np.maximum(1.0, np.hypot(x[e_from] - x[e_to], y[e_from] - y[e_to]))
    time = np.round(length / rng.uniform(5, 12, len(pairs)), 1) + 1.0
    return RoadNetwork(
        node_id=np.arange(1, n_nodes + 1),
        lat=40.75 + y / 111_000,
        lon=-73.98 + x / 84_000,
        x_m=x,
        y_m=y,
        edge_id=np.arange(1, len(pairs) + 1),
        edge_from=e_from,
        edge_to=e_to,
        length_m=length,
        time_s=time,
        hourly_by_column_s=np.repeat(time[:, None], 24, axis=1),
    )


def random_travel_times(n_nodes: int, seed: int, extent_m: float = 3000.0) -> TravelTimes:
    return TravelTimes(random_network(n_nodes, seed, extent_m=extent_m), use_cache=False)


def straight_pair(grid) -> tuple[str, str, str]:
    """Three consecutive links of the grid going straight: e1 -> e2 -> e3."""
    net = grid.network
    ids = grid.sumo_edge_ids
    for a in range(net.n_edges):
        for b in np.flatnonzero(net.edge_from == net.edge_to[a]):
            for c in np.flatnonzero(net.edge_from == net.edge_to[b]):

                def straight(p, q):
                    return np.isclose(
                        net.x_m[net.edge_from[p]] - net.x_m[net.edge_to[p]],
                        net.x_m[net.edge_from[q]] - net.x_m[net.edge_to[q]],
                    )

                if (
                    straight(a, b)
                    and straight(b, c)
                    and net.edge_to[c] != net.edge_from[a]
                    and net.edge_to[b] != net.edge_from[a]
                ):
                    return ids[a], ids[int(b)], ids[int(c)]
    raise AssertionError("the grid has no three straight links")


def parse_stopinfo(path: Path) -> pd.DataFrame:
    """SUMO's stop output: one row per act a stop performed (listed, and it (un)loaded someone)."""
    rows = []
    for el in ET.parse(path).getroot().iter("stopinfo"):
        loaded, unloaded = int(el.get("loadedPersons")), int(el.get("unloadedPersons"))
        for act in el.get("actType", "").split(","):
            parts = act.split()
            if parts and ((parts[0] == "pickup" and loaded) or (parts[0] == "dropOff" and unloaded)):
                rows.append(
                    {
                        "vehicle": int(el.get("id")[1:]),
                        "kind": "pickup" if parts[0] == "pickup" else "dropoff",
                        "request_id": int(parts[1][1:]),
                        "started": float(el.get("started")),
                        "aboard_after": int(el.get("initialPersons")) + loaded - unloaded,
                    }
                )
    return pd.DataFrame(rows)


def write_tripinfo(run: Path, trips: list[tuple[str, float, float, str]]) -> None:
    """``trips``: (id, depart, duration, vaporized); duration < 0: not arrived."""
    lines = [
        f'    <tripinfo id="{i}" depart="{d:.2f}" arrival="{d + t if t >= 0 else -1:.2f}" duration="{t:.2f}"'
        + (f' vaporized="{v}"' if v else "")
        + "/>"
        for i, d, t, v in trips
    ]
    (run / "sumo").mkdir(parents=True)
    (run / "sumo" / "tripinfo.xml").write_text("<tripinfos>\n" + "\n".join(lines) + "\n</tripinfos>\n")
