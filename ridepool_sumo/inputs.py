"""Load the Manhattan inputs every command needs: road network, zones, travel-time oracle."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

from ridepool_sumo.data.roads import RoadNetwork, load_road_network
from ridepool_sumo.data.zones import ZoneMap, build_zone_map
from ridepool_sumo.network import TravelTimes
from ridepool_sumo.paths import resolve_data_dir

log = logging.getLogger(__name__)


@dataclass(eq=False)
class ManhattanInputs:
    data_dir: Path
    network: RoadNetwork
    zones: ZoneMap
    travel_times: TravelTimes


def load_inputs(data_dir: str | Path | None = None, day_type: str = "week") -> ManhattanInputs:
    """Network (daily-mean link times of ``day_type``), zones and all-pairs travel times."""
    root = resolve_data_dir(data_dir)
    network = load_road_network(root, day_type)
    zones = build_zone_map(network, root)
    log.info("network: %d nodes, %d edges; %d zones", network.n_nodes, network.n_edges, zones.n_zones)
    return ManhattanInputs(root, network, zones, TravelTimes(network))
