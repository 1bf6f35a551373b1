"""Small real inputs for tests: random strongly connected road graphs and their travel times."""

from __future__ import annotations

import dataclasses
import xml.etree.ElementTree as ET
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd

from ridepool_sumo.calibration.store import ensure_calibration
from ridepool_sumo.core.insertion import Candidates, InsertionSearch
from ridepool_sumo.core.params import ServiceParams
from ridepool_sumo.data.roads import HOURLY_COLUMN_OFFSET, RoadNetwork
from ridepool_sumo.learning.td import TDConfig, ValueTable
from ridepool_sumo.network import TravelTimes
from ridepool_sumo.paths import PROJECT_ROOT
from ridepool_sumo.policies import make_policy
from ridepool_sumo.scenario.closures import closed_edges
from ridepool_sumo.scenario.spec import BackgroundSpec, ClosureSpec
from ridepool_sumo.sim.controller import Controller
from ridepool_sumo.sim.static_backend import StaticBackend
from ridepool_sumo.sim.sumo.backend import SumoBackend
from ridepool_sumo.sumo_io.outputs import read_stopinfo


def random_network(n_nodes: int, seed: int, extra_edges: int | None = None, extent_m: float = 3000.0) -> RoadNetwork:
    """A strongly connected random directed graph: a ring through all nodes plus random chords."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(0, extent_m, n_nodes)
    y = rng.uniform(0, extent_m, n_nodes)
    perm = rng.permutation(n_nodes)
    pairs = {(int(perm[k]), int(perm[(k + 1) % n_nodes])) for k in range(n_nodes)}
    for _ in range(extra_edges if extra_edges is not None else 2 * n_nodes):
        u, v = (int(a) for a in rng.integers(0, n_nodes, 2))
        if u != v:
            pairs.add((u, v))
    pairs = sorted(pairs)
    e_from = np.array([p[0] for p in pairs], dtype=np.int32)
    e_to = np.array([p[1] for p in pairs], dtype=np.int32)
    length = np.maximum(1.0, np.hypot(x[e_from] - x[e_to], y[e_from] - y[e_to]))
    time = np.round(length / rng.uniform(5, 12, len(pairs)), 1) + 1.0
    return RoadNetwork(
        node_id=np.arange(1, n_nodes + 1),
        lat=40.75 + y / 111_000,
        lon=-73.98 + x / 84_000,
        x_m=x,
        y_m=y,
        edge_id=np.arange(1, len(pairs) + 1),
        edge_from=e_from,
        edge_to=e_to,
        length_m=length,
        time_s=time,
        hourly_by_column_s=np.repeat(time[:, None], 24, axis=1),
    )


def random_travel_times(n_nodes: int, seed: int, extent_m: float = 3000.0) -> TravelTimes:
    return TravelTimes(random_network(n_nodes, seed, extent_m=extent_m), use_cache=False)


def straight_pair(grid) -> tuple[str, str, str]:
    """Three consecutive links of the grid going straight: e1 -> e2 -> e3."""
    net = grid.network
    ids = grid.sumo_edge_ids
    for a in range(net.n_edges):
        for b in np.flatnonzero(net.edge_from == net.edge_to[a]):
            for c in np.flatnonzero(net.edge_from == net.edge_to[b]):

                def straight(p, q):
                    return np.isclose(
                        net.x_m[net.edge_from[p]] - net.x_m[net.edge_to[p]],
                        net.x_m[net.edge_from[q]] - net.x_m[net.edge_to[q]],
                    )

                if (
                    straight(a, b)
                    and straight(b, c)
                    and net.edge_to[c] != net.edge_from[a]
                    and net.edge_to[b] != net.edge_from[a]
                ):
                    return ids[a], ids[int(b)], ids[int(c)]
    raise AssertionError("the grid has no three straight links")


def parse_stopinfo(path: Path) -> pd.DataFrame:
    """SUMO's stop output (read by :func:`~ridepool_sumo.sumo_io.outputs.read_stopinfo`) as the acts
    it performed: one row per act a stop lists and for which it (un)loaded someone."""
    rows = []
    for stop in read_stopinfo(path).itertuples():
        for act in stop.act_type.split(","):
            parts = act.split()
            if parts and ((parts[0] == "pickup" and stop.loaded) or (parts[0] == "dropOff" and stop.unloaded)):
                rows.append(
                    {
                        "vehicle": int(stop.id[1:]),
                        "kind": "pickup" if parts[0] == "pickup" else "dropoff",
                        "request_id": int(parts[1][1:]),
                        "started": stop.started,
                        "aboard_after": stop.initial + stop.loaded - stop.unloaded,
                    }
                )
    return pd.DataFrame(rows)


def write_tripinfo(run: Path, trips: list[tuple[str, float, float, str]]) -> None:
    """``trips``: (id, depart, duration, vaporized); duration < 0: not arrived."""
    lines = [
        f'    <tripinfo id="{i}" depart="{d:.2f}" arrival="{d + t if t >= 0 else -1:.2f}" duration="{t:.2f}"'
        + (f' vaporized="{v}"' if v else "")
        + "/>"
        for i, d, t, v in trips
    ]
    (run / "sumo").mkdir(parents=True)
    (run / "sumo" / "tripinfo.xml").write_text("<tripinfos>\n" + "\n".join(lines) + "\n</tripinfos>\n")


def tiny_run_tables() -> dict[str, pd.DataFrame]:
    """Two vehicles, four requests (see the KPI test)."""
    nan = np.nan
    requests = pd.DataFrame(
        {
            "request_id": [1, 2, 3, 4],
            "status": ["served", "served", "rejected", "served"],
            "t_submit_s": [0.0, 10.0, 20.0, 5.0],
            "t_assign_s": [30.0, 30.0, nan, 30.0],
            "t_pickup_s": [100.0, 200.0, nan, 50.0],
            "t_dropoff_s": [700.0, 500.0, nan, 150.0],
            "direct_s": [500.0, 250.0, 300.0, 100.0],
            "latest_pickup_s": [600.0, 610.0, 620.0, 605.0],
            "latest_dropoff_s": [650.0, 2000.0, 2000.0, 2000.0],
        }
    )
    legs = pd.DataFrame(
        {
            "vehicle": [0, 0, 0, 0, 1, 1],
            "t_depart_s": [0.0, 150.0, 260.0, 560.0, 0.0, 110.0],
            "t_arrive_s": [100.0, 200.0, 500.0, 700.0, 50.0, 150.0],
            "load": [0, 1, 2, 1, 0, 1],
            "dist_m": [1000.0, 500.0, 2000.0, 1000.0, 400.0, 600.0],
            "relocation": [False] * 6,
        }
    )
    stops = pd.DataFrame(
        {
            "vehicle": [1, 0, 1, 0, 0, 0],
            "t_s": [50.0, 100.0, 150.0, 200.0, 500.0, 700.0],
            "kind": ["pickup", "pickup", "dropoff", "pickup", "dropoff", "dropoff"],
            "request_id": [4, 1, 4, 2, 2, 1],
            "load_after": [1, 1, 0, 2, 1, 0],
        }
    )
    positions = pd.DataFrame(
        {"t_s": [0.0, 0.0], "vehicle": [0, 1], "node": [0, 0], "zone": [0, 0], "load": [0, 0], "n_stops": [0, 0]}
    )
    assignments = pd.DataFrame({"t_s": [], "vehicle": [], "end_node_after": [], "end_time_after_s": []})
    return {"requests": requests, "legs": legs, "stops": stops, "positions": positions, "assignments": assignments}


def one_node_zones(n: int) -> SimpleNamespace:
    """Zone z = node z: every draw inside a zone is that node, so outcomes are exact."""
    return SimpleNamespace(
        n_zones=n, node_zone=np.arange(n, dtype=np.int32), zone_nodes=[np.array([z]) for z in range(n)]
    )


def value_table(row: list[float]) -> ValueTable:
    values = np.tile(np.asarray(row, float), (288, 1))
    return ValueTable(values, np.ones_like(values, dtype=np.int64), TDConfig())


def search_of(travel) -> InsertionSearch:
    params = ServiceParams()
    return InsertionSearch(travel, params.dwell_base_s, params.dwell_per_passenger_s)


def candidates(**cols) -> Candidates:
    n = len(next(iter(cols.values())))
    base = dict(
        vehicle=np.arange(n, dtype=np.int32),
        pickup_pos=np.zeros(n, np.int32),
        dropoff_pos=np.zeros(n, np.int32),
        cost_before=np.zeros(n),
        cost_after=np.full(n, 100.0),
        end_node_before=np.zeros(n, np.int32),
        end_time_before=np.zeros(n),
        end_node_after=np.zeros(n, np.int32),
        end_time_after=np.full(n, 600.0),
    )
    base.update({k: np.asarray(v) for k, v in cols.items()})
    return Candidates(**base)


def nm_rl_with(values: np.ndarray, node_zone: np.ndarray):
    table = ValueTable(values, np.ones_like(values, dtype=np.int64), TDConfig())
    return make_policy("nm-rl", ServiceParams(), values=table, node_zone=node_zone)


def random_requests(rng: np.random.Generator, n_nodes: int, n: int, horizon_s: float) -> pd.DataFrame:
    """``n`` requests submitted uniformly over ``[0, horizon_s)``, each between two distinct random nodes."""
    t_submit = np.sort(rng.uniform(0, horizon_s, n))
    origins = rng.integers(0, n_nodes, n)
    return requests_frame(t_submit, origins, (origins + rng.integers(1, n_nodes, n)) % n_nodes)


def requests_frame(t_submit, origins, dests) -> pd.DataFrame:
    n = len(t_submit)
    return pd.DataFrame(
        {
            "request_id": np.arange(n),
            "t_submit_s": np.asarray(t_submit, float),
            "origin_node": np.asarray(origins),
            "dest_node": np.asarray(dests),
            "origin_zone": np.zeros(n, int),
            "dest_zone": np.zeros(n, int),
            "date": ["2024-02-22"] * n,
        }
    )


def line_network(hop_s: float, n: int = 4, hourly_hop_s: dict[int, float] | None = None) -> RoadNetwork:
    """Nodes 0..n-1 on a line, links both ways, ``hop_s`` per link (per clock hour if given)."""
    pairs = [(i, i + 1) for i in range(n - 1)] + [(i + 1, i) for i in range(n - 1)]
    e_from = np.array([p[0] for p in pairs], dtype=np.int32)
    e_to = np.array([p[1] for p in pairs], dtype=np.int32)
    hourly = np.full((len(pairs), 24), hop_s)
    for hour, value in (hourly_hop_s or {}).items():
        hourly[:, (hour - HOURLY_COLUMN_OFFSET) % 24] = value
    return RoadNetwork(
        node_id=np.arange(1, n + 1),
        lat=np.full(n, 40.75),
        lon=-73.98 + np.arange(n) * 1e-3,
        x_m=np.arange(n) * 500.0,
        y_m=np.zeros(n),
        edge_id=np.arange(1, len(pairs) + 1),
        edge_from=e_from,
        edge_to=e_to,
        length_m=np.full(len(pairs), 500.0),
        time_s=np.full(len(pairs), hop_s),
        hourly_by_column_s=hourly,
    )


BACKGROUND_VTYPES = PROJECT_ROOT / "sumo_scenarios" / "manhattan-background" / "background.add.xml"


def run(grid, backend_name, requests, initial, end, out_dir, params=ServiceParams()):
    tt = TravelTimes(grid.network, use_cache=False)
    if backend_name == "static":
        backend = StaticBackend(tt, params)
    else:
        backend = SumoBackend(grid, tt, params, out_dir, plan_times="sumo", refresh_s=300.0)
    ctl = Controller(backend, make_policy("myopic", params), tt, params, np.zeros(grid.network.n_nodes, np.int32))
    return ctl.run(requests, np.asarray(initial), 0.0, end, progress=False).tables


def dense_demand(grid, n=45, horizon=900.0, seed=3):
    rng = np.random.default_rng(seed)
    n_nodes = grid.network.n_nodes
    o = rng.integers(0, n_nodes, n)
    d = (o + rng.integers(1, n_nodes, n)) % n_nodes
    return requests_frame(np.sort(rng.uniform(0, horizon, n)), o, d), rng.integers(0, n_nodes, 3)


def png_content(path: Path) -> tuple[int, int, int, int]:
    """A PNG as (height, width, coloured pixels, distinct colours among them): frames,
    ticks and text are grey, the data matplotlib draws is coloured."""
    import matplotlib.image

    image = matplotlib.image.imread(path)[..., :3]
    pixels = image.reshape(-1, 3)
    coloured = pixels[np.ptp(pixels, axis=1) > 0.15]
    colours, counts = np.unique(np.round(coloured, 1), axis=0, return_counts=True)
    return image.shape[0], image.shape[1], len(coloured), int((counts >= 20).sum())


def assert_drawn_png(path: Path, min_colours: int = 2) -> None:
    """The figure decodes, and data is drawn on it in colour (not blank, not empty axes)."""
    h, w, coloured, colours = png_content(path)
    assert h >= 200 and w >= 200, (path, h, w)
    assert coloured >= 100 and colours >= min_colours, (path, coloured, colours)  # a marker is ~130 pixels


SVG = "{http://www.w3.org/2000/svg}"
DATA_ARTISTS = (
    "line2d",
    "PathCollection",
    "PatchCollection",
    "PolyCollection",
    "LineCollection",
    "QuadMesh",
    "FillBetween",
    "image",
)


def svg_data_artists(path: Path) -> list[int]:
    """Per axes of a matplotlib SVG, how many data artists it draws: lines, collections, images,
    and the patches between the axes' background (its first) and its four spines (its last)."""
    counts = []
    for axes in ET.parse(path).getroot().iter(f"{SVG}g"):
        if not axes.get("id", "").startswith("axes_"):
            continue
        children = [c.get("id", "") for c in axes if c.tag == f"{SVG}g"]
        patches = [c for c in children if c.startswith("patch_")]
        counts.append(sum(c.startswith(DATA_ARTISTS) for c in children) + max(0, len(patches) - 5))
    return counts


def background_grid(grid, slowdowns: dict[int, float] | None = None, closed: tuple[int, ...] = ()):
    """The grid with background traffic; the data's hour h takes
    ``slowdowns[h]`` x the free-flow link times (which the background volumes follow)."""
    net = grid.network
    hourly = np.repeat(net.time_s[:, None], 24, axis=1)
    for hour, slowdown in (slowdowns or {}).items():
        hourly[:, net.column_of(hour)] *= slowdown
    network = dataclasses.replace(net, hourly_by_column_s=hourly)
    closed_idx = (
        closed_edges([(ClosureSpec(edge_ids=closed), "test")], network, None) if closed else np.zeros(0, np.int64)
    )
    scenario = dataclasses.replace(
        grid,
        network=network,
        traffic="background",
        background=BackgroundSpec(vtype_file=BACKGROUND_VTYPES),
        closed_edges=closed_idx,
    )
    return scenario


def calibrated(scenario):
    """The scenario with the speeds a background run drives at calibrated (every clock hour's where
    the hours differ), as ``scenario calibrate`` would store them: a run never calibrates."""
    from ridepool_sumo.traffic.world import free_flow_hour

    ensure_calibration(scenario, hourly=free_flow_hour(scenario) is not None)
    return scenario
