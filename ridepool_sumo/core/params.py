"""Service parameters; defaults are the paper's and its predecessor's (Namdarpour et al. 2024)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class ServiceParams:
    max_wait_s: float = 600.0
    """w_max: latest pickup = submission + max_wait_s; pending requests are rejected after it."""
    detour_base_s: float = 600.0
    detour_factor: float = 0.4
    detour_cap_s: float = 900.0
    """latest drop-off = submit + max_wait + direct + min(detour_factor * direct + detour_base, detour_cap)."""
    dwell_base_s: float = 50.0
    dwell_per_passenger_s: float = 10.0
    """Dwell at a stop: the base once per stop visit plus the per-passenger time for each boarding or
    alighting. Consecutive stops at one node share the base; so does a stop at the node where the
    vehicle already stands after serving a stop there."""
    capacity: int = 6
    step_s: float = 30.0
    """Δt: the controller's decision period."""
    theta: float = 0.5
    alpha: float = 1.4
    """Cost weights of paper Eq. 1: theta operator vs user cost, alpha wait-time multiplier."""

    def latest_pickup(self, t_submit: np.ndarray) -> np.ndarray:
        return t_submit + self.max_wait_s

    def latest_dropoff(self, t_submit: np.ndarray, direct_s: np.ndarray) -> np.ndarray:
        allowance = np.minimum(self.detour_factor * direct_s + self.detour_base_s, self.detour_cap_s)
        return t_submit + self.max_wait_s + direct_s + allowance

    def as_dict(self) -> dict:
        return asdict(self)
