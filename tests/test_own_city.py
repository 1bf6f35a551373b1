"""A city brought as files: the readers by hand on a generated net, and the whole path (scenario
new, learn, static and SUMO runs) on a small signalised city with sidewalks."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ridepool_sumo.data.od_demand import DAY_PROFILE, gravity_od, trips_from_od
from ridepool_sumo.data.sumo_net import load_sumo_network
from ridepool_sumo.data.trip_file import trip_requests
from ridepool_sumo.data.zone_file import city_zone_map, grid_zones
from ridepool_sumo.errors import DataError
from ridepool_sumo.paths import sha256_of
from ridepool_sumo.sumo_io.binaries import sumo_binary


def city_net(path: Path) -> Path:
    """5 x 5 junctions, 200 m blocks, two lanes each way beside a sidewalk (lane 0), signals."""
    cmd = [sumo_binary("netgenerate"), "--grid", "--grid.number", "5", "--grid.length", "200"]
    cmd += [
        "--default.lanenumber",
        "2",
        "--sidewalks.guess",
        "--tls.guess",
        "--default.speed",
        "13.89",
        "-o",
        str(path),
    ]
    subprocess.run(cmd, check=True, capture_output=True)
    return path


@pytest.fixture(scope="module")
def city(tmp_path_factory):
    folder = tmp_path_factory.mktemp("city")
    net = load_sumo_network(city_net(folder / "city.net.xml"))
    zones_file = folder / "zones.geojson"
    doc = grid_zones(net.network, 400.0)
    for feature, name in zip(doc["features"], "ABCDEFGHI"):
        feature["properties"] = {"name": name}  # text ids
    zones_file.write_text(json.dumps(doc))
    return folder, net, city_zone_map(net.network, zones_file, "name", net.junction_ids)


def test_the_taxi_network_of_a_net_with_sidewalks(city):
    _, net, zones = city
    network = net.network
    assert network.n_nodes == 25 and network.n_edges == 80  # every road edge both ways; no walking areas
    assert (net.stop_lanes == 1).all(), "lane 0 is the sidewalk: taxis stop on lane 1"
    assert np.allclose(network.time_s, np.maximum(1.0, network.length_m / 13.89))
    assert zones.name == sorted(zones.name) and zones.n_zones == 9
    assert (zones.node_status != "outside_nearest").all()


def trips_csv(path: Path, rows: list[dict]) -> Path:
    pd.DataFrame(rows).to_csv(path, index=False)
    return path


def test_every_way_of_placing_a_trip_lands_on_the_node_it_names(city):
    folder, net, zones = city
    network = net.network
    a, b = 3, 17
    edge = int(np.flatnonzero(network.edge_to == b)[0])
    rows = [
        {"time": "2025-01-01 08:15:00", "origin_node": net.junction_ids[a], "dest_node": net.junction_ids[b]},
        {"time": "2025-01-02 09:00:30", "origin_node": net.junction_ids[b], "dest_node": net.junction_ids[a]},
    ]
    requests = trip_requests(trips_csv(folder / "nodes.csv", rows), "2025-01-02", network, zones, net)
    assert requests["t_submit_s"].tolist() == [9 * 3600 + 30] and requests["date"].tolist() == ["2025-01-02"]
    assert requests["origin_node"].tolist() == [b] and requests["dest_node"].tolist() == [a]
    undated = [{**rows[0], "time": "08:15"}, {**rows[1], "time": 32430}]
    requests = trip_requests(trips_csv(folder / "undated.csv", undated), "2030-05-05", network, zones, net)
    assert requests["t_submit_s"].tolist() == [8 * 3600 + 15 * 60, 9 * 3600 + 30], "one day for every date"
    assert requests["origin_node"].tolist() == [a, b] and requests["dest_node"].tolist() == [b, a]
    by_edge = [{"time": 60, "origin_edge": net.sumo_edge_ids[edge], "dest_edge": net.sumo_edge_ids[0]}]
    got = trip_requests(trips_csv(folder / "edges.csv", by_edge), "2025-01-01", network, zones, net)
    assert got["origin_node"].tolist() == [b] and got["dest_node"].tolist() == [int(network.edge_to[0])]
    near = {"origin_lon": network.lon[a] + 1e-4, "origin_lat": network.lat[a], "dest_lon": network.lon[b]}
    got = trip_requests(
        trips_csv(folder / "coords.csv", [{"time": 0, **near, "dest_lat": network.lat[b] - 1e-4}]),
        "2025-01-01",
        network,
        zones,
        net,
    )
    assert got["origin_node"].tolist() == [a] and got["dest_node"].tolist() == [b]
    zone_rows = [{"time": 10 * k, "origin_zone": "A", "dest_zone": "I"} for k in range(50)]
    got = trip_requests(trips_csv(folder / "zones.csv", zone_rows), "2025-01-01", network, zones, net, seed=4)
    assert (zones.node_zone[got["origin_node"]] == zones.name.index("A")).all()
    assert (got["dest_zone"] == zones.name.index("I")).all()
    again = trip_requests(folder / "zones.csv", "2025-01-01", network, zones, net, seed=4)
    assert got["origin_node"].tolist() == again["origin_node"].tolist(), "seeded"


@pytest.mark.parametrize(
    "change, message",
    [
        ({"time": "25:00"}, "row 3, column 'time'"),
        ({"origin_node": "nowhere"}, "row 3, column 'origin_node': 'nowhere' is not a node"),
        ({"date": None}, "row 3, column 'time': no date, while other trips have dates"),
    ],
)
def test_a_bad_trip_is_named_by_row_and_column(city, change, message):
    folder, net, zones = city
    good = {"date": "2025-01-01", "time": "07:00", "origin_node": net.junction_ids[0], "dest_node": net.junction_ids[1]}
    path = trips_csv(folder / "bad.csv", [good, {**good, **change}])
    with pytest.raises(DataError, match=message):
        trip_requests(path, "2025-01-01", net.network, zones, net)


def test_a_trip_far_from_every_node_is_refused(city):
    folder, net, zones = city
    row = {
        "time": 0,
        "origin_lon": 0.0,
        "origin_lat": 0.0,
        "dest_lon": net.network.lon[1],
        "dest_lat": net.network.lat[1],
    }
    with pytest.raises(DataError, match=r"row 2, column 'origin_lon': \(0.0, 0.0\) lies \d+ m from the nearest node"):
        trip_requests(trips_csv(folder / "far.csv", [row]), "2025-01-01", net.network, zones, net)


def test_link_times_by_hour_and_for_every_hour(city, tmp_path):
    folder, net, _ = city
    ids = net.sumo_edge_ids
    pd.DataFrame({"edge": [ids[0], ids[1]], "hour": [8, 9], "seconds": [40.0, 50.0]}).to_csv(tmp_path / "h.csv")
    hourly = load_sumo_network(folder / "city.net.xml", tmp_path / "h.csv").network
    assert hourly.hourly_time_s(8)[0] == 40.0 and hourly.hourly_time_s(9)[1] == 50.0
    assert hourly.hourly_time_s(9)[0] == pytest.approx(hourly.length_m[0] / 13.89)
    pd.DataFrame({"edge": [ids[2]], "seconds": [33.0]}).to_csv(tmp_path / "all.csv", index=False)
    every = load_sumo_network(folder / "city.net.xml", tmp_path / "all.csv").network
    assert all(every.hourly_time_s(h)[2] == 33.0 for h in range(24))
    pd.DataFrame({"edge": [ids[2]], "hour": [24], "seconds": [33.0]}).to_csv(tmp_path / "bad.csv", index=False)
    with pytest.raises(DataError, match=r"row 2, column 'hour'"):
        load_sumo_network(folder / "city.net.xml", tmp_path / "bad.csv")


def test_the_gravity_model_by_hand_and_its_poisson_draws(city):
    _, net, zones = city
    times = np.array([[100.0 * abs(i - j) for j in range(zones.n_zones)] for i in range(zones.n_zones)])
    od = gravity_od(zones, times, 24_000.0)
    assert od["trips"].sum() == pytest.approx(24_000.0)
    mass = np.array([len(n) for n in zones.zone_nodes], dtype=float)
    hour8 = od[od["hour"] == 8].set_index(["origin_zone", "dest_zone"])["trips"]
    ratio = hour8[("A", "B")] / hour8[("A", "C")]  # m_B e^{-100/600} / (m_C e^{-200/600})
    assert ratio == pytest.approx(mass[1] * np.exp(-100 / 600) / (mass[2] * np.exp(-200 / 600)))
    assert hour8.sum() == pytest.approx(24_000.0 * DAY_PROFILE[8] / DAY_PROFILE.sum())
    trips = trips_from_od(od, ["2025-01-01", "2025-01-02"], seed=3)
    day = trips[trips["date"] == "2025-01-01"]
    assert abs(len(day) - 24_000) < 5 * np.sqrt(24_000)
    per_hour = np.bincount(day["time"] // 3600, minlength=24)
    assert np.all(np.abs(per_hour - 24_000 * DAY_PROFILE / 100) < 5 * np.sqrt(24_000 * DAY_PROFILE / 100))
    assert trips.equals(trips_from_od(od, ["2025-01-01", "2025-01-02"], seed=3))


def test_the_whole_path_new_learn_run_static_and_sumo(city, tmp_path, monkeypatch, capsys):
    """Three files to a learned table and runs in both worlds; the scenario lives in
    ``$RIDEPOOL_SCENARIOS`` (outside the checkout)."""
    from ridepool_sumo.apps.learn import main as learn
    from ridepool_sumo.apps.run import main as run
    from ridepool_sumo.apps.scenario import main as scenario

    folder, net, _ = city
    monkeypatch.setenv("RIDEPOOL_SCENARIOS", str(tmp_path / "scenarios"))
    rng = np.random.default_rng(0)
    rows = [
        {"date": d, "time": int(t), "origin_node": net.junction_ids[a], "dest_node": net.junction_ids[b]}
        for d in ("2025-01-01", "2025-01-02", "2025-01-03")
        for t, a, b in zip(
            np.sort(rng.uniform(7 * 3600, 8 * 3600, 80)), rng.integers(0, 25, 80), rng.integers(0, 25, 80)
        )
    ]
    trips = trips_csv(folder / "trips.csv", rows)
    bad = trips_csv(folder / "trips-bad.csv", [*rows[:5], {**rows[5], "dest_node": "x"}])
    argv = ["new", "town", "--net", str(folder / "city.net.xml"), "--zones", str(folder / "zones.geojson")]
    argv += ["--zone-id-field", "name", "--workers", "1"]
    assert scenario([*argv, "--trips", str(bad)]) == 2
    assert "trips-bad.csv, row 7, column 'dest_node'" in capsys.readouterr().err
    assert not (tmp_path / "scenarios").exists() or not list((tmp_path / "scenarios").iterdir()), "nothing written"
    assert scenario([*argv, "--trips", str(trips)]) == 0
    home = tmp_path / "scenarios" / "town"
    record = json.loads((home / "inputs.json").read_text())
    assert record["inputs"]["trips"]["sha256"] == sha256_of(trips)
    measured = pd.read_csv(home / "link_times.csv")
    free = net.network.length_m / 13.89
    driven = measured["traversals"].to_numpy() > 0
    assert driven.mean() > 0.9 and (measured["seconds"].to_numpy()[driven] >= 0.95 * free[driven]).all()
    assert np.median(measured["seconds"].to_numpy()[driven] / free[driven]) > 1.05, "signals and turns cost time"

    values = home / "values" / "static-myopic-f40"
    assert learn(["--scenario", "town", "--fleet", "40", "--dates", "2025-01-01,2025-01-02", "--out", str(values)]) == 0
    assert pd.read_parquet(values / "values.parquet")["zone"].nunique() == 9
    out = tmp_path / "static"
    common = ["--scenario", "town", "--date", "2025-01-03", "--start", "07:00", "--end", "08:00", "--fleet", "8"]
    assert run([*common, "--policy", "nm-rl", "--out", str(out), "--no-progress"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    expected = sum(1 for r in rows if r["date"] == "2025-01-03" and r["origin_node"] != r["dest_node"])
    assert summary["requests"] == expected and summary["checks"]["passed"]
    manifest = json.loads((out / "manifest.json").read_text())
    assert sha256_of(trips) in manifest["data_checksums"].values()
    assert manifest["values"]["path"] == str(values)

    assert scenario(["calibrate", "town", "--workers", "1"]) == 0
    sumo_out = tmp_path / "sumo"
    sumo_argv = ["--backend", "sumo", "--policy", "nm-rl", "--rebalancing", "rl", "--out", str(sumo_out)]
    assert run([*common, *sumo_argv, "--no-progress"]) == 0
    assert len(pd.read_parquet(sumo_out / "events" / "relocations.parquet")), "relocations stop on taxi lanes too"
    sumo_summary = json.loads((sumo_out / "summary.json").read_text())
    assert sumo_summary["requests"] == expected and sumo_summary["checks"]["passed"]
    assert sumo_summary["served"] >= 0.9 * summary["served"], "SUMO drives the same city"
    cfg = sumo_out / "replay" / "replay.sumocfg"
    res = subprocess.run([sumo_binary("sumo"), "-c", str(cfg), "--no-step-log"], capture_output=True, text=True)
    assert res.returncode == 0 and "not allowed to stop" not in res.stderr, "replay stops on the taxi lanes"


def test_a_shapefile_in_its_own_projection_gives_the_zones_of_the_same_geojson(city, tmp_path):
    import shapefile
    from pyproj import CRS, Transformer

    _, net, zones = city
    doc = json.loads((city[0] / "zones.geojson").read_text())
    to_utm = Transformer.from_crs("EPSG:4326", "EPSG:32618", always_xy=True).transform
    with shapefile.Writer(str(tmp_path / "zones"), shapeType=shapefile.POLYGON) as writer:
        writer.field("name", "C")
        for feature in doc["features"]:
            ring = [list(to_utm(lon, lat)) for lon, lat in feature["geometry"]["coordinates"][0]]
            writer.poly([ring[::-1]])  # shapefile rings run clockwise
            writer.record(feature["properties"]["name"])
    (tmp_path / "zones.prj").write_text(CRS.from_epsg(32618).to_wkt())
    from_shp = city_zone_map(net.network, tmp_path / "zones.shp", "name", net.junction_ids)
    assert from_shp.name == zones.name
    assert (from_shp.node_zone == zones.node_zone).all()


OSM_STREETS = 4


def osm_grid(path: Path, spacing_deg: float = 0.0015) -> Path:
    """An OpenStreetMap extract by hand: 4 x 4 junctions of two-way residential streets in Berlin."""
    nodes, ways = [], []
    for i in range(OSM_STREETS):
        for j in range(OSM_STREETS):
            lat, lon = 52.50 + i * spacing_deg, 13.40 + j * spacing_deg * 1.6
            nodes.append(f'<node id="{1 + i * OSM_STREETS + j}" lat="{lat:.6f}" lon="{lon:.6f}" version="1"/>')
    for k in range(OSM_STREETS):
        rows = [1 + k * OSM_STREETS + j for j in range(OSM_STREETS)]
        cols = [1 + i * OSM_STREETS + k for i in range(OSM_STREETS)]
        for w, refs in enumerate((rows, cols)):
            nds = "".join(f'<nd ref="{r}"/>' for r in refs)
            ways.append(f'<way id="{100 + 2 * k + w}" version="1">{nds}<tag k="highway" v="residential"/></way>')
    path.write_text(f'<?xml version="1.0"?>\n<osm version="0.6">{"".join(nodes)}{"".join(ways)}</osm>\n')
    return path


@pytest.mark.sumo
def test_an_osm_extract_becomes_a_scenario(tmp_path, monkeypatch):
    from ridepool_sumo.apps.scenario import main as scenario

    monkeypatch.setenv("RIDEPOOL_SCENARIOS", str(tmp_path / "scenarios"))
    osm = osm_grid(tmp_path / "town.osm")
    argv = ["new", "osmtown", "--net", str(osm), "--grid-zones", "250", "--gravity", "300"]
    assert scenario([*argv, "--dates", "2025-01-01..2025-01-02", "--workers", "1"]) == 0
    home = tmp_path / "scenarios" / "osmtown"
    net = load_sumo_network(home / "city.net.xml")
    # the 4 corners join two streets only: --geometry.remove folds them into bends, so 12 junctions
    # and 24 - 4 street segments, both ways
    assert net.network.n_nodes == OSM_STREETS**2 - 4 and net.network.n_edges == 2 * (2 * OSM_STREETS * 3 - 4)
    assert 0.9 * net.network.lat.min() < 52.5 < 1.1 * net.network.lat.max(), "geo-referenced"
    record = json.loads((home / "inputs.json").read_text())
    assert record["inputs"]["osm"]["sha256"] == sha256_of(osm) and "netconvert" in record["inputs"]["net"]["made"]
    assert sorted(record["trips"]) == ["2025-01-01", "2025-01-02"]


def test_an_od_matrix_is_checked_row_by_row(city, tmp_path):
    from ridepool_sumo.data.od_demand import read_od

    _, _, zones = city
    good = {"hour": 8, "origin_zone": "A", "dest_zone": "B", "trips": 2.5}
    pd.DataFrame([good, {**good, "dest_zone": "Z"}]).to_csv(tmp_path / "od.csv", index=False)
    with pytest.raises(DataError, match=r"od.csv, row 3, column 'dest_zone': 'Z' is not a zone"):
        read_od(tmp_path / "od.csv", zones)
    pd.DataFrame([good, {**good, "trips": -1}]).to_csv(tmp_path / "od.csv", index=False)
    with pytest.raises(DataError, match=r"row 3, column 'trips'"):
        read_od(tmp_path / "od.csv", zones)
    pd.DataFrame([good]).to_csv(tmp_path / "od.csv", index=False)
    od = read_od(tmp_path / "od.csv", zones)
    trips = trips_from_od(od, ["2025-01-01"], seed=1)
    assert set(trips["origin_zone"]) <= {"A"} and (trips["time"] // 3600 == 8).all()


def test_a_repeated_trip_id_is_named_by_row(city):
    folder, net, zones = city
    row = {"id": 7, "time": 60, "origin_node": net.junction_ids[0], "dest_node": net.junction_ids[1]}
    path = trips_csv(folder / "ids.csv", [row, {**row, "id": 8}, row])
    with pytest.raises(DataError, match=r"ids.csv, row 4, column 'id': 7 is not unique"):
        trip_requests(path, "2025-01-01", net.network, zones, net)


def test_a_stop_next_door_is_where_its_legs_end_in_a_real_city(tmp_path):
    """Adlershof (an OSM net) has nodes with no link long enough for a stop: their stops sit on the
    stop link of the node next door. An hour of 25 taxis there stops at such nodes, books the legs
    to those stops as ending where the taxi stands (the host), and its books hold."""
    from ridepool_sumo.core.stops import stop_hosts, stop_links
    from ridepool_sumo.run_config import RunConfig
    from ridepool_sumo.scenario import build_scenario
    from ridepool_sumo.sim.simulation import execute_run

    config = RunConfig(backend="sumo", scenario="adlershof", date="2025-06-08", start="08:00", end="09:00", fleet=25)
    folder, summary = execute_run(config, tmp_path / "run", progress=False)
    assert summary["checks"]["passed"], summary["checks"]
    net = build_scenario("adlershof").network
    host = stop_hosts(net, stop_links(net)[0]).node
    stops = pd.read_parquet(folder / "events" / "stops.parquet")
    legs = pd.read_parquet(folder / "events" / "legs.parquet")
    next_door = stops[host[stops["node"]] != stops["node"]]
    assert len(next_door) > 0, "the hour stops next door"
    arriving = next_door.merge(legs, left_on=["vehicle", "t_s"], right_on=["vehicle", "t_arrive_s"])
    assert len(arriving) > 0 and (arriving["to_node"] == host[arriving["node"]]).all()
