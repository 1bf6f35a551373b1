"""``ridepool scenario new NAME --net NET --zones ZONES --trips TRIPS``: a city becomes a scenario.

Writes ``sumo_scenarios/NAME/`` whole or not at all: ``scenario.toml``, the taxi vType, the inputs
(copied; or made: a net from an OSM extract, square zones, trips from an hourly OD matrix or the
gravity model of :mod:`ridepool_sumo.data.od_demand`) and ``inputs.json`` (where each input came
from, its checksum, the command). A net named ``sumo:PATH`` (inside the installed SUMO) is referred
to, not copied. Every input is read and checked before anything is written.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import logging
import shlex
import shutil
import subprocess
import tempfile
from pathlib import Path

from ridepool_sumo.apps.cli import nonnegative_int, positive_float, positive_int
from ridepool_sumo.data.calibrated import zone_travel_times
from ridepool_sumo.data.od_demand import gravity_od, read_od, trips_from_od
from ridepool_sumo.data.sumo_net import load_sumo_network
from ridepool_sumo.data.trip_file import trip_dates, trip_requests
from ridepool_sumo.data.zone_file import city_zone_map, grid_zones
from ridepool_sumo.errors import UsageError
from ridepool_sumo.network import TravelTimes
from ridepool_sumo.paths import SCENARIOS_DIR, own_scenarios_dir, scenario_folder, sha256_of, usual_mode
from ridepool_sumo.scenario.spec import resolve_file
from ridepool_sumo.scenario.tables import SUMO_HOME_PREFIX
from ridepool_sumo.sumo_io.binaries import sumo_binary

log = logging.getLogger(__name__)
OSM_SUFFIXES = (".osm", ".osm.xml", ".osm.gz", ".osm.xml.gz")
OSM_NETCONVERT_OPTIONS = (
    "--geometry.remove",
    "--roundabouts.guess",
    "--ramps.guess",
    "--junctions.join",
    "--tls.guess-signals",
    "--tls.discard-simple",
    "--tls.join",
    "--keep-edges.by-vclass",
    "passenger",
    "--remove-edges.isolated",
    "--output.street-names",
)
"""How an OSM extract becomes a net: SUMO's recommended OSM import (its wiki's "OSM import" page),
restricted to roads cars may use."""
TAXI_VTYPES = SCENARIOS_DIR / "manhattan" / "vtypes.add.xml"
SHAPEFILE_SIDECARS = (".shx", ".dbf", ".prj", ".cpg")


def add_parser(sub) -> argparse.ArgumentParser:
    n = sub.add_parser("new", help="make a scenario of a city from a SUMO net (or OSM extract), zones and trips")
    n.add_argument("name", help="the scenario's folder under $RIDEPOOL_SCENARIOS, else sumo_scenarios/")
    n.add_argument("--net", required=True, help="a SUMO .net.xml, an OSM extract (.osm[.xml][.gz]), or sumo:PATH")
    zones = n.add_mutually_exclusive_group(required=True)
    zones.add_argument("--zones", type=Path, help="zone polygons: GeoJSON or a shapefile")
    zones.add_argument("--grid-zones", type=positive_float, metavar="METRES", help="square zones of this size instead")
    n.add_argument("--zone-id-field", default="id", help="the zones file's id property (default id)")
    demand = n.add_mutually_exclusive_group(required=True)
    demand.add_argument("--trips", type=Path, help="trips file (CSV or parquet; docs/own-city.md)")
    demand.add_argument("--od", type=Path, help="hourly OD matrix: hour, origin_zone, dest_zone, trips")
    demand.add_argument(
        "--gravity", type=positive_float, metavar="TRIPS_PER_DAY", help="synthetic demand: the gravity model"
    )
    n.add_argument("--dates", help="with --od or --gravity: the days to draw (D1,D2,... or FIRST..LAST)")
    n.add_argument("--seed", type=nonnegative_int, default=0, help="with --od or --gravity: seed of the draws")
    n.add_argument(
        "--link-times",
        type=Path,
        help="link times: edge, seconds[, hour] (default: free flow measured in SUMO, docs/own-city.md)",
    )
    n.add_argument(
        "--workers", type=positive_int, default=None, help="parallel SUMO runs measuring free flow (default: all cores)"
    )
    n.add_argument("--description", default="", help="one line for listings and reports")
    return n


def new_scenario(args: argparse.Namespace, argv: list[str]) -> Path:
    """Check every input, then write the scenario folder atomically; returns it."""
    home = own_scenarios_dir()
    folder = home / args.name
    existing = next((f for f in (folder, scenario_folder(args.name)) if f.exists()), None)
    if existing is not None:
        raise UsageError(f"NAME: scenario {args.name} exists ({existing}); choose another name or remove it")
    if (args.od or args.gravity) and not args.dates:
        raise UsageError("--dates: --od and --gravity draw trips for given days (D1,D2,... or FIRST..LAST)")
    dates = parse_dates(args.dates) if args.dates else []
    home.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{args.name}-", dir=home))
    try:
        inputs: dict[str, dict] = {}
        net_name = _net(args.net, staging, inputs)
        net_file = resolve_file(net_name, staging)
        shutil.copy(TAXI_VTYPES, staging / "vtypes.add.xml")
        if args.link_times:
            link_times = _copy(args.link_times, staging, "link times", inputs)
        else:
            link_times = _measure_link_times(net_file, staging, inputs, args.workers)
        net = load_sumo_network(net_file, staging / link_times)
        if args.zones:
            zones_name = _copy(args.zones, staging, "zones", inputs, SHAPEFILE_SIDECARS)
            id_field = args.zone_id_field
        else:
            zones_name, id_field = "zones.geojson", "id"
            (staging / zones_name).write_text(json.dumps(grid_zones(net.network, args.grid_zones)) + "\n")
            inputs["zones"] = {"file": zones_name, "made": f"square zones of {args.grid_zones:g} m"}
        zones = city_zone_map(net.network, staging / zones_name, id_field, net.junction_ids)
        trips_name = _demand(args, staging, inputs, net, zones, dates)
        per_date = _check_trips(staging / trips_name, net, zones)
        (staging / "scenario.toml").write_text(
            _scenario_toml(
                args, made_by(argv), net_name, link_times, zones_name, id_field, trips_name, net, zones.n_zones
            )
        )
        for entry in inputs.values():
            if "file" in entry:
                entry["sha256"] = sha256_of(resolve_file(entry["file"], staging))
        record = {"command": made_by(argv), "inputs": inputs, "trips": per_date}
        (staging / "inputs.json").write_text(json.dumps(record, indent=2) + "\n")
        usual_mode(staging).rename(folder)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    print(
        f"scenario {args.name}: {folder} ({net.network.n_nodes} nodes, {net.network.n_edges} taxi links, "
        f"{zones.n_zones} zones; {sum(per_date.values())} trips on {len(per_date)} day(s))"
    )
    return folder


def parse_dates(text: str) -> list[str]:
    """``D1,D2,...`` or ``FIRST..LAST`` (inclusive) as ISO dates."""
    try:
        if ".." in text:
            first, last = (dt.date.fromisoformat(p.strip()) for p in text.split(".."))
            return [(first + dt.timedelta(days=k)).isoformat() for k in range((last - first).days + 1)]
        return [dt.date.fromisoformat(p.strip()).isoformat() for p in text.split(",") if p.strip()]
    except ValueError:
        raise UsageError(f"--dates: not D1,D2,... or FIRST..LAST of YYYY-MM-DD dates: {text!r}") from None


def _net(net: str, staging: Path, inputs: dict) -> str:
    """The net as the scenario file names it: ``sumo:PATH`` as given, an OSM extract converted, a net copied."""
    if net.startswith(SUMO_HOME_PREFIX):
        if not resolve_file(net, staging).is_file():
            raise UsageError(f"--net: {net} is not a file of the installed SUMO ({resolve_file(net, staging)})")
        inputs["net"] = {"file": net}
        return net
    source = Path(net)
    if not source.is_file():
        raise UsageError(f"--net: no file {source}")
    if not source.name.lower().endswith(OSM_SUFFIXES):
        return _copy(source, staging, "net", inputs)
    out = staging / "city.net.xml"
    cmd = [sumo_binary("netconvert"), "--osm-files", str(source), "-o", str(out), *OSM_NETCONVERT_OPTIONS]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise UsageError(f"--net: netconvert could not convert {source}: {res.stderr.strip().splitlines()[-1:]}")
    inputs["osm"] = {"origin": str(source.resolve()), "sha256": sha256_of(source)}
    inputs["net"] = {"file": out.name, "made": "netconvert " + " ".join(OSM_NETCONVERT_OPTIONS)}
    return out.name


def _measure_link_times(net_file: Path, staging: Path, inputs: dict, workers: int | None) -> str:
    """Free-flow link times as SUMO drives the net (:mod:`ridepool_sumo.calibration.free_flow`)."""
    from ridepool_sumo.calibration.free_flow import measured_free_flow
    from ridepool_sumo.scenario.build import scenario_from_net

    log.info("measuring free-flow link times in SUMO (lone probes at the speed limits)")
    table = measured_free_flow(scenario_from_net(net_file, staging / "vtypes.add.xml"), workers)
    table.to_csv(staging / "link_times.csv", index=False)
    driven = int((table["traversals"] > 0).sum())
    inputs["link times"] = {
        "file": "link_times.csv",
        "made": f"SUMO probes at the speed limits, empty net: {int(table['traversals'].sum())} traversals, "
        f"{driven} of {len(table)} links driven (the rest: length / speed limit)",
    }
    return "link_times.csv"


def _copy(source: Path, staging: Path, what: str, inputs: dict, sidecars: tuple[str, ...] = ()) -> str:
    if not Path(source).is_file():
        raise UsageError(f"--{what.replace(' ', '-')}: no file {source}")
    shutil.copy(source, staging / source.name)
    for suffix in sidecars:
        if source.with_suffix(suffix).is_file():
            shutil.copy(source.with_suffix(suffix), staging / source.with_suffix(suffix).name)
    inputs[what] = {"file": source.name, "origin": str(Path(source).resolve())}
    return source.name


def _demand(args, staging: Path, inputs: dict, net, zones, dates: list[str]) -> str:
    if args.trips:
        return _copy(args.trips, staging, "trips", inputs)
    if args.od:
        od, made = read_od(args.od, zones), f"Poisson draws of the OD matrix {args.od.name}, seed {args.seed}"
        inputs["od"] = {"origin": str(args.od.resolve()), "sha256": sha256_of(args.od)}
    else:
        od = gravity_od(zones, zone_travel_times(TravelTimes(net.network).time_s, zones), args.gravity)
        made = f"gravity model, {args.gravity:g} trips a day, seed {args.seed}"
    trips_from_od(od, dates, args.seed).to_parquet(staging / "trips.parquet", index=False, compression="zstd")
    inputs["trips"] = {"file": "trips.parquet", "made": made}
    return "trips.parquet"


def _check_trips(path: Path, net, zones) -> dict[str, int]:
    """Every date's trips read as a run reads them (a bad row is one line now, not at the first run)."""
    dates = trip_dates(path) or ["any"]
    return {d: len(trip_requests(path, d if d != "any" else "2000-01-01", net.network, zones, net)) for d in dates}


