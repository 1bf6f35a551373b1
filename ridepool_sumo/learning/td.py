"""n-step temporal-difference policy evaluation on the interval x zone grid (paper Eqs. 2-4, Alg. 1).

For a vehicle in state S_k (interval k, zone z) the n-step return is

    G_k = r_k + γ r_{k+1} + ... + γ^{n-1} r_{k+n-1} + γ^n V(S_{k+n})

with r_k the requests assigned to it during interval k (the paper's r_{t+1}). Every visit updates
N(S_k) += 1 and V(S_k) += (G_k - V(S_k)) / N(S_k); values start at 0; days update one table in
date order.

Truncation: a vehicle's episode ends at its last state of the day (interval 287 for a full day).
Where k + n passes that end, the return sums the rewards up to the end and does not bootstrap:
the day's end is terminal, as nothing is simulated after it. A vehicle without a state at k + n
(a gap in its samples) gets no bootstrap either.

Vectorization is exact: Algorithm 1 walks intervals in increasing order and updates only states
of the current interval, while a return at interval k reads V at interval k + n > k, which no
update of the same day has touched yet. So a day's returns all use the table as it was before the
day, and the sequential incremental means equal (N·V + ΣG) / (N + m) per state.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from ridepool_sumo.learning.episodes import INTERVAL_S, N_INTERVALS, Episodes


@dataclass(frozen=True)
class TDConfig:
    n: int = 12
    gamma: float = 0.9
    interval_s: float = INTERVAL_S
    n_intervals: int = N_INTERVALS

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(eq=False)
class ValueTable:
    """V(t, z) and the visit counts N(t, z); ``days`` lists the episodes' dates in learning order."""

    value: np.ndarray  # float64 (K, Z)
    count: np.ndarray  # int64 (K, Z)
    config: TDConfig = field(default_factory=TDConfig)
    days: list[str] = field(default_factory=list)

    @classmethod
    def zeros(cls, n_zones: int, config: TDConfig = TDConfig()) -> ValueTable:
        return cls(
            np.zeros((config.n_intervals, n_zones)), np.zeros((config.n_intervals, n_zones), dtype=np.int64), config
        )

    @property
    def n_zones(self) -> int:
        return self.value.shape[1]

    def interval_of(self, t_s: np.ndarray) -> np.ndarray:
        """Interval index of times; times beyond the day use the last interval."""
        k = np.floor(np.asarray(t_s, dtype=float) / self.config.interval_s).astype(np.int64)
        return np.clip(k, 0, self.config.n_intervals - 1)

    def lookup(self, t_s: np.ndarray, zone: np.ndarray) -> np.ndarray:
        return self.value[self.interval_of(t_s), np.asarray(zone, dtype=np.int64)]


def n_step_returns(episodes: Episodes, value: np.ndarray, n: int, gamma: float) -> np.ndarray:
    """G for every (vehicle, interval) with a state; NaN elsewhere (rule in the module docstring)."""
    zone, reward = episodes.zone, episodes.reward.astype(np.float64)
    n_v, n_k = zone.shape
    has_state = zone >= 0
    last = n_k - 1 - np.argmax(has_state[:, ::-1], axis=1)  # a row without any state ends NaN anyway
    k = np.arange(n_k)[None, :]
    g = np.zeros((n_v, n_k))
    for i in range(min(n, n_k)):
        shifted = np.zeros_like(reward)
        shifted[:, : n_k - i] = reward[:, i:]
        g += np.where(k + i <= last[:, None], gamma**i * shifted, 0.0)
    boot_zone = np.full((n_v, n_k), -1, dtype=np.int64)  # the state at k + n, -1 past the day or in a gap
    boot_zone[:, : max(n_k - n, 0)] = zone[:, n:]
    can_boot = boot_zone >= 0  # a state at k + n lies at or before the episode's last one
    boot = np.zeros((n_v, n_k))
    boot[can_boot] = value[np.broadcast_to(k + n, (n_v, n_k))[can_boot], boot_zone[can_boot]]
    g += gamma**n * boot
    return np.where(has_state, g, np.nan)


def learn_day(table: ValueTable, episodes: Episodes) -> ValueTable:
    """Update ``table`` in place with one day of episodes; returns it."""
    if episodes.n_intervals != table.config.n_intervals:
        raise ValueError(f"episodes have {episodes.n_intervals} intervals, the table {table.config.n_intervals}")
    if episodes.zone.size and episodes.zone.max() >= table.n_zones:
        raise ValueError(f"zone index {int(episodes.zone.max())} outside the table's {table.n_zones} zones")
    g = n_step_returns(episodes, table.value, table.config.n, table.config.gamma)
    ok = ~np.isnan(g)
    k = np.broadcast_to(np.arange(episodes.n_intervals)[None, :], g.shape)[ok]
    z = episodes.zone[ok].astype(np.int64)
    flat = k * table.n_zones + z
    size = table.value.size
    m = np.bincount(flat, minlength=size).reshape(table.value.shape)
    s = np.bincount(flat, weights=g[ok], minlength=size).reshape(table.value.shape)
    new_count = table.count + m
    visited = m > 0
    table.value[visited] = (table.count[visited] * table.value[visited] + s[visited]) / new_count[visited]
    table.count = new_count
    table.days.append(episodes.date)
    return table
