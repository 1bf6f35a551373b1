"""Reading one taxi's state in SUMO: whether it stands at a stop, whether a stop it stands at is
stale, and a one-line account of it for error messages."""

from __future__ import annotations

import numpy as np

from ridepool_sumo.traffic.gridlock import StallWatch, next_link

STOPPED = 1
"""``vehicle.getStopState`` bit 0: the vehicle stands at a stop (TraCI's vehicle value retrieval)."""
RESERVATION_PICKED_UP = 8
TAXI_TO_PICKUP = 1
"""``device.taxi.state`` bit of a taxi SUMO counts as on its way to a pickup (0 empty, 2 occupied)."""
"""``person.getTaxiReservations`` state of a picked-up reservation (1 new, 2 retrieved, 4 assigned, 8 picked up)."""


def at_stop(traci, vid: str) -> bool:
    return bool(traci.vehicle.getStopState(vid) & STOPPED)


def counts_a_pickup(traci, vid: str) -> bool:
    """Whether SUMO's taxi device counts taxi ``vid`` as on its way to a pickup. It clears that
    only when a passenger boards and no pickup stop is left, so a taxi whose passenger boarded
    early, at another of its stops, and which was then sent without that passenger's pickup
    stop, counts as such until its next pickup: the device does not park it when it empties."""
    return bool(int(traci.vehicle.getParameter(vid, "device.taxi.state")) & TAXI_TO_PICKUP)


def stop_persons(act_type: str) -> list[str]:
    """The persons a SUMO stop picks up or drops off (``"pickup p1,dropOff p2"`` -> ``["p1", "p2"]``)."""
    return [a.split()[1] for a in act_type.split(",") if a.startswith(("pickup ", "dropOff "))]


def is_stale(act_type: str, planned_persons: set[str]) -> bool:
    """A passenger stop none of whose persons is still in the taxi's plan.

    SUMO keeps a stop it has reached even when a re-dispatch no longer mentions its persons
    (a passenger who boarded early elsewhere, or was already delivered: a re-dispatch that
    mentions no current customer extends the route behind the reached stop, which, triggered,
    waits for good). Such a stop of a taxi with a plan is ended as soon as its time is up, at
    the dispatch itself or at the next step. An idle taxi's last drop-off stop lingers as its
    idling stop and is left alone: taxi stops are parking stops (off the lane), and a resumed
    idle taxi would reach its route's end and leave the network.
    """
    persons = stop_persons(act_type)
    return bool(persons) and not planned_persons.intersection(persons)  # no persons: idling or relocation stop


def describe_taxi(traci, v: int, n_planned: int, requests: list[int], stalls: StallWatch) -> str:
    """Where taxi v is and what holds it (for an error that names it)."""
    vid = f"v{v}"
    if vid not in traci.vehicle.getIDList():
        return f"taxi {vid} is not in SUMO ({n_planned} stops planned)"
    nxt = traci.vehicle.getStops(vid, 1)
    stop = (
        f"at its stop ({nxt[0].actType or 'idling'}, {max(nxt[0].duration, 0.0):.0f} s left)"
        if at_stop(traci, vid) and nxt
        else "driving"
    )
    leader = traci.vehicle.getLeader(vid, 50.0)
    ahead = f", behind {leader[0]} at {leader[1]:.0f} m" if leader else ""
    link = next_link(traci, vid)
    if link is not None:
        queue = traci.edge.getLastStepVehicleIDs(link)
        ahead += f", next link {link} holds {len(queue)} vehicles ({sum(q.startswith('v') for q in queue)} taxis)"
    t = traci.simulation.getTime()
    headway = f"{traci.vehicle.getDistance(vid) - stalls.mark_m[v]:.0f} m in the last {t - stalls.mark_t[v]:.0f} s"
    customers = list(traci.vehicle.getParameter(vid, "device.taxi.currentCustomers").split())
    return (
        f"taxi {vid} on {traci.vehicle.getRoadID(vid)} at {traci.vehicle.getLanePosition(vid):.0f} m, "
        f"{traci.vehicle.getSpeed(vid):.1f} m/s, {stop}, standing {traci.vehicle.getWaitingTime(vid):.0f} s, "
        f"{headway}{ahead}; planned for requests {requests}, SUMO customers {customers}"
    )


def planned_persons(request_ids: np.ndarray, stop_req: np.ndarray) -> set[str]:
    """The SUMO person ids of the requests in a taxi's plan (``stop_req``: its plan's request rows)."""
    return {f"p{request_ids[r]}" for r in stop_req.tolist() if r >= 0}
