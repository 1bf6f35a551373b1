"""Gridlock relief for taxis, which never teleport.

SUMO ends a gridlock by teleporting the front vehicle of a lane that has stood ``timeToTeleport``
(300 s): it jumps ahead along its route and the lanes behind it move again. Taxis must not jump (a
jump skips their stops), so a jam whose front vehicles are all taxis would last for good: in
saturated traffic the background cars at the front of a jammed cycle of links teleport one by one
until taxis head every link, and from then on nothing moves (at 20,500 background trips an hour
42 taxis were still stuck 4 h after the window). The rule, applied from the taxi's side: a taxi
that has stood ``GRIDLOCK_S`` at the front of its lane, with no room at the entry of its next
route link, gets out of it:

- if a background car is on that link, the one nearest the entry leaves the network (as SUMO's
  teleport would have taken it out of the jam), and the taxi keeps its route;
- else (a link full of taxis) the taxi takes another way: it is rerouted, with that link closed
  to it alone for ``GRIDLOCK_S`` (a driver turning off a blocked street), which breaks the cycle.
"""

from __future__ import annotations

from ridepool_sumo.traffic.trips import BACKGROUND_PREFIX

GRIDLOCK_S = 300.0
"""A taxi standing this long at the front of its lane is in a gridlock (SUMO's teleport time)."""
BLOCKED_LINK_S = 1.0e6
"""The travel time a rerouted taxi's router gives the link it is stuck before."""


def next_link(traci, vid: str) -> str | None:
    """The link after the one vehicle ``vid`` is on, along its route (None on the route's last)."""
    route, index = traci.vehicle.getRoute(vid), traci.vehicle.getRouteIndex(vid)
    return route[index + 1] if 0 <= index < len(route) - 1 else None


def relieve_gridlock(traci, vid: str, space_m: float) -> str | None:
    """Get taxi ``vid`` out of a gridlock if the entry of its next route link has less than
    ``space_m`` free: ``"removed"`` (a background car left), ``"rerouted"`` (another way), or None
    (room there, or no other way)."""
    blocked = next_link(traci, vid)
    if blocked is None:
        return None  # its stop is on this link: nothing ahead to wait for
    ahead = traci.edge.getLastStepVehicleIDs(blocked)
    tails = {x: traci.vehicle.getLanePosition(x) - traci.vehicle.getLength(x) for x in ahead}
    if not tails or min(tails.values()) >= space_m:
        return None  # room at the entry: it waits for right of way, which comes
    background = [x for x in ahead if x.startswith(BACKGROUND_PREFIX)]
    if background:
        traci.vehicle.remove(min(background, key=tails.__getitem__))
        return "removed"
    now = traci.simulation.getTime()
    traci.vehicle.setAdaptedTraveltime(vid, blocked, BLOCKED_LINK_S, now, now + GRIDLOCK_S)
    traci.vehicle.rerouteTraveltime(vid, False)  # False: keep the routing weights the planner set
    return "rerouted" if next_link(traci, vid) not in (None, blocked) else None
