"""One reader per SUMO output file, each returning a table with the project's column names.

Every consumer (the event-book audit, the backend's traffic statistics, probes, studies, tools,
tests) reads SUMO's files here, so that a word such as "finished" has one meaning:
a trip *finished* when it arrived (``arrival >= 0``) and was not taken off the network
(``vaporized`` empty); it was *removed* when TraCI or a teleport with no place to land took it off
(``vaporized`` set, other than ``end``); ``vaporized="end"`` marks a trip still under way when the
simulation ended (``--tripinfo-output.write-unfinished``).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pandas as pd
import pyarrow.parquet as pq

TRIPINFO_FILE = "tripinfo.xml"
STOPINFO_FILE = "stopinfo.xml"
STATISTICS_FILE = "statistics.xml"
FCD_SUMO_FILE = "fcd.sumo.parquet"
FCD_FILE = "fcd.parquet"


def read_tripinfo(path: Path, prefix: str = "") -> pd.DataFrame:
    """SUMO's trip output (vehicles only), one row per trip whose id starts with ``prefix``:
    id, depart, arrival, duration, time_loss, length_m [s, m], vaporized ("" when not)."""
    rows = [
        (
            el.get("id", ""),
            float(el.get("depart")),
            float(el.get("arrival", -1)),
            float(el.get("duration", "nan")),
            float(el.get("timeLoss", "nan")),
            float(el.get("routeLength", "nan")),
            el.get("vaporized", ""),
        )
        for el in ET.parse(path).getroot().iter("tripinfo")
        if el.get("id", "").startswith(prefix)
    ]
    columns = ["id", "depart", "arrival", "duration", "time_loss", "length_m", "vaporized"]
    return pd.DataFrame(rows, columns=columns)


def removed(trips: pd.DataFrame) -> pd.Series:
    """Trips taken off the network before their end (see the module docstring)."""
    return ~trips["vaporized"].isin(("", "end"))


def finished(trips: pd.DataFrame) -> pd.DataFrame:
    """The trips that arrived and were not taken off the network (see the module docstring)."""
    return trips[(trips["arrival"] >= 0) & (trips["vaporized"] == "")]


@dataclass(frozen=True)
class Ride:
    """A person's taxi ride as SUMO's person output tells it."""

    taxi: int
    boarded_s: float
    left_s: float


def read_rides(path: Path) -> dict[int, Ride]:
    """Per request id (person ``p<id>``): the finished taxi ride of SUMO's person output. A ride
    that never moved (origin and destination at one stop) has no departure in SUMO's output
    (``depart="-1"``): the person boarded by the time they left."""
    out = {}
    for p in ET.parse(path).getroot().iter("personinfo"):
        ride = p.find("ride")
        if ride is not None and ride.get("vehicle", "").startswith("v") and float(ride.get("arrival", "-1")) >= 0:
            depart, arrival = float(ride.get("depart")), float(ride.get("arrival"))
            out[int(p.get("id")[1:])] = Ride(int(ride.get("vehicle")[1:]), depart if depart >= 0 else arrival, arrival)
    return out


def read_stopinfo(path: Path) -> pd.DataFrame:
    """SUMO's stop output, one row per stop: id, lane, pos (the stop's place), started, ended (inf
    while open), act_type, initial, loaded, unloaded (persons)."""
    rows = [
        (
            el.get("id", ""),
            el.get("lane", ""),
            float(el.get("pos", "nan")),
            float(el.get("started")),
            float(el.get("ended", "inf")),
            el.get("actType", ""),
            int(el.get("initialPersons", 0)),
            int(el.get("loadedPersons", 0)),
            int(el.get("unloadedPersons", 0)),
        )
        for el in ET.parse(path).getroot().iter("stopinfo")
    ]
    return pd.DataFrame(
        rows, columns=["id", "lane", "pos", "started", "ended", "act_type", "initial", "loaded", "unloaded"]
    )


def stop_acts(act_type: str) -> set[str]:
    """The acts a SUMO stop lists (``"pickup p7"``, ``"dropOff p3"``), without SUMO's notes in brackets."""
    return {a.split(" (")[0] for a in act_type.split(",") if a}


@dataclass(frozen=True)
class SafetyCounts:
    """SUMO's statistic output: teleports and collisions (None where the file or element is missing)."""

    teleports: int | None
    collisions: int | None


def read_statistics(path: Path) -> SafetyCounts:
    root = ET.parse(path).getroot() if path.is_file() else None
    teleports = root.find("teleports") if root is not None else None
    safety = root.find("safety") if root is not None else None
    return SafetyCounts(
        int(teleports.get("total", 0)) if teleports is not None else None,
        int(safety.get("collisions", 0)) if safety is not None else None,
    )


