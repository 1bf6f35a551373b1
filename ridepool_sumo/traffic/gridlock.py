"""Gridlock relief for taxis, which never teleport.

SUMO ends a gridlock by teleporting the front vehicle of a lane that has stood ``timeToTeleport``
(300 s): it jumps ahead along its route and the lanes behind it move again. Taxis must not jump (a
jump skips their stops), so a jam whose front vehicles are all taxis would last for good: in
saturated traffic the background cars at the front of a jammed cycle of links teleport one by one
until taxis head every link, and from then on nothing moves (at 20,500 background trips an hour
42 taxis were still stuck 4 h after the window). A taxi is in a gridlock when it has driven less
than ``STALL_M`` in the last ``GRIDLOCK_S`` (not at a stop; :class:`StallWatch`): SUMO's own
waiting time, which its teleports count, restarts whenever a vehicle creeps a metre, and a queue
that creeps never reaches ``GRIDLOCK_S`` of it (at 24,207 background trips an hour 5 taxis were
still in one queue 4 h after the window, each standing only 74-78 s when the drain gave up). The
rules, applied from the side of such a taxi:

- if its next stop lies ahead of it on the link it stands on, it serves the stop where it stands
  (a driver stuck a few metres short lets the passenger walk: the stop's range is widened back to
  the taxi, which then pulls over, and a waiting passenger boards from anywhere in the range);
- else, at the front of its link, with no room at the entry of its next route link:

  - if a background car is on that link, the one nearest the entry leaves the network (as SUMO's
    teleport would have taken it out of the jam), and the taxi keeps its route;
  - else (a link full of taxis) the taxi takes another way: it is rerouted, with that link closed
    to it alone for ``GRIDLOCK_S`` (a driver turning off a blocked street), which breaks the cycle;
    if its next stop is on that link, it leaves by another exit and drives around the block back
    to it (this ends the ring of taxis on the two directions of a short street, each front taxi
    waiting to U-turn onto the other direction, where its stop is: at +20 % traffic such a ring
    held 64 taxis for good).

A background car gets the same room as a taxi (:class:`BackgroundStalls`): one jam rule for every
vehicle, so that runs with and without the fleet end their jams alike. (SUMO's own rule alone,
teleporting the front car after 300 s, was the first one tried: a run with the fleet then ended
its jams by two rules and one without it by one; ``results/congestion/report.md``.)

After the window the background's jams are ended outright (:func:`clear_for_drain`): the drain
is there to finish the fleet's plans.
"""

from __future__ import annotations

import numpy as np
from traci.constants import REMOVE_VAPORIZED

from ridepool_sumo.traffic.trips import BACKGROUND_PREFIX

GRIDLOCK_S = 300.0
"""A taxi that has made no headway for this long (not at a stop) is in a gridlock (SUMO's teleport time)."""
STALL_M = 10.0
"""No headway: less than this in ``GRIDLOCK_S`` (a car length and its gap; a queue that flows at all moves far more)."""
MERGE_S = 60.0
"""A taxi that has waited this long to pull out of its ended stop is let in (a driver waves it in)."""
DRAIN_STANDING_S = 60.0
"""After the window a background car that has stood this long leaves the network. SUMO's teleport
does not end a jam: it moves only a lane's front car, and the car behind, which moves up, starts
its wait anew, so a queue dissolves one car per teleport time (at +20 % traffic and 60 s, a taxi
stood 63 min behind one; at 300 s passengers rode up to 3.2 h). Here the whole queue goes at once.
The Manhattan network has no signals, so a minute's standing is a jam or a priority stream, not a
red phase."""
BLOCKED_LINK_S = 1.0e6
"""The travel time a rerouted taxi's router gives the link it is stuck before."""


def move_marks(
    mark_m: np.ndarray, mark_t: np.ndarray, driving: np.ndarray, odometer_m: np.ndarray, t: float
) -> np.ndarray:
    """The stall rule, for taxis and background cars alike: a vehicle's mark (odometer, time) moves
    on to now whenever it is not driving (at a stop) or has driven ``STALL_M`` past it (a mark of
    -inf: the first observation); the vehicles driving whose mark is ``GRIDLOCK_S`` old are stalled
    (the mask). The marks are moved in place."""
    moved_on = ~driving | (odometer_m - mark_m >= STALL_M)
    mark_m[moved_on], mark_t[moved_on] = odometer_m[moved_on], t
    return driving & (t - mark_t >= GRIDLOCK_S)


