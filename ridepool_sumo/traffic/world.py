"""A scenario's background traffic, assembled: OD model, free-flow world, trips for a window.

Free flow is the data's fastest clock hour (the night's, 05:00 on Manhattan weekdays): SUMO's link
speeds are the speed calibration of that hour, so a lone car realises its link times, and the
background vehicles are what slows the other hours down. A network whose hours are all alike (a
generated test grid) uses the daily-mean speeds.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ridepool_sumo.network import TravelTimes
from ridepool_sumo.paths import data_file, resolve_data_dir
from ridepool_sumo.scenario import SumoScenario
from ridepool_sumo.traffic.od import ODModel, even_weights, mixed_weights, zone_activity_weights
from ridepool_sumo.traffic.portals import portal_nodes
from ridepool_sumo.traffic.trips import Trips, sample_trips

TLC_SAMPLE = "trips/tlc_yellow_2024H1_sample10k.parquet"


def free_flow_hour(scenario: SumoScenario) -> int | None:
    """The clock hour with the shortest total link time, or None when its link times are the
    daily means (a network whose hours are alike): the daily-mean speeds are then free flow."""
    net = scenario.network
    hour = int(np.argmin([net.hourly_time_s(h).sum() for h in range(24)]))
    return None if np.allclose(net.hourly_time_s(hour), net.time_s) else hour


def free_flow_times(scenario: SumoScenario) -> np.ndarray:
    """The data's link times at free flow (closed links: the closure time)."""
    net = scenario.planning_network
    hour = free_flow_hour(scenario)
    return net.time_s if hour is None else net.hourly_time_s(hour)


def od_model(scenario: SumoScenario, data_dir: Path | str | None = None) -> ODModel:
    """Manhattan: TLC zone activity + bridge and tunnel portals; a net without zones: even weights."""
    bg = scenario.background
    tau = bg.tau_s if bg else 900.0
    if scenario.zone_of_node is None:
        return ODModel(even_weights(scenario.network.n_nodes), tau)
    sample = pd.read_parquet(
        data_file(resolve_data_dir(data_dir or scenario.data_dir), TLC_SAMPLE), columns=["PULocationID", "DOLocationID"]
    )
    internal = zone_activity_weights(
        sample["PULocationID"].to_numpy(), sample["DOLocationID"].to_numpy(), scenario.zone_of_node
    )
    nodes, weights = portal_nodes(scenario.network)
    return ODModel(mixed_weights(internal, nodes, weights, bg.portal_share if bg else 0.0), tau)


@dataclass
class BackgroundWorld:
    """What a SUMO run with background traffic needs besides the fleet."""

    scenario: SumoScenario
    model: ODModel
    free_flow_s: np.ndarray
    time_s: np.ndarray  # all-pairs free-flow times (the OD model's deterrence)

    @classmethod
    def of(cls, scenario: SumoScenario, data_dir: Path | str | None = None) -> BackgroundWorld:
        free = free_flow_times(scenario)
        return cls(scenario, od_model(scenario, data_dir), free, TravelTimes(scenario.planning_network, free).time_s)

    def trips(self, volume_per_hour: np.ndarray, t0: float, t1: float, seed: int, day: int = 0) -> Trips:
        return sample_trips(
            self.model,
            volume_per_hour,
            t0,
            t1,
            self.scenario.network,
            self.time_s,
            seed,
            self.scenario.open_edge_mask(),
            day,
        )