@dataclass(frozen=True)
class RouteExits:
    """One vehicle of SUMO's vehroute output with exit times: depart, edges, the time it left each."""

    vehicle: str
    depart_s: float
    edges: list[str]
    exit_s: np.ndarray


def read_vehroutes(path: Path) -> Iterator[RouteExits]:
    for veh in ET.parse(path).getroot().iter("vehicle"):
        route = veh.find("route")
        exits = np.array([float(x) for x in route.get("exitTimes").split()])
        yield RouteExits(veh.get("id"), float(veh.get("depart")), route.get("edges").split(), exits)


class EdgeInterval(NamedTuple):
    """SUMO's edgeData of one interval, per edge (NaN / 0 where no vehicle drove)."""

    travel_time_s: np.ndarray
    entered: np.ndarray
    sampled_s: np.ndarray
    """vehicle-seconds on the edge"""

    @property
    def traversals(self) -> np.ndarray:
        """``sampled_s / travel_time_s``: traversals' worth of vehicle-seconds, which counts a vehicle
        that stood in a queue the whole interval and entered nothing (0 where none drove)."""
        seen = np.isfinite(self.travel_time_s) & (self.travel_time_s > 0) & (self.sampled_s > 0)
        return np.where(seen, self.sampled_s / np.where(seen, self.travel_time_s, 1.0), 0.0)

    @property
    def traversal_seconds(self) -> np.ndarray:
        """The vehicle-seconds of the :attr:`traversals` (traversals x their time; 0 where none)."""
        return np.where(self.traversals > 0, self.sampled_s, 0.0)


def read_edgedata(path: Path, sumo_edge_ids: list[str]) -> dict[float, EdgeInterval]:
    """Per interval begin (s), the interval's :class:`EdgeInterval`. A file SUMO is still writing
    has the intervals that ended so far (SUMO flushes each as it ends, but closes the root only at
    the end)."""
    index = {e: k for k, e in enumerate(sumo_edge_ids)}
    text = path.read_text()
    if "</meandata>" not in text:
        text += "</meandata>\n"
    return {float(iv.get("begin")): edge_interval(iv, index) for iv in ET.fromstring(text).iter("interval")}


def edge_interval(interval: ET.Element, index: dict[str, int]) -> EdgeInterval:
    """One ``<interval>`` of an edgeData file, edges placed by ``index`` (SUMO id -> edge)."""
    tt, entered, sampled = np.full(len(index), np.nan), np.zeros(len(index)), np.zeros(len(index))
    for edge in interval.iter("edge"):
        k = index.get(edge.get("id"))
        if k is not None and edge.get("traveltime") is not None:
            tt[k] = float(edge.get("traveltime"))
            entered[k] = float(edge.get("entered", 0.0))
            sampled[k] = float(edge.get("sampledSeconds", 0.0))
    return EdgeInterval(tt, entered, sampled)


def fcd_to_parquet(sumo_file: Path, parquet_file: Path) -> pd.DataFrame:
    """SUMO's FCD, as SUMO writes it for a ``.parquet`` file name (:data:`FCD_SUMO_FILE`; floats in
    binary, where XML would round them to 2 decimals and cost SUMO and this reader a third of a
    quiet hour's wall time), as a table of the taxis (``v<index>``): t_s, vehicle, edge, pos_m,
    speed_mps, x, y, written to ``parquet_file``."""
    columns = ["timestep_time", "vehicle_id", "vehicle_lane", "vehicle_pos", "vehicle_speed", "vehicle_x", "vehicle_y"]
    raw = pq.read_table(sumo_file, columns=columns, read_dictionary=["vehicle_id", "vehicle_lane"]).to_pandas()
    taxi = np.array([x.startswith("v") for x in raw["vehicle_id"].cat.categories] + [False])
    raw = raw[taxi[raw["vehicle_id"].cat.codes.to_numpy()]]  # code -1: a time step with no vehicle
    vid, lane = raw["vehicle_id"].cat, raw["vehicle_lane"].cat
    df = pd.DataFrame(
        {
            "t_s": raw["timestep_time"].to_numpy(np.float64),
            "vehicle": np.array([int(x[1:]) if x.startswith("v") else -1 for x in vid.categories], np.int64)[
                vid.codes.to_numpy()
            ],
            # a lane's edge; code -1 (no lane: a taxi between links) picks the appended ""
            "edge": np.array([x.rsplit("_", 1)[0] for x in lane.categories] + [""], object)[lane.codes.to_numpy()],
            "pos_m": raw["vehicle_pos"].to_numpy(np.float64),
            "speed_mps": raw["vehicle_speed"].to_numpy(np.float64),
            "x": raw["vehicle_x"].to_numpy(np.float64),
            "y": raw["vehicle_y"].to_numpy(np.float64),
        }
    )
    df.to_parquet(parquet_file, index=False, compression="zstd")
    return df