class StallWatch:
    """Which of n taxis are stalled (:func:`move_marks`), one mark each."""

    def __init__(self, n: int) -> None:
        self.mark_m = np.full(n, -np.inf)  # the first observation sets every mark
        self.mark_t = np.zeros(n)

    def stalled(self, driving: np.ndarray, odometer_m: np.ndarray, t: float) -> np.ndarray:
        """The taxis (indices) in a gridlock at time ``t``; ``driving``: on the road and not at a stop."""
        return np.flatnonzero(move_marks(self.mark_m, self.mark_t, driving, odometer_m, t))


def next_link(traci, vid: str) -> str | None:
    """The link after the one vehicle ``vid`` is on, along its route (None on the route's last)."""
    route, index = traci.vehicle.getRoute(vid), traci.vehicle.getRouteIndex(vid)
    return route[index + 1] if 0 <= index < len(route) - 1 else None


def relieve_gridlock(traci, vid: str, space_m: float) -> str | None:
    """Get taxi ``vid``, stalled (:class:`StallWatch`), out of a gridlock: ``"stopped_short"`` (its
    next stop, ahead on its link, served where it stands), ``"removed"`` (a background car left the
    next link's entry, which had less than ``space_m`` free), ``"rerouted"`` (another way), or None
    (not at the front of its link, room ahead, or no other way)."""
    lane, pos = traci.vehicle.getLaneID(vid), traci.vehicle.getLanePosition(vid)
    stop = traci.vehicle.getStops(vid, 1)
    if stop and stop[0].lane == lane and stop[0].startPos > pos:
        traci.vehicle.setStopParameter(vid, 0, "startPos", str(pos))
        return "stopped_short"
    blocked = blocked_ahead(traci, vid, space_m)
    if blocked is None:
        return None
    if remove_entry_car(traci, blocked):
        return "removed"
    if stop and stop[0].lane.rpartition("_")[0] == blocked:  # its stop is on that link: around the block and back to it
        return "rerouted" if drive_around(traci, vid, blocked, space_m) else None
    now = traci.simulation.getTime()
    traci.vehicle.setAdaptedTraveltime(vid, blocked, BLOCKED_LINK_S, now, now + GRIDLOCK_S)
    traci.vehicle.rerouteTraveltime(vid, False)  # False: keep the routing weights the planner set
    return "rerouted" if next_link(traci, vid) not in (None, blocked) else None


def blocked_ahead(traci, vid: str, space_m: float) -> str | None:
    """The next link of vehicle ``vid`` when it stands at the front of its link and that link's
    entry has less than ``space_m`` free; else None (queued behind others: the front decides; on
    its route's last link: nothing ahead to wait for; room at the entry: it waits for right of
    way, which comes)."""
    lane = traci.vehicle.getLaneID(vid)
    if not lane or lane.startswith(":") or traci.lane.getLength(lane) - traci.vehicle.getLanePosition(vid) >= space_m:
        return None
    blocked = next_link(traci, vid)
    return None if blocked is None or entry_free(traci, blocked, space_m) else blocked


def remove_entry_car(traci, edge: str, gone: set[str] | None = None) -> str | None:
    """Take the background car nearest the entry of ``edge`` off the network and return its id;
    None if none is on it. ``gone``: cars removed this step (the edge's list is the last step's)."""
    background = [
        x
        for x in traci.edge.getLastStepVehicleIDs(edge)
        if x.startswith(BACKGROUND_PREFIX) and not (gone and x in gone)
    ]
    if not background:
        return None
    x = min(background, key=lambda x: traci.vehicle.getLanePosition(x) - traci.vehicle.getLength(x))
    traci.vehicle.remove(x, REMOVE_VAPORIZED)
    return x


