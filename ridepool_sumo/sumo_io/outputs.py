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

import numpy as np
import pandas as pd

TRIPINFO_FILE = "tripinfo.xml"
STOPINFO_FILE = "stopinfo.xml"
STATISTICS_FILE = "statistics.xml"
FCD_COLUMNS = ["t_s", "vehicle", "edge", "pos_m", "speed_mps", "x", "y"]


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
    """Per request id (person ``p<id>``): the finished taxi ride of SUMO's person output."""
    out = {}
    for p in ET.parse(path).getroot().iter("personinfo"):
        ride = p.find("ride")
        if ride is not None and ride.get("vehicle", "").startswith("v") and float(ride.get("arrival", "-1")) >= 0:
            out[int(p.get("id")[1:])] = Ride(
                int(ride.get("vehicle")[1:]), float(ride.get("depart")), float(ride.get("arrival"))
            )
    return out


def read_stopinfo(path: Path) -> pd.DataFrame:
    """SUMO's stop output, one row per stop: id, started, ended (inf while open), act_type,
    initial, loaded, unloaded (persons)."""
    rows = [
        (
            el.get("id", ""),
            float(el.get("started")),
            float(el.get("ended", "inf")),
            el.get("actType", ""),
            int(el.get("initialPersons", 0)),
            int(el.get("loadedPersons", 0)),
            int(el.get("unloadedPersons", 0)),
        )
        for el in ET.parse(path).getroot().iter("stopinfo")
    ]
    return pd.DataFrame(rows, columns=["id", "started", "ended", "act_type", "initial", "loaded", "unloaded"])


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


def read_edgedata(path: Path, sumo_edge_ids: list[str]) -> dict[float, tuple[np.ndarray, np.ndarray]]:
    """Per interval begin (s): (travel time, vehicles entered) per edge, NaN / 0 where none drove.
    A file SUMO is still writing has the intervals that ended so far (SUMO flushes each as it
    ends, but closes the root only at the end)."""
    index = {e: k for k, e in enumerate(sumo_edge_ids)}
    text = path.read_text()
    if "</meandata>" not in text:
        text += "</meandata>\n"
    out: dict[float, tuple[np.ndarray, np.ndarray]] = {}
    for interval in ET.fromstring(text).iter("interval"):
        tt, entered = np.full(len(index), np.nan), np.zeros(len(index))
        for edge in interval.iter("edge"):
            k = index.get(edge.get("id"))
            if k is not None and edge.get("traveltime") is not None:
                tt[k] = float(edge.get("traveltime"))
                entered[k] = float(edge.get("entered", 0.0))
        out[float(interval.get("begin"))] = (tt, entered)
    return out


def fcd_to_parquet(xml_file: Path, parquet_file: Path) -> pd.DataFrame:
    """SUMO FCD (vehicles ``v<index>`` only) as a table: t_s, vehicle, edge, pos_m, speed_mps, x, y."""
    rows = []
    t = 0.0
    for event, elem in ET.iterparse(xml_file, events=("start", "end")):
        if event == "start" and elem.tag == "timestep":
            t = float(elem.get("time"))
        elif event == "end" and elem.tag == "vehicle":
            lane = elem.get("lane", "")
            rows.append(
                (
                    t,
                    int(elem.get("id")[1:]),
                    lane.rsplit("_", 1)[0],
                    float(elem.get("pos", "nan")),
                    float(elem.get("speed")),
                    float(elem.get("x")),
                    float(elem.get("y")),
                )
            )
            elem.clear()
        elif event == "end" and elem.tag == "timestep":
            elem.clear()
    df = pd.DataFrame(rows, columns=FCD_COLUMNS)
    df.to_parquet(parquet_file, index=False, compression="zstd")
    return df
