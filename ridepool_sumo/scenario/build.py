"""SUMO scenario builds: ``sumo_scenarios/<name>/scenario.toml`` (see :mod:`.spec`) -> ``build/``.

``python -m ridepool_sumo.scenario build manhattan`` writes the plain-XML nodes and edges of the
road network (UTM 18N metres; one lane; length = the network's link length; speed = length /
daily-mean link time), runs netconvert, and writes a ``.sumocfg`` that opens in sumo-gui. The
build is keyed by a hash of its inputs (network data, netconvert options and version, the taxi
vType, the step) and is redone only when they change; the key is of what the
files say, not of their text, so that editing a comment or a description keeps every calibration
made for the build. SUMO edge ids are the network's edge ids, so a link is the same object in both
simulators. A derived scenario that keeps its parent's network build uses the parent's build folder
and the parent's committed calibrations (``sumo_scenarios/<parent>/calibration/``).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import subprocess
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from ridepool_sumo.calibration.keys import key_of
from ridepool_sumo.data.roads import DAY_TYPES, RoadNetwork, load_road_network
from ridepool_sumo.data.sumo_net import load_sumo_network
from ridepool_sumo.errors import UsageError
from ridepool_sumo.paths import SCENARIOS_DIR, data_file, resolve_data_dir, sha256_of
from ridepool_sumo.scenario.closures import closed_edges, with_closures
from ridepool_sumo.scenario.spec import BackgroundSpec, ClosureSpec, ScenarioSpec, read_closures, read_spec
from ridepool_sumo.sumo_io.binaries import sumo_binary

log = logging.getLogger(__name__)
_BUILD_FORMAT = "scenario-v1"


@dataclass(eq=False)
class SumoScenario:
    """A built scenario: the SUMO net and the RoadNetwork it was made from, edge for edge."""

    name: str
    net_file: Path
    vtype_file: Path
    network: RoadNetwork
    sumo_edge_ids: list[str]  # aligned with network edges
    step_length: float = 1.0
    build_key: str = ""  # hash of everything the net was built from (calibrations are keyed on it)
    build_inputs: dict[str, str] = field(default_factory=dict)  # what the key is of, by name (to say what changed)
    traffic: str = "imposed"
    background: BackgroundSpec | None = None
    closed_edges: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    mesosim: bool = False
    zone_of_node: np.ndarray | None = None  # TLC LocationID per node (the background OD model's zones)
    data_dir: Path | None = None  # the data directory it was built from
    calibration_root: Path | None = None  # where its calibrations are kept (committed for a shipped scenario)
    stop_lanes: np.ndarray | None = None  # per edge: the lane a taxi stops on (None: lane 0, one-lane nets)
    speed_limits_mps: np.ndarray | None = None  # a city's own limits (None: speeds come from the data's times)
    sumo_options: tuple[str, ...] = ()  # the scenario's own SUMO options (its [sumo] options)

    @property
    def build_dir(self) -> Path:
        return self.net_file.parent

    @property
    def calibration_home(self) -> Path:
        """``sumo_scenarios/<owner>/calibration/`` for a shipped scenario, else beside its net."""
        return self.calibration_root or self.build_dir

    @cached_property
    def planning_network(self) -> RoadNetwork:
        """The network the planner and SUMO's routing see: closed links take ``CLOSED_TIME_S``."""
        return with_closures(self.network, self.closed_edges)

    def stop_lane(self, edge: int) -> int:
        """The index of the lane a taxi stops on along network edge ``edge`` (its rightmost taxi lane)."""
        return 0 if self.stop_lanes is None else int(self.stop_lanes[edge])

    def stop_lane_id(self, edge: int) -> str:
        return f"{self.sumo_edge_ids[edge]}_{self.stop_lane(edge)}"

    def open_edge_mask(self) -> np.ndarray:
        mask = np.ones(self.network.n_edges, dtype=bool)
        mask[self.closed_edges] = False
        return mask

    def entry_edges(self, nodes: np.ndarray) -> np.ndarray:
        """Where vehicles starting at ``nodes`` are inserted: the node's incoming edges, longest
        first, the k-th vehicle at a node on the k-th edge (cycling), so that co-located vehicles
        do not compete for room on one edge."""
        net = self.network
        open_edges = np.flatnonzero(self.open_edge_mask())
        order = open_edges[np.lexsort((-net.length_m[open_edges], net.edge_to[open_edges]))]  # by node, longest first
        start = np.searchsorted(net.edge_to[order], np.arange(net.n_nodes))
        count = np.bincount(net.edge_to[open_edges], minlength=net.n_nodes)
        nodes = np.asarray(nodes, dtype=np.int64)
        if (count[nodes] == 0).any():
            raise ValueError(f"node {int(nodes[count[nodes] == 0][0])} has no incoming edge")
        rank = np.zeros(len(nodes), dtype=np.int64)
        seen: dict[int, int] = {}
        for i, n in enumerate(nodes.tolist()):
            rank[i] = seen.get(n, 0)
            seen[n] = rank[i] + 1
        return order[start[nodes] + rank % count[nodes]]

    def turns(self) -> set[tuple[int, int]]:
        """The net's connections as (from edge, to edge) pairs of network edge indices."""
        import sumolib

        index = {e: k for k, e in enumerate(self.sumo_edge_ids)}
        net = sumolib.net.readNet(str(self.net_file))
        return {
            (index[e.getID()], index[o.getID()])
            for e in net.getEdges()
            if e.getID() in index
            for o in e.getOutgoing()
            if o.getID() in index
        }


