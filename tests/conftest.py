"""Shared fixtures: the real Manhattan inputs, loaded once per test session."""

import inspect
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))


from ridepool_sumo.inputs import Inputs, load_inputs  # noqa: E402
from ridepool_sumo.scenario import PROJECT_ROOT, SumoScenario, scenario_from_net  # noqa: E402
from ridepool_sumo.sumo_io.command import grid_net  # noqa: E402

VTYPES = PROJECT_ROOT / "sumo_scenarios" / "manhattan" / "vtypes.add.xml"


@pytest.fixture(scope="session")
def manhattan() -> Inputs:
    return load_inputs()


@pytest.fixture(scope="session")
def network(manhattan):
    return manhattan.network


@pytest.fixture(scope="session")
def zones(manhattan):
    return manhattan.zones


def with_seats(scenario: SumoScenario, seats: int, folder: Path) -> SumoScenario:
    """The scenario with its taxi vType seating ``seats`` (SUMO's seats must be the service capacity)."""
    import dataclasses

    text = scenario.vtype_file.read_text().replace('personCapacity="6"', f'personCapacity="{seats}"')
    path = folder / f"vtypes-{seats}.add.xml"
    path.write_text(text)
    return dataclasses.replace(scenario, vtype_file=path)


@pytest.fixture(scope="session")
def grid(tmp_path_factory) -> SumoScenario:
    """A 6x6 SUMO grid (150 m links, 50 km/h) made by netgenerate, as a scenario."""
    from ridepool_sumo.calibration.store import ensure_calibration

    net = grid_net(tmp_path_factory.mktemp("grid") / "grid.net.xml")
    scenario = scenario_from_net(net, VTYPES)
    ensure_calibration(scenario)  # a run never calibrates (calibration.store.require_calibration)
    return scenario


SUMO_MODULES = {"test_sumo_backend", "test_background", "test_gridlock", "test_calibration", "test_replay"}
SUMO_FIXTURES = {"grid", "pooled_run"}
SUMO_CALLS = ('backend="sumo"', '"--backend", "sumo"', "libsumo", "sumo_binary(", "build_scenario(")


def runs_sumo(item) -> bool:
    if item.module.__name__ in SUMO_MODULES or SUMO_FIXTURES & set(item.fixturenames):
        return True
    try:
        source = inspect.getsource(item.function)
    except (OSError, TypeError):
        return False
    return any(call in source for call in SUMO_CALLS)


def pytest_collection_modifyitems(items):
    """``sumo``: the test runs SUMO (``-m "not sumo and not slow"`` is the fast suite)."""
    for item in items:
        if runs_sumo(item):
            item.add_marker(pytest.mark.sumo)
