"""Gridlock relief for never-teleporting taxis, with the real libsumo on the generated grid: a taxi
creeping in a queue is stalled though SUMO's waiting time never builds up; a taxi queued short of a stop on its link serves it where it stands; a taxi waiting at the front of its
link for room on a full next link gets room from a background car, or takes another way when the
link is full of taxis."""

from __future__ import annotations

from types import SimpleNamespace

import libsumo
import numpy as np
import pytest
from helpers import BACKGROUND_VTYPES, straight_pair

from ridepool_sumo.sim.sumo.statistics import traffic_statistics
from ridepool_sumo.sumo_io.command import NO_JUMPS, NO_TELEPORT, TAXI_DEVICE, sumo_command
from ridepool_sumo.traffic.gridlock import (
    DRAIN_STANDING_S,
    GRIDLOCK_S,
    MERGE_S,
    STALL_M,
    BackgroundStalls,
    StallWatch,
    clear_for_drain,
    drive_around,
    let_in,
    release,
    relieve_gridlock,
)

SPACE_M = 7.5


def test_stall_marks_by_hand():
    """Taxi 0 creeps 1.5 m a minute: stalled at t=300 and 360 (7.5 and 9 m since its mark at t=0),
    free again at 420 (10.5 m: the mark moves on); taxi 1 drives 12 m a minute (every check moves its
    mark on); taxi 2 drives 4 m a minute, then parks from t=240 (its mark moves on while it stands
    at its stop): neither is ever stalled."""
    watch = StallWatch(3)
    seen = {}
    for minute in range(8):
        t = 60.0 * minute
        driving = np.array([True, True, minute < 4])
        odometer = np.array([1.5 * minute, 12.0 * minute, 4.0 * min(minute, 4)])
        seen[t] = watch.stalled(driving, odometer, t).tolist()
    assert seen == {0.0: [], 60.0: [], 120.0: [], 180.0: [], 240.0: [], 300.0: [0], 360.0: [0], 420.0: []}
    assert watch.mark_m.tolist() == [10.5, 84.0, 16.0] and watch.mark_t.tolist() == [420.0, 420.0, 420.0]


def test_a_taxi_creeping_in_a_queue_is_stalled_though_sumo_never_sees_it_wait(grid):
    """The car ahead of taxi v0 moves on for a second every 80 s: v0 creeps after it, so SUMO's
    waiting time restarts every 80 s and never reaches GRIDLOCK_S, but it has driven less than
    STALL_M in GRIDLOCK_S; a taxi driving freely on another street is never stalled."""
    e1, e2, e3 = straight_pair(grid)
    libsumo.start(sumo_command(grid.net_file, [grid.vtype_file, BACKGROUND_VTYPES], options=NO_TELEPORT))
    try:
        libsumo.route.add("line", [e1, e2, e3])
        libsumo.vehicle.add("creeper", "line", typeID="background")
        libsumo.vehicle.add("v0", "line", typeID="background", depart="3")
        libsumo.simulationStep(8)
        libsumo.vehicle.setSpeed("creeper", 0.0)
        watch, max_wait, stalled_at = StallWatch(1), 0.0, None
        for t in range(9, 1000):
            libsumo.vehicle.setSpeed("creeper", 1.0 if t % 80 == 0 else 0.0)
            libsumo.simulationStep(t)
            max_wait = max(max_wait, libsumo.vehicle.getWaitingTime("v0"))
            if (
                t % 30 == 0
                and stalled_at is None
                and watch.stalled(np.array([True]), np.array([libsumo.vehicle.getDistance("v0")]), t).size
            ):
                stalled_at = t
        crept = libsumo.vehicle.getDistance("v0")
    finally:
        libsumo.close()
    assert max_wait < GRIDLOCK_S / 2, "SUMO's waiting time restarts as the taxi creeps"
    assert stalled_at is not None and stalled_at <= 60 + GRIDLOCK_S + 30
    assert crept > STALL_M, "it did creep"


@pytest.fixture()
def jam(grid, tmp_path):
    """``jam(prefix, n)``: link e2 fills with a queue of n cars named ``prefix<k>`` behind a car
    parked at its end (the rest wait to enter); a taxi ``v0`` drives e1 -> e2 and waits at the end
    of e1 (1 min). SUMO's trip output goes to ``tmp_path``."""
    e1, e2, e3 = straight_pair(grid)

    def start(queue_prefix: str, n_queue: int):
        libsumo.start(
            sumo_command(
                grid.net_file,
                [grid.vtype_file, BACKGROUND_VTYPES],
                options=[
                    *NO_TELEPORT,
                    "--tripinfo-output",
                    str(tmp_path / "tripinfo.xml"),
                    "--tripinfo-output.write-unfinished",
                    "true",
                ],
            )
        )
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
    if libsumo.isLoaded():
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


