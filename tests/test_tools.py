"""The analysis tools under ``tools/`` on small hand-made outputs."""

from __future__ import annotations

import importlib.util

import pytest
from helpers import write_tripinfo

from ridepool_sumo.apps.study.paired_trips import finished_trips, paired_by_hour
from ridepool_sumo.scenario import PROJECT_ROOT


def load_tool(name: str):
    spec = importlib.util.spec_from_file_location(name, PROJECT_ROOT / "tools" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_background_trips_paired_by_hand(tmp_path):
    """Base (no fleet): bg0-bg3 at 16 h (600, 700, 4000, 500 s), bg4 at 17 h (800 s), bg5 removed
    by TraCI, taxi0 not background. Run: bg0 +60 s, bg1 -20 s, bg2 (the tail) 3000 s, bg3
    unfinished, bg4 +100 s, bg5 900 s. At 16 h three trips finish in both: changes +60, -20, -1000
    (mean -320, median -20); within 1 h in both: +60, -20 (mean +20); bg3 in the base only. At
    17 h bg4 (+100) in both, bg5 in the run only."""
    t16, t17 = 16 * 3600.0, 17 * 3600.0
    base = [
        ("bg0", t16, 600, ""),
        ("bg1", t16 + 10, 700, ""),
        ("bg2", t16 + 20, 4000, ""),
        ("bg3", t16 + 30, 500, ""),
        ("bg4", t17, 800, ""),
        ("bg5", t17 + 5, 300, "traci"),
        ("taxi0", t16, 100, ""),
    ]
    run = [
        ("bg0", t16, 660, ""),
        ("bg1", t16 + 10, 680, ""),
        ("bg2", t16 + 20, 3000, ""),
        ("bg3", t16 + 30, -1, ""),
        ("bg4", t17, 900, ""),
        ("bg5", t17 + 5, 900, ""),
    ]
    write_tripinfo(tmp_path / "base", base)
    write_tripinfo(tmp_path / "run", run)
    b, r = finished_trips(tmp_path / "base"), finished_trips(tmp_path / "run")
    assert sorted(b.index) == ["bg0", "bg1", "bg2", "bg3", "bg4"] and sorted(r.index) == [
        "bg0",
        "bg1",
        "bg2",
        "bg4",
        "bg5",
    ]
    paired = paired_by_hour(r, b, t16, t17 + 3600.0)
    assert paired.loc[16].to_dict() == pytest.approx(
        {
            "both": 3,
            "mean change [s]": -320.0,
            "median change [s]": -20.0,
            "mean change, both within 1 h [s]": 20.0,
            "base only": 1,
            "run only": 0,
        }
    )
    assert paired.loc[17].to_dict() == pytest.approx(
        {
            "both": 1,
            "mean change [s]": 100.0,
            "median change [s]": 100.0,
            "mean change, both within 1 h [s]": 100.0,
            "base only": 0,
            "run only": 1,
        }
    )
    hours = load_tool("background_trips").by_hour(b, t16, t17 + 3600.0)
    assert hours.loc[16, "finished"] == 4 and hours.loc[16, "p50 [s]"] == 650.0 and hours.loc[16, "over 1 h"] == 1


def test_the_micro_model_carries_every_taxi_command_the_backend_sends():
    """The meso probe's cases in the real SUMO, micro only (meso's outcome depends on the SUMO
    version: the probe reports it). A case fails if its passengers are not delivered, the idle
    taxi does not reach its relocation link, or libsumo crashes (the child's signal)."""
    tool = load_tool("sumo_meso_probe")
    assert tool.probe(("micro",)) == {"micro": dict.fromkeys(tool.CASES, "ok")}
