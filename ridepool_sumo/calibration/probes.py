"""Probe vehicles in an otherwise empty SUMO network: what SUMO realises for given edge speeds.

A probe is a vehicle of the scenario's taxi type without the taxi device, driving a fixed route.
Two kinds of measurement come back from one SUMO run:

- *traversals*: with ``--vehroute-output.exit-times`` SUMO writes when each probe left each edge
  of its route, so an edge's traversal time is the difference of two exit times. A probe's first
  edge (insertion) and last edge (arrival) are not traversals and are left out.
- *legs*: a probe that departs from standstill at a stop position and ends at a stop (the
  taxi's leg from stop to stop); the realised leg time is the stop's ``started`` in SUMO's stop
  output minus the departure.

Runs are independent SUMO processes (libsumo holds one simulation per process), so batches run in
parallel in a process pool.
"""

from __future__ import annotations

import os
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ridepool_sumo.sumo_io.command import NO_TELEPORT, sumo_command
from ridepool_sumo.sumo_io.outputs import read_stopinfo, read_vehroutes

PROBE_TYPE = "probe"
MAX_PROBE_DRIVE_S = 3600.0
"""Probes still driving this long after the last departure are given up: two probes can deadlock
on a pair of few-metre links (no teleporting here); they never reach the route output, so they
count nowhere."""


@dataclass(frozen=True)
class ProbeRun:
    """One SUMO run's inputs (picklable, for the process pool)."""

    net_file: str
    vtype_file: str
    edge_ids: list[str]
    speeds_mps: np.ndarray  # per edge, set with edge.setMaxSpeed before any probe departs
    routes: list[np.ndarray]  # edge indices per probe
    depart_s: np.ndarray  # per probe
    stop_pos_m: np.ndarray | None = (
        None  # (probes, 2): leg probes depart at [:, 0] on the first edge, stop at [:, 1] on the last
    )
    seed: int = 0
    stop_lanes: np.ndarray | None = None  # per edge: the lane index a taxi stops on (None: lane 0)


@dataclass(frozen=True)
class ProbeResult:
    edge_sum_s: np.ndarray  # per edge: summed traversal times
    edge_count: np.ndarray  # per edge: number of traversals
    route_time_s: np.ndarray  # per probe: exit of the second-to-last edge minus exit of the first (NaN if < 3 edges)
    leg_time_s: np.ndarray  # per leg probe: stop arrival minus departure (NaN for traversal probes)


def probe_vtype_file(vtype_file: str | Path, folder: Path) -> Path:
    """The scenario's taxi vType as ``probe``, without the taxi device (a probe must arrive)."""
    root = ET.parse(vtype_file).getroot()
    vtype = root.find("vType")
    if vtype is None:
        raise ValueError(f"{vtype_file}: no <vType>")
    vtype.set("id", PROBE_TYPE)
    for param in list(vtype.findall("param")):
        if param.get("key", "").startswith(("has.taxi", "device.taxi")):
            vtype.remove(param)
    out = folder / "probe.add.xml"
    add = ET.Element("additional")
    add.append(vtype)
    ET.ElementTree(add).write(out, encoding="utf-8")
    return out


def run_probes(job: ProbeRun) -> ProbeResult:
    """Drive every probe of ``job`` through SUMO until all have arrived."""
    import libsumo as traci

    n_edges = len(job.edge_ids)
    with tempfile.TemporaryDirectory(prefix="ridepool-probes-") as tmp:
        folder = Path(tmp)
        vtypes = probe_vtype_file(job.vtype_file, folder)
        routes_out, stops_out = folder / "vehroutes.xml", folder / "stops.xml"
        outputs = (
            "--vehroute-output",
            str(routes_out),
            "--vehroute-output.exit-times",
            "true",
            "--stop-output",
            str(stops_out),
        )
        traci.start(sumo_command(job.net_file, [vtypes], begin=0, seed=job.seed, options=(*NO_TELEPORT, *outputs)))
        try:
            for e, speed in zip(job.edge_ids, np.asarray(job.speeds_mps).tolist()):
                traci.edge.setMaxSpeed(e, speed)
            for k, (route, depart) in enumerate(zip(job.routes, job.depart_s.tolist())):
                edges = [job.edge_ids[e] for e in route.tolist()]
                traci.route.add(f"r{k}", edges)
                if job.stop_pos_m is None:
                    traci.vehicle.add(
                        f"p{k}", f"r{k}", typeID=PROBE_TYPE, depart=f"{depart:.1f}", departSpeed="max", departPos="base"
                    )
                else:
                    start_pos, end_pos = (float(x) for x in job.stop_pos_m[k])
                    traci.vehicle.add(
                        f"p{k}",
                        f"r{k}",
                        typeID=PROBE_TYPE,
                        depart=f"{depart:.1f}",
                        departSpeed="0",
                        departPos=f"{start_pos:.2f}",
                    )
                    lane = 0 if job.stop_lanes is None else int(job.stop_lanes[route[-1]])
                    traci.vehicle.setStop(f"p{k}", edges[-1], pos=end_pos, laneIndex=lane, duration=1.0)
            horizon = float(np.max(job.depart_s, initial=0.0)) + MAX_PROBE_DRIVE_S
            while traci.simulation.getMinExpectedNumber() > 0 and traci.simulation.getTime() < horizon:
                traci.simulationStep()
        except traci.TraCIException as exc:  # libsumo's own exception cannot be pickled back to the pool
            raise RuntimeError(f"probe run on {job.net_file}: {exc}") from None
        finally:
            traci.close()
        return _parse(routes_out, stops_out, job, n_edges)


def _parse(routes_out: Path, stops_out: Path, job: ProbeRun, n_edges: int) -> ProbeResult:
    index = {e: k for k, e in enumerate(job.edge_ids)}
    edge_sum, edge_count = np.zeros(n_edges), np.zeros(n_edges, dtype=np.int64)
    n = len(job.routes)
    route_time, depart = np.full(n, np.nan), np.full(n, np.nan)
    for veh in read_vehroutes(routes_out):
        k = int(veh.vehicle[1:])
        depart[k] = veh.depart_s
        edges, exits = [index[e] for e in veh.edges], veh.exit_s
        if len(edges) >= 3:
            inner = np.asarray(edges[1:-1])
            np.add.at(edge_sum, inner, np.diff(exits[:-1]))
            np.add.at(edge_count, inner, 1)
            route_time[k] = exits[-2] - exits[0]
    leg_time = np.full(n, np.nan)
    if job.stop_pos_m is not None:
        stops = read_stopinfo(stops_out)
        for vid, started in zip(stops["id"], stops["started"]):
            k = int(vid[1:])
            leg_time[k] = started - depart[k]
    return ProbeResult(edge_sum, edge_count, route_time, leg_time)


def worker_count(requested: int | None = None) -> int:
    return max(1, min(requested or os.cpu_count() or 1, os.cpu_count() or 1))
