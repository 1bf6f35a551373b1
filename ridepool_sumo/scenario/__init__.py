"""SUMO scenarios: the scenario file (:mod:`.spec`), closures (:mod:`.closures`), the build (:mod:`.build`).

``python -m ridepool_sumo.scenario build|calibrate NAME`` (:mod:`.__main__`)."""

from ridepool_sumo.paths import PROJECT_ROOT
from ridepool_sumo.scenario.build import (
    SCENARIOS_DIR,
    SumoScenario,
    build_scenario,
    scenario_from_net,
    with_traffic_factors,
)

__all__ = [
    "PROJECT_ROOT",
    "SCENARIOS_DIR",
    "SumoScenario",
    "build_scenario",
    "scenario_from_net",
    "with_traffic_factors",
]
