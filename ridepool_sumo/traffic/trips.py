"""Background trips for a time window, written as SUMO ``<trip>`` elements that SUMO routes itself.

Per clock hour h the number of trips starting in it is Poisson(volume[h] x the hour's share of the
window), departures uniform within it; an origin node's trip starts on one of its open outgoing
links, a destination's ends on one of its open incoming links (both drawn). SUMO computes each
route when the vehicle departs, on the network as it is then (closed links excluded).

Each clock-hour piece draws from its own random stream, keyed on the seed, the day and the
piece's start. Each day is its own draw of the model: two weekdays share their volumes, not their
trips (so a travel-time profile learned on one day has not seen the other's). An hour's trips
depend on its own volume only, so a calibration that changes one hour's volume
leaves every other hour's trips as they were (with one stream for the window, 47 % of the trips
before 17:00 changed links when 19 h's volume changed 10 %), and an hour run alone after its
warm-up gets the same trips as that hour in a run over the whole window.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from ridepool_sumo.data.roads import RoadNetwork
from ridepool_sumo.traffic.od import ODModel

BACKGROUND_VTYPE = "background"
BACKGROUND_PREFIX = "bg"
"""Background vehicle ids are ``bg<k>``; the fleet's are ``v<k>``."""


@dataclass(frozen=True)
class Trips:
    depart_s: np.ndarray
    origin: np.ndarray  # node index
    dest: np.ndarray
    from_edge: np.ndarray  # edge index
    to_edge: np.ndarray

    def __len__(self) -> int:
        return len(self.depart_s)


def window_hours(t0: float, t_end: float) -> list[int]:
    """The clock hours a window [t0, t_end) touches (whose volumes a run drives)."""
    return sorted({int(t // 3600) % 24 for t in np.arange(t0, t_end, 60.0)})


def with_warmup(volume_per_hour: np.ndarray, begin: float, t0: float) -> np.ndarray:
    """The volumes with the warm-up [begin, t0) driving at t0's hour's volume (a warm-up hour is
    another clock hour, whose own volume is not what the window starts with)."""
    out = np.asarray(volume_per_hour, dtype=float).copy()
    first = int(t0 // 3600) % 24
    for h in {int(t // 3600) % 24 for t in np.arange(begin, t0, 60.0)} - {first}:
        out[h] = out[first]
    return out


def hour_pieces(t0: float, t1: float) -> list[tuple[float, float, int]]:
    """(start, end, clock hour) of each clock-hour piece of [t0, t1)."""
    pieces = []
    t = t0
    while t < t1:
        end = min((np.floor(t / 3600.0) + 1) * 3600.0, t1)
        pieces.append((t, end, int(t // 3600) % 24))
        t = end
    return pieces


def sample_trips(
    model: ODModel,
    volume_per_hour: np.ndarray,
    t0: float,
    t1: float,
    network: RoadNetwork,
    time_s: np.ndarray,
    seed: int,
    open_edge: np.ndarray | None = None,
    day: int = 0,
) -> Trips:
    """The background trips departing in [t0, t1) of ``day`` (a date's ordinal), sorted by
    departure (a piece's trips depend only on the seed, the day, the piece and its hour's volume)."""
    volume_per_hour = np.asarray(volume_per_hour, dtype=float)
    if volume_per_hour.shape != (24,) or (volume_per_hour < 0).any():
        raise ValueError("volume_per_hour must be 24 non-negative numbers")
    open_edge = np.ones(network.n_edges, bool) if open_edge is None else np.asarray(open_edge, bool)
    out_links = _links_by_node(network.edge_from, open_edge, network.n_nodes)
    in_links = _links_by_node(network.edge_to, open_edge, network.n_nodes)
    can_end = (out_links.count > 0) & (in_links.count > 0)
    sampler = model.sampler(time_s, allowed=can_end)  # the N x N matrix once, not once per hour
    parts = []
    for start, end, hour in hour_pieces(t0, t1):
        rng = np.random.default_rng([seed, 77, day, int(round(start))])
        o, d = sampler.draw(int(rng.poisson(volume_per_hour[hour] * (end - start) / 3600.0)), rng)
        o, d = o.astype(np.int64), d.astype(np.int64)
        parts.append((rng.uniform(start, end, len(o)), o, d, out_links.draw(o, rng), in_links.draw(d, rng)))
    if not parts:
        return Trips(*(np.zeros(0, dtype) for dtype in (float, np.int64, np.int64, np.int64, np.int64)))
    depart, origin, dest, from_edge, to_edge = (np.concatenate(column) for column in zip(*parts))
    order = np.argsort(depart, kind="stable")
    return Trips(depart[order], origin[order], dest[order], from_edge[order], to_edge[order])


@dataclass(frozen=True)
class _LinksByNode:
    """The open links at each node, in CSR form: node i's are ``edges[cut[i]:cut[i + 1]]``."""

    edges: np.ndarray
    cut: np.ndarray

    @property
    def count(self) -> np.ndarray:
        return np.diff(self.cut)

    def draw(self, nodes: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """One of each node's links, uniformly (every node given has at least one)."""
        pick = np.floor(rng.random(len(nodes)) * self.count[nodes]).astype(np.int64)
        return self.edges[self.cut[nodes] + pick].astype(np.int64)


def _links_by_node(end_node: np.ndarray, open_edge: np.ndarray, n_nodes: int) -> _LinksByNode:
    edges = np.flatnonzero(open_edge)
    order = edges[np.argsort(end_node[edges], kind="stable")]
    return _LinksByNode(order, np.searchsorted(end_node[order], np.arange(n_nodes + 1)))


def write_trips(trips: Trips, sumo_edge_ids: list[str], path: Path) -> Path:
    """A SUMO route file of ``trips`` (vType ``background``, ids ``bg<k>``). A trip gets SUMO's
    routing device, so SUMO routes each car at departure by its current link times (the moving
    average of the last 180 s), not by free flow; the vType's device parameters can add rerouting
    on the way (tried and retired: ``results/congestion/findings.md``)."""
    with open(path, "w", encoding="utf-8") as fh:
        fh.write("<routes>\n")
        for k, (t, a, b) in enumerate(zip(trips.depart_s.tolist(), trips.from_edge.tolist(), trips.to_edge.tolist())):
            fh.write(
                f'    <trip id="{BACKGROUND_PREFIX}{k}" type="{BACKGROUND_VTYPE}" depart="{t:.2f}" '
                f'from={quoteattr(sumo_edge_ids[a])} to={quoteattr(sumo_edge_ids[b])} departLane="best" departSpeed="max"/>\n'
            )
        fh.write("</routes>\n")
    return path