def test_a_taxi_whose_stop_is_on_a_link_full_of_taxis_drives_around_the_block_back_to_it(jam):
    """As above, but the taxi's next stop lies on the full link: no way to it avoids that link, so
    the taxi leaves by another exit and comes back to it around the block (its stop kept)."""
    e1, e2 = jam("v1", 40)
    libsumo.vehicle.setStop("v0", e2, pos=100.0, duration=10)
    assert relieve_gridlock(libsumo, "v0", SPACE_M) == "rerouted"
    route = libsumo.vehicle.getRoute("v0")
    assert route[0] == e1 and route[1] != e2 and e2 in route[2:], "out by another exit, back to the stop's link later"
    assert [s.lane for s in libsumo.vehicle.getStops("v0")] == [f"{e2}_0"]
    libsumo.simulationStep(300)
    assert libsumo.vehicle.getRoadID("v0") not in (e1, e2), "it drove off"


def test_in_the_drain_a_standing_queue_leaves_at_once(jam, tmp_path):
    """Every background car of the queue has stood over a minute: all leave in one call (SUMO's
    teleport would take them one at a time), and so do the cars still waiting to enter; the parked
    car and the taxi stay, and the taxi drives on. SUMO's trip output marks the removed trips, and
    the trip statistics count them as removed, not finished."""
    e1, e2 = jam("bg", 40)
    queue = [x for x in libsumo.edge.getLastStepVehicleIDs(e2) if x.startswith("bg")]
    waiting = [x for x in libsumo.simulation.getPendingVehicles() if x.startswith("bg")]
    assert len(queue) >= 18 and waiting and min(libsumo.vehicle.getWaitingTime(x) for x in queue) >= DRAIN_STANDING_S
    assert clear_for_drain(libsumo) == (len(waiting), len(queue))
    assert libsumo.edge.getLastStepVehicleIDs(e2) == ("blocker",) and set(libsumo.vehicle.getIDList()) == {
        "blocker",
        "v0",
    }
    assert libsumo.simulation.getPendingVehicles() == ()
    libsumo.simulationStep(300)
    assert libsumo.vehicle.getRoadID("v0") == e2, "the taxi drove on into the emptied link"
    assert clear_for_drain(libsumo) == (0, 0)
    libsumo.close()
    background = traffic_statistics(tmp_path, (0.0, 300.0))["background"]
    assert (background["trips_departed"], background["trips_finished"], background["trips_removed"]) == (
        len(queue),
        0,
        len(queue),
    )


def test_nothing_happens_while_the_next_link_has_room(jam):
    e1, e2 = jam("bg", 3)
    n, route = len(libsumo.edge.getLastStepVehicleIDs(e2)), libsumo.vehicle.getRoute("v0")
    assert relieve_gridlock(libsumo, "v0", SPACE_M) is None
    assert len(libsumo.edge.getLastStepVehicleIDs(e2)) == n and libsumo.vehicle.getRoute("v0") == route


def start_taxi_sumo(grid) -> None:
    libsumo.start(
        sumo_command(grid.net_file, [grid.vtype_file, BACKGROUND_VTYPES], options=[*NO_TELEPORT, *TAXI_DEVICE])
    )


def test_a_taxi_queued_short_of_its_stop_serves_it_where_it_stands(grid):
    """The passenger waits near the end of e2; a car stands mid-link before it, so the taxi queues
    behind that car for good. Once it has stood GRIDLOCK_S it stops where it is and the passenger
    boards there (walking the rest); a taxi queued behind the front with its stop elsewhere is left alone."""
    e1, e2, e3 = straight_pair(grid)
    start_taxi_sumo(grid)
    try:
        length = libsumo.lane.getLength(f"{e2}_0")
        libsumo.route.add("through", [e2, e3])
        libsumo.route.add("taxi", [e1, e2, e3])
        libsumo.vehicle.add("blocker", "through", typeID="background")
        libsumo.vehicle.setStop("blocker", e2, pos=length / 2, duration=100000)
        libsumo.person.add("p1", e2, length - 5.0, depart=1)
        libsumo.person.appendDrivingStage("p1", e3, "taxi")
        libsumo.vehicle.add("v0", "taxi", typeID="taxi", depart="5")
        libsumo.vehicle.add("v1", "taxi", typeID="background", depart="60")  # queues behind v0
        libsumo.simulationStep(20)
        libsumo.vehicle.dispatchTaxi("v0", [libsumo.person.getTaxiReservations(0)[0].id])
        libsumo.simulationStep(61)
        libsumo.vehicle.setStop("v1", e3, pos=10.0, duration=10)
        libsumo.simulationStep(20 + GRIDLOCK_S + 40)
        pos = libsumo.vehicle.getLanePosition("v0")
        assert (
            libsumo.vehicle.getRoadID("v0") == e2
            and pos < length / 2
            and libsumo.vehicle.getWaitingTime("v0") >= GRIDLOCK_S
        )
        assert libsumo.person.getVehicle("p1") == "", "not yet boarded"
        assert relieve_gridlock(libsumo, "v1", SPACE_M) is None, "v1 queues behind v0 and its stop is on the next link"
        assert relieve_gridlock(libsumo, "v0", SPACE_M) == "stopped_short"
        libsumo.simulationStep(libsumo.simulation.getTime() + 30)
        assert libsumo.vehicle.getStopState("v0") & 1, "it pulled over where it stood"
        assert libsumo.person.getVehicle("p1") == "v0" and libsumo.vehicle.getLanePosition("v0") == pytest.approx(pos)
    finally:
        libsumo.close()


