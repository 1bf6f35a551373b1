"""The background volume of every clock hour, derived from the scenario: no SUMO run finds it.

Links drive at the clock hour's calibrated speeds (a lone car realises the data's link times of the
hour), so the data's mean congestion is in the speeds, and the background traffic adds what a
lone car does not meet: queues behind other cars at junctions and stops, spill-back, the response
to closures and to more traffic. Its volume follows the data's congestion: proportional to how much
slower the hour's links are than at free flow (at least ``MIN_SLOWDOWN``), ``[background]
peak_trips_per_km`` trips an hour per km of link at the slowest hour. That number is chosen by
measurement (docs/calibration.md): SUMO with the fleet must still realise the data's times, route
by route and link by link, with room for a what-if of more traffic.
"""

from __future__ import annotations

import numpy as np

from ridepool_sumo.scenario import SumoScenario

MIN_SLOWDOWN = 0.05
"""An hour as fast as free flow still has this much slowdown's worth of traffic."""


def background_volumes(scenario: SumoScenario) -> np.ndarray:
    """The 24 base volumes (trips per hour, before the what-if factors) of a background scenario.

    Closures do not change them (the slowdowns are of the open network): a closure is a what-if on
    the same traffic."""
    from ridepool_sumo.traffic.world import free_flow_hour

    net = scenario.network
    hour = free_flow_hour(scenario)
    free_s = (net.time_s if hour is None else net.hourly_time_s(hour)).sum()
    slowdown = np.maximum([net.hourly_time_s(h).sum() / free_s - 1.0 for h in range(24)], MIN_SLOWDOWN)
    peak = scenario.background.peak_trips_per_km * net.length_m.sum() / 1000.0
    return peak * slowdown / slowdown.max()