class BackgroundStalls:
    """The taxis' relief for background cars too, so that a run without the fleet breaks its jams
    by the same rule as one with it: a background car that has driven less than ``STALL_M`` in
    ``GRIDLOCK_S``, at the front of its link with no room at the next link's entry, has the
    background car nearest that entry leave the network."""

    def __init__(self) -> None:
        self.marks: dict[str, tuple[float, float]] = {}

    def relieve(self, traci, space_m: float) -> int:
        """Move the marks on to time now (:func:`move_marks`); apply the rule to the stalled, in
        SUMO's vehicle order; returns how many cars left."""
        t = traci.simulation.getTime()
        ids = [x for x in traci.vehicle.getIDList() if x.startswith(BACKGROUND_PREFIX)]
        odometer = np.array([traci.vehicle.getDistance(x) for x in ids])
        prior = [self.marks.get(x, (-np.inf, 0.0)) for x in ids]
        mark_m, mark_t = np.array([m for m, _ in prior]), np.array([m for _, m in prior])
        stalled = move_marks(mark_m, mark_t, np.ones(len(ids), dtype=bool), odometer, t)
        marks = dict(zip(ids, zip(mark_m.tolist(), mark_t.tolist())))
        gone: set[str] = set()
        for k in np.flatnonzero(stalled).tolist():
            x = ids[k]
            if x in gone:
                continue
            blocked = blocked_ahead(traci, x, space_m)
            removed = remove_entry_car(traci, blocked, gone) if blocked is not None else None
            if removed is not None:
                gone.add(removed)
                marks.pop(removed, None)
                marks[x] = (float(odometer[k]), t)  # room made: its clock starts anew
        self.marks = marks
        return len(gone)


def entry_free(traci, edge: str, space_m: float) -> bool:
    """Whether the first ``space_m`` of ``edge`` are free of vehicles."""
    tails = [
        traci.vehicle.getLanePosition(x) - traci.vehicle.getLength(x) for x in traci.edge.getLastStepVehicleIDs(edge)
    ]
    return not tails or min(tails) >= space_m


def drive_around(traci, vid: str, blocked: str, space_m: float) -> bool:
    """Send taxi ``vid`` out of its link by another exit with room and along the quickest way back
    to ``blocked`` (which holds its next stop), keeping its route after it; False if no exit has room."""
    road, route, index = traci.vehicle.getRoadID(vid), traci.vehicle.getRoute(vid), traci.vehicle.getRouteIndex(vid)
    best = None
    for link in traci.lane.getLinks(traci.vehicle.getLaneID(vid)):  # the connections out of its lane
        exit_edge = traci.lane.getEdgeID(link[0])
        if exit_edge == blocked or not entry_free(traci, exit_edge, space_m):
            continue
        try:
            way = traci.simulation.findRoute(exit_edge, blocked, vType=traci.vehicle.getTypeID(vid))
        except traci.TraCIException:  # an exit the taxi may not take (a bus or cycle link of a real net)
            continue
        if way.edges and (best is None or way.travelTime < best.travelTime):
            best = way
    if best is None:
        return False
    traci.vehicle.setRoute(vid, [road, *best.edges, *route[index + 2 :]])
    return True


def let_in(traci, vid: str) -> str | None:
    """Hold still the vehicle that would follow parked taxi ``vid`` out of its stop (the nearest one
    on the stop's lane whose front is at least its minimum gap behind the taxi's rear) and return
    its id, to be released after a step; None if no vehicle is that far behind it."""
    stop = traci.vehicle.getStops(vid, 1)
    if not stop:
        return None
    rear = traci.vehicle.getLanePosition(vid) - traci.vehicle.getLength(vid)
    behind = [(traci.vehicle.getLanePosition(x), x) for x in traci.lane.getLastStepVehicleIDs(stop[0].lane)]
    behind = [(pos, x) for pos, x in behind if pos <= rear - traci.vehicle.getMinGap(x) and x != vid]
    if not behind:
        return None
    follower = max(behind)[1]
    traci.vehicle.setSpeed(follower, 0.0)
    return follower


def release(traci, held: list[str]) -> None:
    """Give the vehicles :func:`let_in` held back to their car-following model."""
    if not held:
        return
    present = set(traci.vehicle.getIDList())
    for x in held:
        if x in present:
            traci.vehicle.setSpeed(x, -1.0)


def clear_for_drain(traci) -> tuple[int, int]:
    """After the window: drop the background trips still waiting to enter (none is due after the
    window, and in a jam they would only join it) and take every background car that has stood
    ``DRAIN_STANDING_S`` off the network (a car at a stop does not count as standing); returns how
    many of each. SUMO's trip output marks the removed ones ``vaporized="traci"``."""
    unstarted = [x for x in traci.simulation.getPendingVehicles() if x.startswith(BACKGROUND_PREFIX)]
    standing = [
        x
        for x in traci.vehicle.getIDList()
        if x.startswith(BACKGROUND_PREFIX) and traci.vehicle.getWaitingTime(x) >= DRAIN_STANDING_S
    ]
    for x in unstarted + standing:
        traci.vehicle.remove(x, REMOVE_VAPORIZED)
    return len(unstarted), len(standing)