def test_a_taxi_that_finds_no_gap_to_leave_its_stop_is_let_in(grid):
    """The taxi picks up at 60 m of e2 while a queue forms past it behind a car standing at the end
    of e2 for 200 s. Its stop ends with the passenger aboard, and it waits for a gap; once it has
    waited MERGE_S, the nearest car at least its minimum gap behind it holds still each step (a
    nearer one must pass: held, it would block the gap), so when the queue
    moves the taxi pulls out ahead of that car (without, the whole queue would pass first)."""
    e1, e2, e3 = straight_pair(grid)
    start_taxi_sumo(grid)
    try:
        libsumo.route.add("r", [e1, e2, e3])
        libsumo.person.add("p1", e2, 60.0, depart=1)
        libsumo.person.appendDrivingStage("p1", e3, "taxi")
        libsumo.vehicle.add("v0", "r", typeID="taxi", depart="1")
        libsumo.simulationStep(3)
        libsumo.vehicle.dispatchTaxi("v0", [libsumo.person.getTaxiReservations(0)[0].id])
        libsumo.vehicle.add("blocker", "r", typeID="background", depart="30")
        libsumo.simulationStep(31)
        libsumo.vehicle.setStop(
            "blocker", e2, pos=53.5 + 12 * 7.5, duration=200
        )  # the queue stands every 7.5 m, one car at 53.5 m
        for k in range(40):
            libsumo.vehicle.add(f"bg{k}", "r", typeID="background", depart=str(35 + 2 * k))
        libsumo.simulationStep(100)
        assert libsumo.vehicle.getStopState("v0") & 1 and libsumo.vehicle.getPersonNumber("v0") == 1
        libsumo.simulationStep(100 + MERGE_S)
        assert libsumo.vehicle.getWaitingTime("v0") >= MERGE_S, "its stop ended and it found no gap"
        rear = libsumo.vehicle.getLanePosition("v0") - libsumo.vehicle.getLength("v0")
        queue = {x: libsumo.vehicle.getLanePosition(x) for x in libsumo.lane.getLastStepVehicleIDs(f"{e2}_0")}
        too_close = [x for x, pos in queue.items() if rear - libsumo.vehicle.getMinGap(x) < pos <= rear]
        assert too_close, "a car stands behind the taxi but within its minimum gap: it must pass, not hold"
        nearest = max(
            (x for x, pos in queue.items() if pos <= rear - libsumo.vehicle.getMinGap(x)), key=queue.__getitem__
        )
        held: list[str] = []
        for t in range(int(100 + MERGE_S) + 10, 600, 10):  # as the backend does each step: release, then hold again
            release(libsumo, held)
            held = [let_in(libsumo, "v0")] if libsumo.vehicle.getStopState("v0") & 1 else []
            assert held in ([], [nearest]), "the same car holds still until the taxi is out"
            libsumo.simulationStep(t)
            if not libsumo.vehicle.getStopState("v0") & 1:
                break
        assert not libsumo.vehicle.getStopState("v0") & 1 and libsumo.vehicle.getRoadID("v0") == e2, (
            "the taxi pulled out"
        )
        assert libsumo.vehicle.getRoadID(nearest) == e2 and libsumo.vehicle.getLanePosition(
            nearest
        ) < libsumo.vehicle.getLanePosition("v0"), "ahead of the car that held still"
        release(libsumo, held)
        before = libsumo.vehicle.getLanePosition(nearest)
        libsumo.simulationStep(libsumo.simulation.getTime() + 20)
        assert libsumo.vehicle.getRoadID(nearest) != e2 or libsumo.vehicle.getLanePosition(nearest) > before, (
            "released, it drives on"
        )
    finally:
        libsumo.close()


