"""RidePy's side of ``tools/bench/ridepy_peak.py``; run by the Python that has RidePy installed.

Reads the exported network, fleet and requests (.npz), simulates them with RidePy's C++ core
(graph space, brute-force insertion minimising total travel time, capacity as given) and prints
one JSON line: CPU seconds of the simulation and the requests it served.

    <python with ridepy> tools/bench/ridepy_side.py case.npz
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np
from ridepy.data_structures_cython import TransportationRequest
from ridepy.fleet_state import SlowSimpleFleetState
from ridepy.util.dispatchers_cython import BruteForceTotalTravelTimeMinimizingDispatcher
from ridepy.util.spaces_cython import Graph
from ridepy.vehicle_state_cython import VehicleState


def main(path: str) -> None:
    case = np.load(path)
    n_nodes = int(case["n_nodes"])
    edges = list(zip(case["edge_from"].tolist(), case["edge_to"].tolist()))
    space = Graph(vertices=list(range(n_nodes)), edges=edges, weights=case["edge_time_s"].tolist())
    fleet = SlowSimpleFleetState(
        initial_locations={v: int(n) for v, n in enumerate(case["initial_nodes"])},
        vehicle_state_class=VehicleState,
        space=space,
        dispatcher=BruteForceTotalTravelTimeMinimizingDispatcher(space.loc_type),
        seat_capacities=int(case["capacity"]),
    )
    requests = [
        TransportationRequest(
            request_id=int(i),
            creation_timestamp=float(t),
            origin=int(o),
            destination=int(d),
            pickup_timewindow_min=float(t),
            pickup_timewindow_max=float(lp),
            delivery_timewindow_min=float(t),
            delivery_timewindow_max=float(ld),
        )
        for i, t, o, d, lp, ld in zip(
            case["request_id"],
            case["t_submit"],
            case["origin"],
            case["dest"],
            case["latest_pickup"],
            case["latest_dropoff"],
        )
    ]
    cpu0 = time.process_time()
    accepted = sum(ev["event_type"] == "RequestAcceptanceEvent" for ev in fleet.simulate(requests))
    print(json.dumps({"cpu_s": time.process_time() - cpu0, "requests": len(requests), "accepted": accepted}))


if __name__ == "__main__":
    main(sys.argv[1])
