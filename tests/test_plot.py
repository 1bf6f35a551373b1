"""Pictures of a run: the numbers behind them (against obvious slow twins) and the CLI's files."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from helpers import svg_data_artists

from ridepool_sumo.apps.plot import FLEET_STATES, fleet_states, hourly_requests, main
from ridepool_sumo.results import read_tables
from ridepool_sumo.run_config import RunConfig
from ridepool_sumo.sim.simulation import execute_run


@pytest.fixture(scope="module")
def rebalanced_run(tmp_path_factory, manhattan):
    out = tmp_path_factory.mktemp("plot") / "run"
    config = RunConfig(date="2024-02-22", start="17:00", end="17:15", fleet=80, policy="nm-rl", rebalancing="rl")
    execute_run(config, out, progress=False, inputs=manhattan)
    return out


def slow_fleet_states(positions: pd.DataFrame, legs: pd.DataFrame) -> pd.DataFrame:
    """Row by row: a vehicle is relocating when some relocation leg of it covers the time."""
    reloc = legs[legs["relocation"]]
    counts: dict[float, list[int]] = {}
    for row in positions.itertuples():
        mine = reloc[reloc["vehicle"] == row.vehicle]
        on_relocation = bool(((mine["t_depart_s"] <= row.t_s) & (row.t_s < mine["t_arrive_s"])).any())
        state = 3 if row.load > 0 else 1 if on_relocation else 2 if row.n_stops > 0 else 0
        counts.setdefault(row.t_s, [0, 0, 0, 0])[state] += 1
    return pd.DataFrame.from_dict(counts, orient="index", columns=list(FLEET_STATES)).sort_index()


def test_fleet_states_match_the_slow_twin_and_cover_the_fleet(rebalanced_run):
    t = read_tables(rebalanced_run, ("positions", "legs"))
    fast = fleet_states(t["positions"], t["legs"])
    assert (fast.sum(axis=1) == 80).all()
    assert fast["relocating"].max() > 0 and fast["with passengers"].max() > 0
    slow = slow_fleet_states(t["positions"], t["legs"])
    np.testing.assert_array_equal(fast.to_numpy(), slow.to_numpy())


def test_hourly_requests_by_hand():
    """Hour 17: three requests, one served after a 120 s wait, one rejected, one pending at the
    end; hour 18: one served after 360 s. Means: 2.0 and 6.0 min."""
    req = pd.DataFrame(
        {
            "t_submit_s": [17 * 3600 + 10.0, 17 * 3600 + 20.0, 17 * 3600 + 30.0, 18 * 3600 + 5.0],
            "t_pickup_s": [17 * 3600 + 130.0, np.nan, np.nan, 18 * 3600 + 365.0],
            "status": ["served", "rejected", "assigned", "served"],
        }
    )
    h = hourly_requests(req)
    assert h.loc[17, ["requests", "served", "rejected"]].tolist() == [3, 1, 1]
    assert h.loc[18, ["requests", "served", "rejected"]].tolist() == [1, 1, 0]
    assert h["mean_wait_min"].tolist() == pytest.approx([2.0, 6.0])


def test_plot_run_cli_writes_every_figure(rebalanced_run, tmp_path, capsys):
    assert (
        main(
            [
                "run",
                str(rebalanced_run),
                str(rebalanced_run),
                "--hours",
                "17",
                "--format",
                "svg",
                "--out",
                str(tmp_path),
            ]
        )
        == 0
    )
    names = {"hourly.svg", "fleet_state.svg", "occupancy.svg", "map_rejections.svg", "map_idle_vehicles.svg"}
    assert {p.name for p in tmp_path.iterdir()} == names
    for n in names:
        drawn = svg_data_artists(tmp_path / n)
        assert drawn and all(drawn), (n, drawn)  # every panel draws data (two runs: overlaid or a row each)
    capsys.readouterr()
    for argv, message in (
        (["run", str(tmp_path)], f"{tmp_path}: not a run folder"),
        (["run", str(rebalanced_run), str(rebalanced_run)], "--out is required with several runs"),
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0], err  # the error alone, no usage
