"""Free-flow link times as SUMO drives them: the link times of a city that brings none.

A real net's speed limits are not its travel times: a car also crosses junctions (internal
lanes), waits at signals and slows into turns. Planning with length / speed limit would promise
rides SUMO cannot deliver, and no calibration of speeds can close that gap (the speed cap is hit
on most links). So a city without a link-time table gets one measured in SUMO: lone probes drive
shortest paths between random nodes and short routes covering every other link, at the speed
limits, through an empty net; a link's time is the mean of its traversals (exit from the link
before it to exit from it: the junction it enters by and any red light included). A link no
probe drove (or always crossed within one SUMO step) keeps length / speed limit. Both simulators then agree on free flow.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ridepool_sumo.calibration.probes import worker_count
from ridepool_sumo.calibration.routes import covering_routes, random_od_routes
from ridepool_sumo.calibration.speeds import measure
from ridepool_sumo.network import TravelTimes
from ridepool_sumo.processes import worker_pool
from ridepool_sumo.scenario import SumoScenario

FREE_FLOW_ROUTES = 1500


def measured_free_flow(scenario: SumoScenario, workers: int | None = None, seed: int = 0) -> pd.DataFrame:
    """Per link: ``edge`` (SUMO id), ``seconds`` (mean traversal at the speed limits, or length /
    limit where no probe drove it) and ``traversals``: a link-time table every hour uses."""
    net, limits = scenario.network, scenario.speed_limits_mps
    travel = TravelTimes(net, use_cache=False)
    rng = np.random.default_rng([seed, 11])
    turns = scenario.turns()
    od = random_od_routes(travel, FREE_FLOW_ROUTES, rng, turns)
    routes = od + covering_routes(travel, od, rng, turns)
    n_workers = worker_count(workers)
    with worker_pool(n_workers) as pool:
        res = measure(scenario, limits, routes, pool, n_workers, seed)
    driven = res.edge_sum_s > 0  # a few-metre link can pass within one step every time: no measurement
    seconds = np.where(driven, res.edge_sum_s / np.maximum(res.edge_count, 1), net.length_m / limits)
    return pd.DataFrame(
        {
            "edge": scenario.sumo_edge_ids,
            "seconds": np.maximum(np.round(seconds, 2), 0.01),
            "traversals": res.edge_count,
        }
    )
