"""The inputs every command needs: road network, zones, travel-time oracle, and what they came from.

A scenario's ``[network] source`` says which adapter loads them: ``data:manhattan`` reads the
Alonso-Mora CSVs and the TLC zones of the data directory; ``net`` reads the city's SUMO net, zones
file and trips file (``docs/own-city.md``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

from ridepool_sumo.data.roads import DAY_TYPES, RoadNetwork, load_road_network
from ridepool_sumo.data.sumo_net import SumoNetwork, load_sumo_network
from ridepool_sumo.data.zone_file import city_zone_map
from ridepool_sumo.data.zones import ZONES_FILE, ZoneMap, build_zone_map
from ridepool_sumo.network import TravelTimes
from ridepool_sumo.paths import SCENARIOS_DIR, data_file, resolve_data_dir
from ridepool_sumo.run_config import DEFAULT_SCENARIO
from ridepool_sumo.scenario.spec import CitySpec, read_spec

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class City:
    """A city brought as files: its spec and its SUMO network (ids of nodes and links)."""

    spec: CitySpec
    net: SumoNetwork


@dataclass(eq=False)
class Inputs:
    data_dir: Path
    network: RoadNetwork
    zones: ZoneMap
    travel_times: TravelTimes | None  # None from load_map
    input_files: list[Path] = field(default_factory=list)  # what the network and zones were read from
    city: City | None = None


def load_inputs(data_dir: str | Path | None = None, day_type: str = "week", scenario: str = DEFAULT_SCENARIO) -> Inputs:
    """Network (daily-mean link times; Manhattan's of ``day_type``), zones and all-pairs travel times."""
    inputs = load_map(data_dir, day_type, scenario)
    log.info(
        "network: %d nodes, %d edges; %d zones", inputs.network.n_nodes, inputs.network.n_edges, inputs.zones.n_zones
    )
    inputs.travel_times = TravelTimes(inputs.network)
    return inputs


def load_map(data_dir: str | Path | None = None, day_type: str = "week", scenario: str = DEFAULT_SCENARIO) -> Inputs:
    """Network and zones only (``travel_times`` None): what a figure of zones needs."""
    root = resolve_data_dir(data_dir)
    spec = read_spec(scenario, SCENARIOS_DIR).city
    if spec is None:
        network = load_road_network(root, day_type)
        zones = build_zone_map(network, root)
        files = [data_file(root, f) for f in ("manhattan/points.csv", "manhattan/edges.csv", DAY_TYPES[day_type])]
        return Inputs(root, network, zones, None, [*files, data_file(root, ZONES_FILE)])
    net = load_sumo_network(spec.net_file, spec.link_times)
    if net.edges_left_out:
        log.info("%s: %d taxi edges outside the largest connected set left out", spec.net_file, net.edges_left_out)
    zones = city_zone_map(net.network, spec.zones_file, spec.zone_id_field, net.junction_ids)
    return Inputs(root, net.network, zones, None, spec.files(), City(spec, net))
