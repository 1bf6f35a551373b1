"""Data layer: data directory, road network, validation errors, zones, hourly column alignment."""

from __future__ import annotations

import shutil
from pathlib import Path

import networkx as nx
import numpy as np
import pandas as pd
import pytest

from ridepool_sumo.data.calibrated import HOURLY_FILE, _read_counts
from ridepool_sumo.data.roads import (
    HOURLY_COLUMN_OFFSET,
    MAX_SPEED_MPS,
    estimate_hourly_column_offset,
    load_road_network,
)
from ridepool_sumo.data.zones import build_zone_map
from ridepool_sumo.errors import DataError
from ridepool_sumo.paths import DataFileMissing, data_file, resolve_data_dir


def test_data_dir_resolution_order(monkeypatch, tmp_path):
    monkeypatch.delenv("RIDEPOOL_DATA", raising=False)
    assert resolve_data_dir(None).parts[-2:] == ("shared", "data")
    monkeypatch.setenv("RIDEPOOL_DATA", str(tmp_path / "env"))
    assert resolve_data_dir(None) == (tmp_path / "env").resolve()
    assert resolve_data_dir(tmp_path / "cli") == (tmp_path / "cli").resolve()


def test_missing_file_says_what_and_where(tmp_path):
    with pytest.raises(DataFileMissing) as err:
        data_file(tmp_path, "manhattan/edges.csv")
    text = str(err.value)
    assert "manhattan/edges.csv" in text and "road network directed links" in text
    assert "wallarelvo/nyc-taxi-analysis" in text and "RIDEPOOL_DATA" in text
    with pytest.raises(DataFileMissing, match="TLC trip record data"):
        data_file(tmp_path, "trips/tlc_yellow_2024H1_sample10k.parquet")


def test_network_counts_and_connectivity(network):
    assert network.n_nodes == 4091 and network.n_edges == 9452
    g = nx.DiGraph(zip(network.edge_from.tolist(), network.edge_to.tolist()))
    assert g.number_of_nodes() == 4091
    assert nx.is_strongly_connected(g)


def test_edge_times_floored_and_lengths(network):
    assert network.length_m.min() >= 1.0
    assert network.time_s.min() >= 1.0
    assert (network.length_m / network.time_s).max() <= MAX_SPEED_MPS + 1e-9
    # the daily mean is the row mean of the 24 columns wherever no floor applies
    raw = pd.read_csv(Path(network_data_dir()) / "manhattan/week.csv", header=None).to_numpy()[:, 1:].mean(axis=1)
    unfloored = raw >= np.maximum(1.0, network.length_m / MAX_SPEED_MPS)
    assert np.allclose(network.time_s[unfloored], raw[unfloored])
    assert unfloored.mean() > 0.95


def network_data_dir() -> Path:
    return resolve_data_dir(None)


def test_hourly_column_offset_is_what_the_data_says(network):
    """Column k of week.csv is clock hour (k+5) mod 24: congestion follows real Feb-2024 weekday demand."""
    hourly = _read_counts(data_file(network_data_dir(), HOURLY_FILE), "TimePeriod", "Volume")
    feb = hourly[(hourly.index.month == 2) & (hourly.index.day_of_week < 5)]
    demand = feb.groupby(feb.index.hour).mean().to_numpy()
    shift, r = estimate_hourly_column_offset(network.hourly_by_column_s, demand)
    assert shift == HOURLY_COLUMN_OFFSET
    assert r[shift] > 0.8 and r[0] < 0.2
    # clock hour 18 (the demand peak) reads column 13
    assert np.array_equal(network.hourly_time_s(18), network.hourly_by_column_s[:, 13])


@pytest.fixture()
def data_copy(tmp_path) -> Path:
    src = network_data_dir() / "manhattan"
    dst = tmp_path / "manhattan"
    dst.mkdir()
    for name in ("points.csv", "edges.csv", "week.csv"):
        shutil.copy(src / name, dst / name)
    return tmp_path


def _edit_line(path: Path, line_no: int, new: str) -> None:
    lines = path.read_text().splitlines()
    lines[line_no - 1] = new
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize(
    "file, line, content, message, column",
    [
        ("points.csv", 3, "1,40.7,-74.0", "duplicate id 1", "id"),
        ("points.csv", 5, "5,abc,-74.0", "not a finite number", "lat"),
        ("edges.csv", 7, "7,1,99999", "unknown node id 99999", "to_node"),
        ("edges.csv", 2, "1,2,4", "duplicate id 1", "edge_id"),
        ("week.csv", 4, "4," + ",".join(["10"] * 23) + ",-3", "negative value", "h23"),
        ("week.csv", 6, "6," + ",".join(["10"] * 11) + ",NaN," + ",".join(["10"] * 12), "not a finite number", "h11"),
    ],
)
def test_bad_network_input_names_file_row_column(data_copy, file, line, content, message, column):
    _edit_line(data_copy / "manhattan" / file, line, content)
    with pytest.raises(DataError) as err:
        load_road_network(data_copy)
    assert err.value.path.endswith(file) and err.value.row == line and err.value.column == column
    assert message in str(err.value)


def test_times_file_must_cover_every_edge(data_copy):
    path = data_copy / "manhattan" / "week.csv"
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[:-1]) + "\n")
    with pytest.raises(DataError, match="no travel times for edge_id 9452"):
        load_road_network(data_copy)


def test_zone_map_matches_independent_assignment(network, zones):
    assert zones.n_zones == 69
    assert list(zones.location_id) == sorted(zones.location_id)
    ref = pd.read_csv(network_data_dir() / "manhattan/node_zone.csv")
    assert (ref["node_id"].to_numpy() == network.node_id).all()
    assert (zones.location_id[zones.node_zone] == ref["LocationID"].to_numpy()).all()
    assert (zones.node_status == ref["status"].to_numpy()).all()
    assert sorted(zones.location_id[zones.empty_zone]) == [103, 104, 105, 153, 194, 202]
    assert all(len(zones.zone_nodes[z]) == 1 for z in np.flatnonzero(zones.empty_zone))
    assert sum(len(zones.zone_nodes[z]) for z in np.flatnonzero(~zones.empty_zone)) == 4091


def test_node_far_outside_every_zone_is_an_error(network):
    import dataclasses

    lat, y = network.lat.copy(), network.y_m.copy()
    lat[10] += 0.63  # ~70 km north of Manhattan
    y[10] += 70_000.0
    moved = dataclasses.replace(network, lat=lat, y_m=y)
    with pytest.raises(DataError, match="outside every Manhattan zone"):
        build_zone_map(moved, network_data_dir())
