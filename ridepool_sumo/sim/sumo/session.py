"""Setting up a SUMO run: its command line and outputs, the background trips it drives, closed
links, and the taxis' insertion."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ridepool_sumo.forecast.profile import PROFILE_EDGEDATA_FILE, PROFILE_SLOT_S
from ridepool_sumo.scenario import SumoScenario
from ridepool_sumo.sumo_io.command import NO_JUMPS, TAXI_DEVICE, sumo_command
from ridepool_sumo.sumo_io.outputs import FCD_SUMO_FILE, STATISTICS_FILE, STOPINFO_FILE, TRIPINFO_FILE
from ridepool_sumo.traffic.match import EDGEDATA_FILE
from ridepool_sumo.traffic.trips import with_warmup, write_trips
from ridepool_sumo.traffic.volumes import background_volumes
from ridepool_sumo.traffic.world import BackgroundWorld

TAXI_SPACE_M = 7.5
"""A standing taxi's length plus its gap (SUMO's 5 m + 2.5 m)."""
WARMUP_S = 300.0
"""Taxis are inserted this long before the window and have parked at the end of their entry link by then."""
BACKGROUND_WARMUP_S = 1800.0
"""With background traffic, SUMO starts this long before the window, so the streets have filled up."""
FCD_PERIOD_S = 30.0


def begin_of(scenario: SumoScenario, t0: float) -> float:
    """When SUMO starts for a window starting at ``t0``."""
    return max(0.0, t0 - (BACKGROUND_WARMUP_S if scenario.traffic == "background" else WARMUP_S))


def run_command(
    scenario: SumoScenario,
    out: Path,
    begin: float,
    t0: float,
    seed: int,
    background_routes: Path | None,
    live_edgedata: str = "",
) -> list[str]:
    """SUMO's command line for a run: the taxi device driven by TraCI, no jumps, FCD from ``t0``,
    trip, stop and statistic outputs; with background traffic its vType and trips, and SUMO's
    realised link times per hour (to check against the data) and per profile slot (what the
    travel-time profile learns from, :mod:`ridepool_sumo.forecast.profile`); ``live_edgedata``: the
    forecast's live edgeData (:func:`~ridepool_sumo.forecast.live.live_edgedata_xml`)."""
    additional = [scenario.vtype_file]
    edgedata = live_edgedata
    if background_routes is not None:
        edgedata += (
            f'    <edgeData id="traffic" file="{EDGEDATA_FILE}" begin="{t0}" period="3600" excludeEmpty="true"/>\n'
            f'    <edgeData id="profile" file="{PROFILE_EDGEDATA_FILE}" begin="{t0}" period="{PROFILE_SLOT_S:g}" excludeEmpty="true"/>\n'
        )
        additional.append(scenario.background.vtype_file)
    if edgedata:
        (out / "edgedata.add.xml").write_text(f"<additional>\n{edgedata}</additional>\n")
        additional.append(out / "edgedata.add.xml")
    options = [
        *scenario.sumo_options,
        *TAXI_DEVICE,
        *NO_JUMPS,
        "--fcd-output",
        str(out / FCD_SUMO_FILE),
        "--device.fcd.period",
        str(FCD_PERIOD_S),
        "--device.fcd.begin",
        str(t0),
        "--tripinfo-output",
        str(out / TRIPINFO_FILE),
        "--tripinfo-output.write-unfinished",
        "true",
        "--stop-output",
        str(out / STOPINFO_FILE),
        "--statistic-output",
        str(out / STATISTICS_FILE),
    ]
    return sumo_command(
        scenario.net_file,
        additional,
        begin=begin,
        seed=seed,
        step_length=scenario.step_length,
        routes=background_routes,
        mesosim=scenario.mesosim,
        options=options,
    )


@dataclass(frozen=True)
class BackgroundTrips:
    """The background trips a run drives: the 24 base volumes (before the factors), how many, where."""

    base_volumes: list[float]
    count: int
    path: Path


def write_background(
    scenario: SumoScenario,
    volumes: np.ndarray | None,
    begin: float,
    t0: float,
    t_end: float,
    out: Path,
    seed: int,
    day: int,
) -> BackgroundTrips:
    """The background trips of [begin, t_end) of ``day`` (a date's ordinal): the scenario's volumes
    (or ``volumes``) x the scenario's factors (the warm-up before t0 at the window's first hour's),
    seeded by ``seed``."""
    base = np.asarray(background_volumes(scenario) if volumes is None else volumes, dtype=float)
    hourly = with_warmup(base * np.asarray(scenario.background.hour_factors()), begin, t0)
    trips = BackgroundWorld.of(scenario).trips(hourly, begin, t_end, seed, day)
    return BackgroundTrips(
        base.tolist(), len(trips), write_trips(trips, scenario.sumo_edge_ids, out / "background.rou.xml")
    )


def close_edges(traci, scenario: SumoScenario) -> None:
    """The scenario's closed links: no vehicle class may use their lanes."""
    for e in scenario.closed_edges.tolist():
        eid = scenario.sumo_edge_ids[e]
        for lane in range(traci.edge.getLaneNumber(eid)):
            traci.lane.setDisallowed(f"{eid}_{lane}", ["all"])


class TaxiInsertion:
    """Inserts the fleet: taxi v on an incoming link of its start node, where it idles at the end."""

    def __init__(self, traci, scenario: SumoScenario) -> None:
        self.traci, self.scenario = traci, scenario
        self._routes: set[str] = set()

    def insert_fleet(self, start_nodes: np.ndarray) -> None:
        net = self.scenario.network
        room: dict[int, int] = {}
        for v, entry in enumerate(self.scenario.entry_edges(start_nodes).tolist()):
            room[entry] = room.get(entry, int(net.length_m[entry] // TAXI_SPACE_M)) - 1
            self._insert(v, entry, upstream=room[entry] < 0)

    def _insert(self, v: int, entry: int, upstream: bool) -> None:
        """Where ``entry`` has no room left (a few nodes have only links shorter than two taxis
        leading in), the taxi enters on a link upstream and drives on."""
        traci, net, ids = self.traci, self.scenario.network, self.scenario.sumo_edge_ids
        routes = [[entry]]
        if upstream:
            before = np.flatnonzero(net.edge_to == net.edge_from[entry])
            routes = [[int(u), entry] for u in before[np.argsort(-net.length_m[before], kind="stable")]] + routes
        for edges in routes:
            rid = "r" + "-".join(ids[e] for e in edges)
            if rid not in self._routes:
                traci.route.add(rid, [ids[e] for e in edges])
                self._routes.add(rid)
            try:
                traci.vehicle.add(f"v{v}", rid, typeID="taxi", depart="now", departPos="random_free", line="taxi")
                return
            except traci.TraCIException:  # no connection between the two links: the next candidate
                continue
