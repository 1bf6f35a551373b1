"""The replay a run folder carries: a SUMO config that sumo-gui opens, made from the run's events
(each vehicle through its served stops in order, each served passenger riding the vehicle that
served them). Written by every SUMO run, and for a static run by ``replay`` on first use."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import pandas as pd

from ridepool_sumo.core.stops import StopModel
from ridepool_sumo.errors import DataError
from ridepool_sumo.results import read_tables
from ridepool_sumo.scenario import SumoScenario, build_scenario

REPLAY_DIR = "replay"
CONFIG_FILE = "replay.sumocfg"
ROUTES_FILE = "replay.rou.xml"
VTYPE = {
    "id": "replay",
    "vClass": "taxi",
    "personCapacity": "6",
    "boardingDuration": "10",
    "color": "1,0.85,0",
    "sigma": "0",
    "speedFactor": "1",
    "speedDev": "0",
    "accel": "2.6",
    "decel": "4.5",
}


def vehicle_stops(stops: pd.DataFrame, legs: pd.DataFrame) -> pd.DataFrame:
    """Pickup/drop-off stops per vehicle in service order, consecutive stops at one node merged;
    ``until`` = departure of the vehicle's next leg (the end of its dwell), or the stop time."""
    served = stops[stops["kind"] != "relocate"].sort_values(["vehicle", "t_s"], kind="stable")
    new_visit = (served["node"] != served.groupby("vehicle")["node"].shift()) | (
        served["vehicle"] != served["vehicle"].shift()
    )
    visits = (
        served.assign(visit=new_visit.cumsum())
        .groupby("visit")
        .agg(vehicle=("vehicle", "first"), node=("node", "first"), t_s=("t_s", "first"), t_last=("t_s", "last"))
    )
    departs = legs.sort_values("t_depart_s")[["vehicle", "t_depart_s"]]
    joined = pd.merge_asof(
        visits.sort_values("t_last"),
        departs,
        left_on="t_last",
        right_on="t_depart_s",
        by="vehicle",
        direction="forward",
    )
    joined["until"] = joined["t_depart_s"].fillna(joined["t_last"])
    return joined.sort_values(["vehicle", "t_s"], kind="stable").reset_index(drop=True)


def replay_run(run_dir: Path, data_dir: str | None = None) -> Path:
    """Write ``RUN/replay/`` from a run folder's events; returns the config path."""
    run_dir = Path(run_dir)
    if not (run_dir / "manifest.json").is_file():
        raise DataError(run_dir, "not a run folder (no manifest.json)")
    manifest = json.loads((run_dir / "manifest.json").read_text())
    scenario = build_scenario(manifest["config"].get("scenario", "manhattan"), data_dir or manifest.get("data_dir"))
    tables = read_tables(run_dir, ("requests", "stops", "legs", "positions"))
    return write_replay(tables, scenario, run_dir / REPLAY_DIR)


def write_replay(t: dict[str, pd.DataFrame], scenario: SumoScenario, folder: Path) -> Path:
    """Write the replay's routes and sumocfg for event tables ``t`` into ``folder``."""
    net, ids = scenario.network, scenario.sumo_edge_ids
    model = StopModel.on_stop_links(net, net.time_s)
    stop_edge_id = [ids[int(e)] for e in model.stop_edge]  # per node: its stop link's SUMO id
    stop_lane = [scenario.stop_lane_id(int(e)) for e in model.stop_edge]  # per node: the lane a taxi stops on
    stop_pos = model.stop_pos_m.astype(float)
    pos = t["positions"]
    t0 = float(pos["t_s"].min())
    t_end = float(max(pos["t_s"].max(), t["legs"]["t_arrive_s"].max() if len(t["legs"]) else t0)) + 600.0
    first = pos[pos["t_s"] == t0].sort_values("vehicle")
    entries = scenario.entry_edges(first["node"].to_numpy())
    visits = vehicle_stops(t["stops"], t["legs"])

    root = ET.Element("routes")
    ET.SubElement(root, "vType", VTYPE)
    for (v, node), entry in zip(zip(first["vehicle"].tolist(), first["node"].tolist()), entries.tolist()):
        mine = visits[visits["vehicle"] == v]
        last = stop_edge_id[int(mine["node"].iloc[-1])] if len(mine) else ids[entry]
        last_lane = stop_lane[int(mine["node"].iloc[-1])] if len(mine) else scenario.stop_lane_id(int(entry))
        trip = ET.SubElement(
            root,
            "trip",
            {
                "id": f"v{v}",
                "type": "replay",
                "depart": f"{t0:.2f}",
                "departPos": "last",
                "from": ids[entry],
                "to": last,
            },
        )
        for row in mine.itertuples():
            end = stop_pos[row.node]
            ET.SubElement(
                trip,
                "stop",
                {
                    "lane": stop_lane[row.node],
                    "startPos": "0",
                    "endPos": f"{end:.2f}",
                    "until": f"{row.until:.2f}",
                    "parking": "true",
                },
            )
        end_node = int(mine["node"].iloc[-1]) if len(mine) else int(node)
        final = {"lane": last_lane, "until": f"{t_end:.2f}", "parking": "true"}
        if len(mine):
            final.update(startPos="0", endPos=f"{stop_pos[end_node]:.2f}")
        ET.SubElement(trip, "stop", final)
    served = t["requests"][t["requests"]["status"] == "served"].sort_values("t_submit_s", kind="stable")
    for r in served.itertuples():
        o, d = int(r.origin_node), int(r.dest_node)
        person = ET.SubElement(
            root,
            "person",
            {"id": f"p{r.request_id}", "depart": f"{max(r.t_submit_s, t0):.2f}", "departPos": f"{stop_pos[o]:.2f}"},
        )
        ET.SubElement(
            person,
            "ride",
            {
                "from": stop_edge_id[o],
                "to": stop_edge_id[d],
                "arrivalPos": f"{stop_pos[d]:.2f}",
                "lines": f"v{int(r.vehicle)}",
            },
        )
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    ET.indent(root)
    ET.ElementTree(root).write(folder / ROUTES_FILE, encoding="utf-8", xml_declaration=True)
    cfg = ET.Element("configuration")
    inp = ET.SubElement(cfg, "input")
    ET.SubElement(inp, "net-file", value=str(scenario.net_file.resolve()))
    ET.SubElement(inp, "route-files", value=ROUTES_FILE)
    tm = ET.SubElement(cfg, "time")
    ET.SubElement(tm, "begin", value=f"{t0:.0f}")
    ET.SubElement(tm, "end", value=f"{t_end:.0f}")
    proc = ET.SubElement(cfg, "processing")
    ET.SubElement(proc, "time-to-teleport", value="-1")
    ET.SubElement(proc, "ignore-route-errors", value="true")
    ET.indent(cfg)
    ET.ElementTree(cfg).write(folder / CONFIG_FILE, encoding="utf-8", xml_declaration=True)
    return folder / CONFIG_FILE
