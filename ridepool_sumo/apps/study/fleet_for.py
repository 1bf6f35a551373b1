"""The fleet a policy needs for a service rate: bisection over fleet size.

Service rate grows with the fleet, so the smallest fleet (on a grid of ``step`` vehicles) whose
mean service over the dates reaches the target is found by bisection; each probe is one run per
date, kept as an ordinary run folder (and reused by the next search).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from ridepool_sumo.apps.study.grid import make_config, run_name
from ridepool_sumo.apps.study.runner import run_configs
from ridepool_sumo.run_config import RunConfig


@dataclass
class FleetAnswer:
    target: float
    service: dict[int, float] = field(default_factory=dict)  # probed fleet -> mean service rate

    @property
    def fleet(self) -> int | None:
        """Smallest probed fleet reaching the target (None: not even the largest)."""
        ok = [f for f, s in self.service.items() if s >= self.target]
        return min(ok) if ok else None

    @property
    def below(self) -> int | None:
        """Largest probed fleet under :attr:`fleet` that misses the target."""
        cap = self.fleet if self.fleet is not None else float("inf")
        short = [f for f, s in self.service.items() if s < self.target and f < cap]
        return max(short) if short else None

    def line(self) -> str:
        if self.fleet is None:
            return f"no probed fleet reaches {self.target:.2%} (largest {max(self.service)}: {self.service[max(self.service)]:.2%})"
        bracket = f" (at {self.below}: {self.service[self.below]:.2%})" if self.below is not None else ""
        return f"{self.fleet} vehicles reach {self.target:.2%}: {self.service[self.fleet]:.2%}{bracket}"


def bisect_fleet(service_at: Callable[[int], float], target: float, low: int, high: int, step: int) -> FleetAnswer:
    """Probe ``high``, ``low``, then midpoints on the ``step`` grid until the bracket is one step."""
    if not 0 < low < high or step <= 0:
        raise ValueError(f"need 0 < low < high and step > 0, got low={low}, high={high}, step={step}")
    answer = FleetAnswer(target)
    for fleet in (high, low):
        answer.service[fleet] = service_at(fleet)
    if answer.service[high] < target or answer.service[low] >= target:
        return answer
    lo, hi = low, high
    while hi - lo > step:
        mid = lo + max(1, (hi - lo) // (2 * step)) * step
        answer.service[mid] = service_at(mid)
        lo, hi = (lo, mid) if answer.service[mid] >= target else (mid, hi)
    return answer


def fleet_configs(settings: dict, variant: str, dates: list[str], fleet: int) -> dict[str, RunConfig]:
    configs = {}
    for date in dates:
        config = make_config({**settings, "date": date, "fleet": fleet, "policy": variant}, "fleet-for")
        configs[run_name(config)] = config
    return configs


def mean_service(runs_dir: Path, names: list[str]) -> float:
    rates = [json.loads((Path(runs_dir) / n / "summary.json").read_text())["service_rate"] for n in names]
    return sum(rates) / len(rates)


def find_fleet(
    settings: dict,
    variant: str,
    dates: list[str],
    target: float,
    low: int,
    high: int,
    step: int,
    runs_dir: Path,
    executor,
    progress: bool = True,
) -> FleetAnswer:
    """Bisect with real runs (through ``executor``, into ``runs_dir``)."""

    def service_at(fleet: int) -> float:
        configs = fleet_configs(settings, variant, dates, fleet)
        done = run_configs(configs, runs_dir, executor, desc=f"fleet-for {variant} @ {fleet}", progress=progress)
        if done.failed:
            raise RuntimeError(f"fleet-for: run {next(iter(done.failed))} failed: {next(iter(done.failed.values()))}")
        return mean_service(runs_dir, list(configs))

    return bisect_fleet(service_at, target, low, high, step)