@pytest.mark.parametrize("jumps", [False, True], ids=["run-options", "sumo-default"])
def test_a_taxi_that_collides_is_not_teleported(grid, tmp_path, jumps):
    """A car ahead of taxi v0 stops dead and the taxi, made to ignore safe speeds, runs into it.
    With the runs' options (NO_JUMPS) the collision is counted and the taxi stays where it hit;
    SUMO's default teleports it ahead, past the link (which would skip a stop there, or take a
    taxi off the network past its route's end)."""
    e1, e2, e3 = straight_pair(grid)
    options = ["--time-to-teleport", "-1"] if jumps else list(NO_JUMPS)
    libsumo.start(
        sumo_command(
            grid.net_file,
            [grid.vtype_file, BACKGROUND_VTYPES],
            options=[
                *options,
                *TAXI_DEVICE,
                "--statistic-output",
                str(tmp_path / "statistics.xml"),
                "--tripinfo-output",
                str(tmp_path / "tripinfo.xml"),
            ],
        )
    )
    try:
        libsumo.route.add("line", [e1, e2, e3])
        libsumo.vehicle.add("lead", "line", typeID="background", departSpeed="max")
        libsumo.vehicle.add("v0", "line", typeID="taxi", depart="1", departSpeed="max")
        libsumo.vehicle.setStop("v0", e3, pos=100.0, duration=10)
        libsumo.simulationStep(8)
        assert libsumo.vehicle.getRoadID("v0") == libsumo.vehicle.getRoadID("lead") == e1
        for vid in ("lead", "v0"):
            libsumo.vehicle.setSpeedMode(vid, 0)
        libsumo.vehicle.setSpeed("lead", 0.0)
        libsumo.simulationStep(20)
        where = libsumo.vehicle.getRoadID("v0")
    finally:
        libsumo.close()
    assert traffic_statistics(tmp_path, (0.0, 100.0))["collisions"] == 1
    assert (where != e1) if jumps else (where == e1)


def test_a_background_car_in_a_gridlock_gets_room_as_a_taxi_would(jam):
    """Car bgx waits at the front of e1 for room on e2 (full): while it has stood less than
    GRIDLOCK_S nothing happens; then the background car nearest e2's entry leaves, bgx's clock
    starts anew, and it drives onto e2. The queued cars on e2, stalled too but not at their
    link's front (the parked car is), take nothing."""
    e1, e2 = jam("bg", 40)
    libsumo.vehicle.add("bgx", "taxi", typeID="background", depart="260")
    stalls = BackgroundStalls()
    for t in range(290, 290 + int(GRIDLOCK_S), 30):
        libsumo.simulationStep(t)
        assert stalls.relieve(libsumo, SPACE_M) == 0
    assert libsumo.vehicle.getRoadID("bgx") == e1
    queue = libsumo.edge.getLastStepVehicleIDs(e2)
    nearest = min((x for x in queue if x.startswith("bg")), key=libsumo.vehicle.getLanePosition)
    t = 290 + int(GRIDLOCK_S)
    libsumo.simulationStep(t)
    assert stalls.relieve(libsumo, SPACE_M) == 1
    assert nearest not in libsumo.vehicle.getIDList() and stalls.marks["bgx"][1] == t
    libsumo.simulationStep(t + 30)
    assert libsumo.vehicle.getRoadID("bgx") == e2


def test_driving_around_a_block_skips_an_exit_taxis_may_not_take():
    """A real net's junction has exits a taxi may not use (bus and cycle links): SUMO's router
    refuses them; the jam rule takes the next exit instead of ending the run."""

    class Refused(Exception):
        pass

    routes = {}

    def find_route(start, end, vType):
        if start == "bus":
            raise Refused("not allowed to depart on any lane")
        return SimpleNamespace(edges=[start, "x", end], travelTime=30.0)

    traci = SimpleNamespace(
        TraCIException=Refused,
        vehicle=SimpleNamespace(
            getRoadID=lambda v: "here",
            getRoute=lambda v: ["here", "blocked", "after"],
            getRouteIndex=lambda v: 0,
            getLaneID=lambda v: "here_1",
            getTypeID=lambda v: "taxi",
            setRoute=lambda v, edges: routes.update({v: edges}),
        ),
        lane=SimpleNamespace(
            getLinks=lambda lane: [("bus_0",), ("road_1",)], getEdgeID=lambda lane: lane.split("_")[0]
        ),
        edge=SimpleNamespace(getLastStepVehicleIDs=lambda edge: []),
        simulation=SimpleNamespace(findRoute=find_route),
    )
    assert drive_around(traci, "v1", "blocked", 10.0)
    assert routes["v1"] == ["here", "road", "x", "blocked", "after"]
