"""Replays: the config sumo-gui opens loads and runs headless in SUMO, with one vehicle per taxi of
the run and every served passenger delivered by the vehicle that served them."""

from __future__ import annotations

import os
import subprocess
import xml.etree.ElementTree as ET

import pandas as pd
import pytest

from ridepool_sumo.apps.replay import main as replay_main
from ridepool_sumo.results import read_tables
from ridepool_sumo.run_config import RunConfig
from ridepool_sumo.sim.simulation import execute_run
from ridepool_sumo.sumo_io.binaries import sumo_binary


def replayed(cfg, tmp_path) -> tuple[set[str], dict[int, tuple[str, float]]]:
    """(vehicle ids, request id -> (vehicle, ride start)) of a headless SUMO run of the replay."""
    out = tmp_path / "replay-tripinfo.xml"
    subprocess.run(
        [
            sumo_binary("sumo"),
            "-c",
            str(cfg),
            "--tripinfo-output",
            str(out),
            "--tripinfo-output.write-unfinished",
            "true",
            "--no-step-log",
            "true",
        ],
        check=True,
        capture_output=True,
    )
    root = ET.parse(out).getroot()
    vehicles = {e.get("id") for e in root.iter("tripinfo")}
    rides = {
        int(p.get("id")[1:]): (r.get("vehicle"), float(r.get("depart")))
        for p in root.iter("personinfo")
        for r in p.iter("ride")
        if float(r.get("arrival", -1)) > 0
    }
    return vehicles, rides


def check_replay(run, cfg, tmp_path, fleet: int) -> None:
    vehicles, rides = replayed(cfg, tmp_path)
    served = read_tables(run, ("requests",))["requests"].query("status == 'served'").set_index("request_id")
    assert vehicles == {f"v{v}" for v in range(fleet)}
    assert set(rides) == set(served.index)  # every served passenger, delivered
    vehicle = pd.Series({r: v for r, (v, _) in rides.items()})
    assert (vehicle == "v" + served["vehicle"].astype(str).reindex(vehicle.index)).all()
    # the ride starts when the vehicle leaves the pickup stop: at the run's dwell end or later
    start = pd.Series({r: t for r, (_, t) in rides.items()})
    assert (start >= served["t_pickup_s"].reindex(start.index) - 1.0).all()


def test_static_run_replays_in_sumo(tmp_path, manhattan, capsys):
    run = tmp_path / "static"
    execute_run(
        RunConfig(date="2024-02-22", start="17:00", end="17:10", fleet=25), run, progress=False, inputs=manhattan
    )
    assert replay_main([str(run), "--print"]) == 0
    assert (
        "open with: " in (printed := capsys.readouterr().out) and f"-c {run / 'replay' / 'replay.sumocfg'}" in printed
    )
    check_replay(run, run / "replay" / "replay.sumocfg", tmp_path, 25)


@pytest.mark.slow
def test_sumo_run_folder_holds_its_replay(tmp_path, manhattan):
    """Slow with an empty cache (up to ~2 min): the Manhattan SUMO build and its speed calibration run first."""
    run = tmp_path / "sumo"
    umask = os.umask(0o022)
    try:
        _, summary = execute_run(
            RunConfig(date="2024-02-22", start="08:00", end="08:05", fleet=40, backend="sumo"),
            run,
            progress=False,
            inputs=manhattan,
        )
    finally:
        os.umask(umask)
    assert summary["checks"]["passed"], summary["checks"]  # the books against SUMO's own outputs
    assert {(p.name, p.stat().st_mode & 0o777) for p in (run, run / "sumo", run / "replay")} == {
        ("sumo", 0o755),
        ("replay", 0o755),
        (run.name, 0o755),
    }
    check_replay(run, run / "replay" / "replay.sumocfg", tmp_path, 40)