def with_traffic_factors(scenario: SumoScenario, factor: float, by_hour: dict[int, float]) -> SumoScenario:
    """The scenario with its background volumes scaled by a run's what-if factors (on top of its own)."""
    if factor == 1.0 and not by_hour:
        return scenario
    bg = scenario.background
    hours = {h: bg.factor_by_hour.get(h, 1.0) * by_hour.get(h, 1.0) for h in set(bg.factor_by_hour) | set(by_hour)}
    return dataclasses.replace(
        scenario, background=dataclasses.replace(bg, factor=bg.factor * factor, factor_by_hour=hours)
    )


def _netconvert_version() -> str:
    res = subprocess.run([sumo_binary("netconvert"), "--version"], capture_output=True, text=True)
    return res.stdout.splitlines()[0] if res.stdout else "unknown"


def write_plain_xml(network: RoadNetwork, nodes_file: Path, edges_file: Path) -> None:
    with open(nodes_file, "w", encoding="utf-8") as fh:
        fh.write("<nodes>\n")
        for i in range(network.n_nodes):
            fh.write(f'    <node id="{network.node_id[i]}" x="{network.x_m[i]:.3f}" y="{network.y_m[i]:.3f}"/>\n')
        fh.write("</nodes>\n")
    speed = network.length_m / network.time_s
    with open(edges_file, "w", encoding="utf-8") as fh:
        fh.write("<edges>\n")
        for k in range(network.n_edges):
            fh.write(
                f'    <edge id="{network.edge_id[k]}" from="{network.node_id[network.edge_from[k]]}" '
                f'to="{network.node_id[network.edge_to[k]]}" numLanes="1" speed="{speed[k]:.4f}" length="{network.length_m[k]:.3f}"/>\n'
            )
        fh.write("</edges>\n")


def build_scenario(
    name: str, data_dir: str | Path | None = None, force: bool = False, closures: Path | None = None
) -> SumoScenario:
    """Build (or reuse) the scenario's build folder and return the scenario; ``closures``: a run's
    what-if closure file (``--closures``), closed on top of the scenario's own."""
    spec = read_spec(name, SCENARIOS_DIR)
    extra = read_closures(closures, "--closures") if closures is not None else ClosureSpec()
    owner = spec.home
    root = resolve_data_dir(data_dir)
    if spec.city is not None:
        return _city_scenario(spec, extra, closures, root)
    inputs = [data_file(root, f) for f in ("manhattan/points.csv", "manhattan/edges.csv", DAY_TYPES[spec.day_type])]
    options = list(spec.netconvert_options)
    build_inputs = {
        "build format": _BUILD_FORMAT,
        **{f"data file {f.relative_to(root)}": sha256_of(f)[:16] for f in inputs},
        "day type": spec.day_type,
        "netconvert options": json.dumps(options),
        "netconvert": _netconvert_version(),
        "taxi vTypes file": sha256_of(spec.vtype_file)[:16],
        "step length": str(spec.step_length),
        "mesosim": str(spec.mesosim),
        **({"sumo options": json.dumps(list(spec.sumo_options))} if spec.sumo_options else {}),
    }
    key = key_of(build_inputs)
    build = owner / "build"
    stamp = build / "build.json"
    net_file = build / f"{spec.build_owner}.net.xml"
    network = load_road_network(root, spec.day_type)
    if force or not stamp.is_file() or json.loads(stamp.read_text()).get("key") != key or not net_file.is_file():
        build.mkdir(exist_ok=True)
        log.info("building SUMO scenario %s (inputs changed)", spec.build_owner)
        stem = build / spec.build_owner
        write_plain_xml(network, stem.with_suffix(".nod.xml"), stem.with_suffix(".edg.xml"))
        cmd = [
            sumo_binary("netconvert"),
            "-n",
            str(stem.with_suffix(".nod.xml")),
            "-e",
            str(stem.with_suffix(".edg.xml")),
            "-o",
            str(net_file),
            *options,
        ]
        res = subprocess.run(cmd, capture_output=True, text=True)
        if res.returncode != 0:
            raise RuntimeError(f"netconvert failed ({res.returncode}): {res.stderr[-2000:]}")
        _write_sumocfg(spec, net_file)
        stamp.write_text(
            json.dumps({"key": key, "netconvert": _netconvert_version(), "options": options}, indent=2) + "\n"
        )
    zone_of_node = None
    if spec.closures.zone_ids or extra.zone_ids or spec.traffic == "background":
        from ridepool_sumo.data.zones import build_zone_map

        zones = build_zone_map(network, root)
        zone_of_node = zones.location_id[zones.node_zone]
    return SumoScenario(
        name=name,
        net_file=net_file,
        vtype_file=spec.vtype_file,
        network=network,
        sumo_edge_ids=[str(e) for e in network.edge_id],
        step_length=spec.step_length,
        build_key=key,
        build_inputs=build_inputs,
        calibration_root=owner / "calibration",
        traffic=spec.traffic,
        background=spec.background,
        closed_edges=closed_edges(
            [(spec.closures, str(spec.file)), (extra, f"--closures {closures}")], network, zone_of_node
        ),
        mesosim=spec.mesosim,
        zone_of_node=zone_of_node,
        data_dir=root,
        sumo_options=spec.sumo_options,
    )


