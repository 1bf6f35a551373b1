"""Gridlock relief for never-teleporting taxis, with the real libsumo on the generated grid: a taxi
waiting at the front of its link for room on a full next link gets room from a background car, or
takes another way when the link is full of taxis."""

from __future__ import annotations

import libsumo
import numpy as np
import pytest

from ridepool_sumo.sim.gridlock import relieve_gridlock
from ridepool_sumo.sumo_binaries import sumo_binary
from test_background import BACKGROUND_VTYPES

SPACE_M = 7.5


def straight_pair(grid) -> tuple[str, str, str]:
    """Three consecutive links of the grid going straight: e1 -> e2 -> e3."""
    net = grid.network
    ids = grid.sumo_edge_ids
    for a in range(net.n_edges):
        for b in np.flatnonzero(net.edge_from == net.edge_to[a]):
            for c in np.flatnonzero(net.edge_from == net.edge_to[b]):
                straight = lambda p, q: np.isclose(net.x_m[net.edge_from[p]] - net.x_m[net.edge_to[p]], net.x_m[net.edge_from[q]] - net.x_m[net.edge_to[q]])  # noqa: E731
                if straight(a, b) and straight(b, c) and net.edge_to[c] != net.edge_from[a] and net.edge_to[b] != net.edge_from[a]:
                    return ids[a], ids[int(b)], ids[int(c)]
    raise AssertionError("the grid has no three straight links")


@pytest.fixture()
def jam(grid):
    """``jam(prefix, n)``: link e2 fills with a queue of n cars named ``prefix<k>`` behind a car
    standing at its end; a taxi ``v0`` drives e1 -> e2 and waits at the end of e1 (1 min)."""
    e1, e2, e3 = straight_pair(grid)

    def start(queue_prefix: str, n_queue: int):
        libsumo.start([sumo_binary("sumo"), "-n", str(grid.net_file), "-a", f"{grid.vtype_file},{BACKGROUND_VTYPES}",
                       "--time-to-teleport", "-1", "--no-step-log", "true", "--no-warnings", "true"])  # fmt: skip
        libsumo.route.add("through", [e2, e3])
        libsumo.route.add("taxi", [e1, e2, e3])
        libsumo.vehicle.add("blocker", "through", typeID="background")
        libsumo.vehicle.setStop("blocker", e2, pos=libsumo.lane.getLength(f"{e2}_0") - 1.0, duration=100000)
        for k in range(n_queue):
            libsumo.vehicle.add(f"{queue_prefix}{k}", "through", typeID="background", depart=str(2 + 3 * k))
        libsumo.simulationStep(200)
        libsumo.vehicle.add("v0", "taxi", typeID="background", depart="200")
        libsumo.simulationStep(260)
        return e1, e2

    yield start
    libsumo.close()


def test_a_taxi_in_a_gridlock_gets_room_from_the_background_car_nearest_the_entry(jam):
    e1, e2 = jam("bg", 40)
    queue = libsumo.edge.getLastStepVehicleIDs(e2)
    assert len(queue) >= 18 and libsumo.vehicle.getRoadID("v0") == e1 and libsumo.vehicle.getSpeed("v0") < 0.1
    nearest = min((x for x in queue if x.startswith("bg")), key=libsumo.vehicle.getLanePosition)
    assert relieve_gridlock(libsumo, "v0", SPACE_M) == "removed"
    assert nearest not in libsumo.vehicle.getIDList() and len(libsumo.edge.getLastStepVehicleIDs(e2)) == len(queue) - 1
    libsumo.simulationStep(300)
    assert libsumo.vehicle.getRoadID("v0") == e2, "the taxi moved onto the link it waited for"


def test_a_taxi_before_a_link_full_of_taxis_takes_another_way(jam):
    e1, e2 = jam("v1", 40)  # the queue: taxis v10, v11, ...
    queue = libsumo.edge.getLastStepVehicleIDs(e2)
    assert len(queue) >= 18
    assert relieve_gridlock(libsumo, "v0", SPACE_M) == "rerouted"
    route = libsumo.vehicle.getRoute("v0")
    assert route[0] == e1 and e2 not in route[1:2]
    assert libsumo.edge.getLastStepVehicleIDs(e2) == queue, "no taxi leaves"
    seen = set()
    for t in range(261, 400):
        libsumo.simulationStep(t)
        if "v0" not in libsumo.vehicle.getIDList():
            break
        seen.add(libsumo.vehicle.getRoadID("v0"))
    assert e2 not in seen and seen - {e1}, "it drove on, around the full link"


def test_nothing_happens_while_the_next_link_has_room(jam):
    e1, e2 = jam("bg", 3)
    n, route = len(libsumo.edge.getLastStepVehicleIDs(e2)), libsumo.vehicle.getRoute("v0")
    assert relieve_gridlock(libsumo, "v0", SPACE_M) is None
    assert len(libsumo.edge.getLastStepVehicleIDs(e2)) == n and libsumo.vehicle.getRoute("v0") == route
