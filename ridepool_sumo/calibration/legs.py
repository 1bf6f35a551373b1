"""The stop-to-stop leg model: what a taxi's leg costs in SUMO beyond the planned link times.

Probes depart from standstill at the stop of a random node and end at the stop of another,
routed along the planner's path (stop link of the first node, shortest path from its head, stop
link of the second); the planned time is the :class:`~ridepool_sumo.core.stops.StopModel` leg
without overhead. Fitting ``realised = a + b * planned`` (least squares, overall and by leg
length) says whether the leftover is a constant per leg (pulling out of one stop, braking into the
next: ``b`` close to 1) or scales with the leg; the planner's ``leg_overhead_s`` is the mean of
``realised - planned``.
"""

from __future__ import annotations

import concurrent.futures
from dataclasses import dataclass

import numpy as np

from ridepool_sumo.calibration.probes import ProbeRun, run_probes
from ridepool_sumo.calibration.routes import edge_of_pair, path_edges
from ridepool_sumo.core.stops import StopModel
from ridepool_sumo.network import TravelTimes
from ridepool_sumo.scenario import SumoScenario

LENGTH_BINS_M = (0.0, 500.0, 1000.0, 2000.0, 4000.0, np.inf)
LEG_SPREAD_S = 1800.0
NEAR_M = 800.0


@dataclass
class LegModel:
    overhead_s: float  # mean realised - planned: the planner's per-leg term
    a_s: float  # free fit realised = a + b * planned
    b: float
    residual_p50_p90_s: tuple[float, float]  # |realised - planned - overhead|
    by_length: list[dict]
    legs: int

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def leg_routes(
    scenario: SumoScenario,
    travel_times: TravelTimes,
    model: StopModel,
    n: int,
    rng: np.random.Generator,
    turns: set[tuple[int, int]],
):
    """``n`` random stop-to-stop legs: (routes, start nodes, end nodes), through SUMO connections.

    Half end at a random node, half at a node within ``NEAR_M`` of the start: pooled routes are
    mostly short hops between nearby stops, where the per-leg term weighs most."""
    pair_edge = edge_of_pair(travel_times)
    net = travel_times.network
    routes, starts, ends = [], [], []
    n_nodes = travel_times.n_nodes
    while len(routes) < n:
        a = int(rng.integers(0, n_nodes))
        if len(routes) % 2:
            near = np.flatnonzero(np.hypot(net.x_m - net.x_m[a], net.y_m - net.y_m[a]) < NEAR_M)
            b = int(rng.choice(near))
        else:
            b = int(rng.integers(0, n_nodes))
        if a == b:
            continue
        head = int(model.leave_node[a])
        middle = path_edges(travel_times, head, b, pair_edge) if head != b else []
        route = [int(model.stop_edge[a]), *middle, int(model.stop_edge[b])]
        if all(pair in turns for pair in zip(route[:-1], route[1:])):
            routes.append(np.asarray(route, dtype=np.int64))
            starts.append(a)
            ends.append(b)
    return routes, np.asarray(starts), np.asarray(ends)


def fit_leg_model(
    scenario: SumoScenario,
    travel_times: TravelTimes,
    speeds: np.ndarray,
    pool: concurrent.futures.Executor,
    n: int = 1000,
    batches: int = 2,
    seed: int = 0,
) -> LegModel:
    """Drive ``n`` stop-to-stop legs at ``speeds`` and fit the leg model against ``travel_times``."""
    rng = np.random.default_rng([seed, 7])
    # the stop links as the calibration key has them (stop_links), each node on its own
    model = StopModel.on_stop_links(scenario.network, travel_times.edge_times_s, next_door=False)
    routes, starts, ends = leg_routes(scenario, travel_times, model, n, rng, scenario.turns())
    planned = model.leg_times(travel_times, 0.0, starts, True, ends)
    realised = np.full(n, np.nan)
    jobs = []
    for b in range(batches):
        part = np.arange(b, n, batches)
        depart = np.sort(rng.uniform(0.0, LEG_SPREAD_S, len(part)))
        pos = model.stop_pos_m[starts[part]]  # start and end stops share the offset rule
        end_pos = model.stop_pos_m[ends[part]]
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
                    np.c_[pos, end_pos],
                    seed=seed,
                    stop_lanes=scenario.stop_lanes,
                ),
            )
        )
    for (part, _), res in zip(jobs, pool.map(run_probes, [j for _, j in jobs])):
        realised[part] = res.leg_time_s
    ok = np.isfinite(realised)
    planned, realised = planned[ok], realised[ok]
    length = np.array([scenario.network.length_m[r].sum() for r in np.asarray(routes, dtype=object)[ok]])
    b, a = np.polyfit(planned, realised, 1)
    overhead = float(np.mean(realised - planned))
    resid = np.abs(realised - planned - overhead)
    bins = []
    for lo, hi in zip(LENGTH_BINS_M[:-1], LENGTH_BINS_M[1:]):
        m = (length >= lo) & (length < hi)
        if m.sum() >= 5:
            bb, aa = np.polyfit(planned[m], realised[m], 1)
            bins.append(
                {
                    "length_m": [lo, None if np.isinf(hi) else hi],
                    "legs": int(m.sum()),
                    "a_s": float(aa),
                    "b": float(bb),
                    "mean_extra_s": float(np.mean(realised[m] - planned[m])),
                }
            )
    return LegModel(
        overhead, float(a), float(b), (float(np.median(resid)), float(np.quantile(resid, 0.9))), bins, int(ok.sum())
    )
