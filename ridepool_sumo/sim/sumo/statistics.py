"""What a finished SUMO run's outputs say beyond the event books: its traffic (teleports,
collisions, the background trips) and the node each FCD row stands for."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ridepool_sumo.core.stops import StopModel
from ridepool_sumo.scenario import SumoScenario
from ridepool_sumo.sumo_io.outputs import (
    STATISTICS_FILE,
    TRIPINFO_FILE,
    finished,
    read_statistics,
    read_tripinfo,
    removed,
)
from ridepool_sumo.traffic.trips import BACKGROUND_PREFIX


def traffic_statistics(sumo_dir: Path, window: tuple[float, float]) -> dict:
    """SUMO's teleports (gridlock jumps, all vehicles), collisions and, with background traffic, its
    trips that departed in the window: how many, how many finished, how many were taken off the
    network before their end (TraCI's removals: gridlock relief, the drain; and SUMO's teleports
    that found no place to land), and the finished ones' mean, median and p90 duration and mean
    time loss (near the tipping point the mean is the gridlock tail's, the median the typical trip's)."""
    stats: dict = {}
    safety = read_statistics(sumo_dir / STATISTICS_FILE)
    if safety.teleports is not None:
        stats["teleports"] = safety.teleports
    if safety.collisions is not None:
        stats["collisions"] = safety.collisions
    trips = read_tripinfo(sumo_dir / TRIPINFO_FILE, prefix=BACKGROUND_PREFIX)
    if len(trips):
        trips = trips[(trips["depart"] >= window[0]) & (trips["depart"] < window[1])]
        by_hour = {f"{int(h):02d}": trip_stats(g) for h, g in trips.groupby(trips["depart"] // 3600 % 24)}
        mean_length = float(finished(trips)["length_m"].mean())
        stats["background"] = {**trip_stats(trips), "mean_length_m": mean_length, "by_depart_hour": by_hour}
    return stats


def trip_stats(trips: pd.DataFrame) -> dict:
    """How many of ``trips`` departed, finished and were removed, and the finished ones' mean,
    median and p90 duration and mean time loss."""
    done = finished(trips)
    return {
        "trips_departed": len(trips),
        "trips_finished": len(done),
        "trips_removed": int(removed(trips).sum()),
        "mean_duration_s": float(done["duration"].mean()),
        "median_duration_s": float(done["duration"].median()),
        "p90_duration_s": float(done["duration"].quantile(0.9)),
        "mean_time_loss_s": float(done["time_loss"].mean()),
    }


def fcd_nodes(scenario: SumoScenario, fcd: pd.DataFrame) -> np.ndarray:
    """The node each FCD row stands for, by the rule of the live fleet state (:meth:`StopModel.position_nodes`)."""
    index = {e: k for k, e in enumerate(scenario.sumo_edge_ids)}
    edge = fcd["edge"].map(index)
    if edge.isna().any():
        raise ValueError(f"FCD edge {fcd.loc[edge.isna(), 'edge'].iloc[0]!r} is not an edge of the scenario network")
    model = StopModel.on_stop_links(scenario.network, scenario.network.time_s)
    return model.position_nodes(scenario.network, edge.to_numpy(np.int64), fcd["pos_m"].to_numpy())
