"""Shared fixtures: the real Manhattan inputs, loaded once per test session."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from ridepool_sumo.inputs import ManhattanInputs, load_inputs  # noqa: E402


@pytest.fixture(scope="session")
def manhattan() -> ManhattanInputs:
    return load_inputs()


@pytest.fixture(scope="session")
def network(manhattan):
    return manhattan.network


@pytest.fixture(scope="session")
def zones(manhattan):
    return manhattan.zones