def _write_sumocfg(spec: ScenarioSpec, net_file: Path) -> None:
    """A ``.sumocfg`` beside the build that opens the scenario in sumo-gui."""
    build = spec.home / "build"
    net = net_file.name if net_file.parent == build else str(net_file)
    (build / f"{spec.build_owner}.sumocfg").write_text(
        "<configuration>\n"
        f'    <input><net-file value="{net}"/><additional-files value="{spec.vtype_file.resolve()}"/></input>\n'
        f'    <time><step-length value="{spec.step_length}"/></time>\n'
        "</configuration>\n"
    )


def _city_scenario(spec: ScenarioSpec, extra: ClosureSpec, closures: Path | None, root: Path) -> SumoScenario:
    """A city's scenario: SUMO drives its own net file (no build but the ``.sumocfg``); the
    network is the net's taxi network (:mod:`ridepool_sumo.data.sumo_net`)."""
    city = spec.city
    if spec.traffic == "background":
        raise UsageError(
            f"{spec.file}: [traffic] mode = background draws its trips from Manhattan's OD model (TLC zones, bridge and tunnel portals); "
            "a city runs imposed (its link times, or free flow)"
        )
    net = load_sumo_network(city.net_file, city.link_times)
    build_inputs = {
        "build format": _BUILD_FORMAT,
        "net file": sha256_of(city.net_file)[:16],
        **({"link times file": sha256_of(city.link_times)[:16]} if city.link_times else {}),
        "sumo": _netconvert_version(),
        "taxi vTypes file": sha256_of(spec.vtype_file)[:16],
        "step length": str(spec.step_length),
        "mesosim": str(spec.mesosim),
        **({"sumo options": json.dumps(list(spec.sumo_options))} if spec.sumo_options else {}),
    }
    owner = spec.home
    (owner / "build").mkdir(exist_ok=True)
    _write_sumocfg(spec, city.net_file)
    zone_of_node = None
    if spec.closures.zone_ids or extra.zone_ids:
        from ridepool_sumo.data.zone_file import city_zone_map

        zones = city_zone_map(net.network, city.zones_file, city.zone_id_field, net.junction_ids)
        zone_of_node = zones.location_id[zones.node_zone]
    return SumoScenario(
        name=spec.name,
        net_file=city.net_file,
        vtype_file=spec.vtype_file,
        network=net.network,
        sumo_edge_ids=net.sumo_edge_ids,
        step_length=spec.step_length,
        build_key=key_of(build_inputs),
        build_inputs=build_inputs,
        calibration_root=owner / "calibration",
        closed_edges=closed_edges(
            [(spec.closures, str(spec.file)), (extra, f"--closures {closures}")], net.network, zone_of_node
        ),
        mesosim=spec.mesosim,
        zone_of_node=zone_of_node,
        data_dir=root,
        stop_lanes=net.stop_lanes,
        speed_limits_mps=net.speed_limits_mps,
        sumo_options=spec.sumo_options,
    )


def scenario_from_net(net_file: Path, vtype_file: Path, step_length: float = 1.0) -> SumoScenario:
    """A scenario from any SUMO net outside ``sumo_scenarios/`` (e.g. a netgenerate grid for tests):
    its taxi network (:mod:`ridepool_sumo.data.sumo_net`), free-flow link times."""
    net = load_sumo_network(Path(net_file))
    build_inputs = {
        "net file": sha256_of(Path(net_file))[:16],
        "taxi vTypes file": sha256_of(Path(vtype_file))[:16],
        "step length": str(step_length),
    }
    return SumoScenario(
        Path(net_file).stem,
        Path(net_file),
        Path(vtype_file),
        net.network,
        net.sumo_edge_ids,
        step_length,
        key_of(build_inputs),
        build_inputs,
        stop_lanes=net.stop_lanes,
        speed_limits_mps=net.speed_limits_mps,
    )
