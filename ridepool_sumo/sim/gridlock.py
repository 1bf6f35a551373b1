"""Gridlock relief for taxis, which never teleport.

SUMO ends a gridlock by teleporting the front vehicle of a lane that has stood ``timeToTeleport``
(300 s): it jumps ahead along its route and the lanes behind it move again. Taxis must not jump (a
jump skips their stops), so a jam whose front vehicles are all taxis would last for good: in
saturated traffic the background cars at the front of a jammed cycle of links teleport one by one
until taxis head every link, and from then on nothing moves (at 20,500 background trips an hour
42 taxis were still stuck 4 h after the window). The same rule, applied from the taxi's side: a
taxi that has stood ``GRIDLOCK_S`` at the front of its lane, with no room at the entry of its next
route link, gets room there: the background car nearest that entry leaves the network (as SUMO's
teleport would have taken it out of the jam). A link full of taxis only is left alone.
"""

from __future__ import annotations

from ridepool_sumo.traffic.trips import BACKGROUND_PREFIX

GRIDLOCK_S = 300.0
"""A taxi standing this long at the front of its lane is in a gridlock (SUMO's teleport time)."""


def make_room_ahead(traci, vid: str, space_m: float) -> str | None:
    """Remove the background car nearest the entry of taxi ``vid``'s next route link if that
    entry has less than ``space_m`` free; return its id, or None if there is room or no such car."""
    route, index = traci.vehicle.getRoute(vid), traci.vehicle.getRouteIndex(vid)
    if not 0 <= index < len(route) - 1:
        return None  # its stop is on this link: nothing ahead to wait for
    ahead = traci.edge.getLastStepVehicleIDs(route[index + 1])
    tails = {x: traci.vehicle.getLanePosition(x) - traci.vehicle.getLength(x) for x in ahead}
    if not tails or min(tails.values()) >= space_m:
        return None  # room at the entry: it waits for right of way, which comes
    background = [x for x in ahead if x.startswith(BACKGROUND_PREFIX)]
    if not background:
        return None
    nearest = min(background, key=tails.__getitem__)
    traci.vehicle.remove(nearest)
    return nearest
