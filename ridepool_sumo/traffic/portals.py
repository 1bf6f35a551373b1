"""Where through traffic enters and leaves Manhattan: the Manhattan ends of its bridges and tunnels.

Coordinates are the Manhattan-side approaches (WGS84, read off a map to ~100 m); a portal's node
is the network node nearest to it. ``weight`` is a rough relative share of the crossing's daily
vehicles (rounded from public crossing counts of NYC DOT and the Port Authority; their order of
magnitude is what matters: the GWB carries several times what the Brooklyn-Battery Tunnel does).
A scenario can replace the list (``[background] portals``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ridepool_sumo.data.roads import RoadNetwork, haversine_m


@dataclass(frozen=True)
class Portal:
    name: str
    lat: float
    lon: float
    weight: float


MANHATTAN_PORTALS = (
    Portal("George Washington Bridge", 40.8490, -73.9440, 28.0),
    Portal("Lincoln Tunnel", 40.7577, -73.9977, 11.0),
    Portal("Holland Tunnel", 40.7255, -74.0070, 8.0),
    Portal("Brooklyn-Battery Tunnel", 40.7022, -74.0137, 5.0),
    Portal("Brooklyn Bridge", 40.7124, -74.0036, 11.0),
    Portal("Manhattan Bridge", 40.7156, -73.9936, 7.0),
    Portal("Williamsburg Bridge", 40.7185, -73.9866, 10.0),
    Portal("Queens-Midtown Tunnel", 40.7472, -73.9755, 8.0),
    Portal("Queensboro Bridge", 40.7596, -73.9617, 17.0),
    Portal("RFK (Triborough) Bridge", 40.8020, -73.9300, 15.0),
    Portal("145th St and Macombs Dam bridges", 40.8240, -73.9340, 6.0),
    Portal("Broadway Bridge", 40.8730, -73.9110, 4.0),
)
MAX_SNAP_M = 800.0
"""A portal farther than this from every node is a mistake in the list (or another network)."""


def portal_nodes(
    network: RoadNetwork, portals: tuple[Portal, ...] = MANHATTAN_PORTALS
) -> tuple[np.ndarray, np.ndarray]:
    """(node index, weight) of each portal: the nearest network node."""
    nodes, weights = [], []
    for p in portals:
        d = haversine_m(network.lat, network.lon, np.full(network.n_nodes, p.lat), np.full(network.n_nodes, p.lon))
        k = int(np.argmin(d))
        if d[k] > MAX_SNAP_M:
            raise ValueError(f"portal {p.name!r} is {d[k]:.0f} m from the nearest node (more than {MAX_SNAP_M:.0f} m)")
        nodes.append(k)
        weights.append(p.weight)
    return np.asarray(nodes, dtype=np.int64), np.asarray(weights, dtype=float)
