"""Per-edge SUMO speeds that make a lone taxi realise the data's link times.

A probe's traversal of an edge in SUMO takes ``length / speed`` plus what the edge costs beyond
that (speeding up to a faster link, slowing into a slower one, junction approach); that loss
depends little on the speed, so each round sets ``speed = length / (target - loss)`` with the loss
measured in the round before, starting from ``speed = length / target``. An edge whose target
cannot be met below the speed cap (``SPEED_CAP_FACTOR`` x its target speed, at most
``MAX_SPEED_MPS``) keeps the cap and is counted as unreachable; an edge no probe drove keeps the
median correction of the driven ones and is counted as unobserved.

Every round drives the same probes: shortest paths between random nodes (the first
``n_validation`` of them are the validation routes whose realised/target ratio is reported) and
short routes that cover every other edge. Each round's probes run in parallel batches. The speeds
of the round whose validation-route median is nearest 1 are kept: where red lights make single
traversals noisy (a city's signalised net), a later round can be worse than an earlier one.
"""

from __future__ import annotations

import concurrent.futures
import logging
from dataclasses import dataclass, field

import numpy as np

from ridepool_sumo.calibration.probes import ProbeResult, ProbeRun, run_probes
from ridepool_sumo.scenario import SumoScenario

log = logging.getLogger(__name__)
SPEED_CAP_FACTOR = 2.0
MAX_SPEED_MPS = 35.0
PROBE_SPREAD_S = 1800.0
"""Departures of one batch are spread over this long, so probes rarely meet (an empty network)."""
REACHED_TOLERANCE = 0.03


@dataclass
class RoundStats:
    """Realised / target over driven edges and over validation routes (p10, median, p90)."""

    edges: tuple[float, float, float]
    routes: tuple[float, float, float]
    edges_driven: int

    @classmethod
    def of(cls, ratio_edges: np.ndarray, ratio_routes: np.ndarray) -> RoundStats:
        q = lambda x: tuple(float(v) for v in np.nanpercentile(x, [10, 50, 90]))  # noqa: E731
        return cls(q(ratio_edges), q(ratio_routes), int(np.isfinite(ratio_edges).sum()))

    def as_dict(self) -> dict:
        return {"edges_p10_p50_p90": self.edges, "routes_p10_p50_p90": self.routes, "edges_driven": self.edges_driven}


@dataclass
class SpeedFit:
    """The calibrated speeds for one set of target link times, with its before/after statistics."""

    speeds_mps: np.ndarray
    rounds: list[RoundStats] = field(default_factory=list)
    unreachable: int = 0
    unobserved: int = 0
    kept: int = 0  # the round whose speeds are kept: the one whose route median is nearest 1

    def summary(self) -> dict:
        return {
            "before": self.rounds[0].as_dict(),
            "after": self.rounds[self.kept].as_dict(),
            "rounds": len(self.rounds) - 1,
            "kept_round": self.kept,
            "unreachable_edges": self.unreachable,
            "unobserved_edges": self.unobserved,
        }


def measure(
    scenario: SumoScenario,
    speeds: np.ndarray,
    routes: list[np.ndarray],
    pool: concurrent.futures.Executor,
    batches: int,
    seed: int,
) -> ProbeResult:
    """Drive ``routes`` at ``speeds`` in ``batches`` parallel SUMO runs; results merged per edge."""
    rng = np.random.default_rng(seed)
    jobs = []
    for b in range(batches):
        part = list(range(b, len(routes), batches))
        depart = np.sort(rng.uniform(0.0, PROBE_SPREAD_S, len(part)))
        jobs.append(
            (
                part,
                ProbeRun(
                    str(scenario.net_file),
                    str(scenario.vtype_file),
                    scenario.sumo_edge_ids,
                    speeds,
                    [routes[k] for k in part],
                    depart,
                    seed=seed,
                ),
            )
        )
    results = list(pool.map(run_probes, [job for _, job in jobs]))
    n_edges = len(speeds)
    edge_sum, edge_count, route_time = (
        np.zeros(n_edges),
        np.zeros(n_edges, dtype=np.int64),
        np.full(len(routes), np.nan),
    )
    for (part, _), res in zip(jobs, results):
        edge_sum += res.edge_sum_s
        edge_count += res.edge_count
        route_time[part] = res.route_time_s
    return ProbeResult(edge_sum, edge_count, route_time, np.full(len(routes), np.nan))


def calibrate_speeds(
    scenario: SumoScenario,
    target_s: np.ndarray,
    routes: list[np.ndarray],
    n_validation: int,
    pool: concurrent.futures.Executor,
    rounds: int = 3,
    batches: int = 2,
    seed: int = 0,
    start_speeds: np.ndarray | None = None,
    speed_limits: np.ndarray | None = None,
) -> SpeedFit:
    """Adjust per-edge speeds over ``rounds`` rounds so that SUMO realises ``target_s``; with the
    net's ``speed_limits`` (a city), never capped below them."""
    length = scenario.network.length_m
    target_s = np.asarray(target_s, dtype=np.float64)
    cap = np.minimum(SPEED_CAP_FACTOR * length / target_s, MAX_SPEED_MPS)
    if speed_limits is not None:  # targets measured at the limits (a city's free flow) are met at them
        cap = np.maximum(cap, speed_limits)
    speeds = np.minimum(length / target_s if start_speeds is None else start_speeds, cap)
    route_target = np.array([target_s[r[1:-1]].sum() for r in routes[:n_validation]])
    fit = SpeedFit(speeds)
    for k in range(rounds + 1):
        res = measure(scenario, speeds, routes, pool, batches, seed + k)
        driven = res.edge_count > 0
        realised = np.where(driven, res.edge_sum_s / np.maximum(res.edge_count, 1), np.nan)
        fit.rounds.append(RoundStats.of(realised / target_s, res.route_time_s[:n_validation] / route_target))
        log.info(
            "round %d: edges p10/p50/p90 %s, routes %s", k, _fmt(fit.rounds[-1].edges), _fmt(fit.rounds[-1].routes)
        )
        at_cap = speeds >= cap - 1e-9
        if k == 0 or abs(fit.rounds[-1].routes[1] - 1.0) <= abs(fit.rounds[fit.kept].routes[1] - 1.0):
            fit.kept, fit.speeds_mps = k, speeds
            fit.unreachable = int((driven & at_cap & (realised > (1 + REACHED_TOLERANCE) * target_s)).sum())
            fit.unobserved = int((~driven).sum())
        if k == rounds:
            break
        loss = realised - length / speeds
        wanted = target_s - loss
        new = np.where(wanted > length / cap, length / np.maximum(wanted, 1e-9), cap)
        correction = np.median(new[driven] / speeds[driven]) if driven.any() else 1.0
        speeds = np.where(driven, new, np.minimum(speeds * correction, cap))
    return fit


def _fmt(q: tuple[float, float, float]) -> str:
    return "/".join(f"{v:.3f}" for v in q)