def made_by(argv: list[str]) -> str:
    return "python -m ridepool_sumo.scenario " + shlex.join(argv)


def _scenario_toml(args, command, net_name, link_times, zones_name, id_field, trips_name, net, n_zones) -> str:
    description = args.description or f"{net.network.n_nodes} nodes / {net.network.n_edges} taxi links, {n_zones} zones"
    lines = [
        f"# Made by: {command}",
        "# Its inputs, their origins and checksums: inputs.json. Guide: docs/own-city.md",
        "",
        "[scenario]",
        f"name = {json.dumps(args.name)}",
        f"description = {json.dumps(description)}",
        "",
        "[network]",
        'source = "net"',
        f"net = {json.dumps(net_name)}",
        *([f"link_times = {json.dumps(link_times)}"] if link_times else []),
        "",
        "[zones]",
        f"file = {json.dumps(zones_name)}",
        f"id_field = {json.dumps(id_field)}",
        "",
        "[demand]",
        f"trips = {json.dumps(trips_name)}",
        "",
        "[sumo]",
        'vtypes = "vtypes.add.xml"',
        "step_length = 1.0",
        "# a vehicle standing 60 s on a junction is passed by its foes: on a real net with internal",
        "# links taxis otherwise lock each other on junctions for good (they never teleport)",
        'options = ["--ignore-junction-blocker", "60"]',
        "",
    ]
    return "\n".join(lines)
