"""Episodes: each vehicle's day as (state, reward) pairs on the interval x zone grid.

State s_k = (interval k, zone of the vehicle at the start of interval k); reward r_k = number of
requests newly assigned to the vehicle during interval k (the paper's r_{t+1} for state S_t). Two
readers produce the same format: the controller's events (positions every step) and SUMO's FCD
output (edge -> the node at its end -> zone), both with the controller's assignment log.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

INTERVAL_S = 300.0
N_INTERVALS = 288


@dataclass(eq=False)
class Episodes:
    """Dense (vehicle x interval) matrices; ``zone`` is -1 where the vehicle has no state."""

    zone: np.ndarray  # int16 (V, K)
    reward: np.ndarray  # int32 (V, K)
    date: str = ""

    @property
    def n_vehicles(self) -> int:
        return self.zone.shape[0]

    @property
    def n_intervals(self) -> int:
        return self.zone.shape[1]

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, Episodes)
            and np.array_equal(self.zone, other.zone)
            and np.array_equal(self.reward, other.reward)
        )


def _interval_of(t_s: np.ndarray, interval_s: float) -> np.ndarray:
    return np.floor(np.asarray(t_s) / interval_s + 1e-9).astype(np.int64)


def rewards_from_assignments(
    assignments: pd.DataFrame, n_vehicles: int, n_intervals: int, interval_s: float
) -> np.ndarray:
    reward = np.zeros((n_vehicles, n_intervals), dtype=np.int32)
    k = _interval_of(assignments["t_s"].to_numpy(), interval_s)
    ok = (k >= 0) & (k < n_intervals)
    np.add.at(reward, (assignments["vehicle"].to_numpy()[ok], k[ok]), 1)
    return reward


def states_from_samples(t_s, vehicle, zone, n_vehicles: int, n_intervals: int, interval_s: float) -> np.ndarray:
    """Zone at each interval start, from position samples taken exactly at those instants."""
    t_s, vehicle, zone = np.asarray(t_s), np.asarray(vehicle), np.asarray(zone)
    k = _interval_of(t_s, interval_s)
    at_start = np.isclose(t_s, k * interval_s) & (k >= 0) & (k < n_intervals)
    out = np.full((n_vehicles, n_intervals), -1, dtype=np.int16)
    out[vehicle[at_start], k[at_start]] = zone[at_start]
    return out


def episodes_from_events(
    tables: dict[str, pd.DataFrame], date: str = "", interval_s: float = INTERVAL_S, n_intervals: int = N_INTERVALS
) -> Episodes:
    """Episodes from a run's ``positions`` and ``assignments`` tables (any backend)."""
    pos = tables["positions"]
    n_v = int(pos["vehicle"].max()) + 1 if len(pos) else 0
    zone = states_from_samples(pos["t_s"], pos["vehicle"], pos["zone"], n_v, n_intervals, interval_s)
    return Episodes(zone, rewards_from_assignments(tables["assignments"], n_v, n_intervals, interval_s), date)


def episodes_from_fcd(
    fcd: pd.DataFrame,
    fcd_node: np.ndarray,
    assignments: pd.DataFrame,
    node_zone: np.ndarray,
    n_vehicles: int,
    date: str = "",
    interval_s: float = INTERVAL_S,
    n_intervals: int = N_INTERVALS,
) -> Episodes:
    """Episodes from SUMO FCD (``t_s, vehicle``) and the node each FCD row stands for
    (:func:`ridepool_sumo.sim.sumo.statistics.fcd_nodes`, the backend's own position rule)."""
    zone = node_zone[np.asarray(fcd_node, dtype=np.int64)]
    states = states_from_samples(fcd["t_s"], fcd["vehicle"], zone, n_vehicles, n_intervals, interval_s)
    return Episodes(states, rewards_from_assignments(assignments, n_vehicles, n_intervals, interval_s), date)
