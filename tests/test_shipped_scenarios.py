"""Every shipped scenario runs from what is committed: its speed calibration is in the repository,
found by the key of its inputs, and a run whose inputs changed stops with one line naming them.
(``tools/bench/fresh_start.py`` times a fresh clone's start on each.)"""

from __future__ import annotations

import dataclasses
import json
import subprocess

import numpy as np
import pytest

from ridepool_sumo.calibration.store import calibration_dir, require_calibration
from ridepool_sumo.errors import UsageError
from ridepool_sumo.paths import PROJECT_ROOT
from ridepool_sumo.scenario import SCENARIOS_DIR, build_scenario
from ridepool_sumo.traffic.volumes import background_volumes

SHIPPED = sorted(p.parent.name for p in SCENARIOS_DIR.glob("*/scenario.toml"))


def tracked(path) -> bool:
    """Whether git tracks the file (committed, so a fresh clone has it)."""
    res = subprocess.run(["git", "ls-files", "--error-unmatch", str(path)], cwd=PROJECT_ROOT, capture_output=True)
    return res.returncode == 0


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_scenario_runs_on_its_committed_calibration(manhattan, name):
    sc = build_scenario(name, manhattan.data_dir)
    by_hour = bool(np.ptp(sc.network.hourly_by_column_s, axis=1).any())  # a city without hourly times: daily only
    cal = require_calibration(sc, hourly=by_hour)  # the imposed world's --sumo-hourly-speeds, the background's
    folder = calibration_dir(sc)
    assert tracked(folder / "speeds.parquet") and tracked(folder / "calibration.json"), folder
    assert (
        cal.hourly == by_hour and cal.info["inputs"] == json.loads((folder / "calibration.json").read_text())["inputs"]
    )
    if sc.background is not None:  # volumes need no calibration: every hour has one
        assert (background_volumes(sc) > 0).all()


def test_a_run_on_changed_inputs_names_them_and_the_command(manhattan):
    sc = build_scenario("manhattan", manhattan.data_dir)
    newer = dataclasses.replace(sc, build_inputs={**sc.build_inputs, "netconvert": "Eclipse SUMO netconvert 9.9.9"})
    with pytest.raises(UsageError) as err:
        require_calibration(newer, hourly=True)
    message = str(err.value)
    assert "\n" not in message
    assert f"netconvert ({sc.build_inputs['netconvert']} -> Eclipse SUMO netconvert 9.9.9)" in message, message
    assert message.endswith("python -m ridepool_sumo.scenario calibrate manhattan --hourly"), message


def test_a_traffic_factor_scales_the_committed_volumes_and_needs_background(manhattan, tmp_path):
    from ridepool_sumo.apps.run import main
    from ridepool_sumo.scenario import with_traffic_factors

    sc = build_scenario("manhattan-background", manhattan.data_dir)
    scaled = with_traffic_factors(sc, 1.2, {17: 1.5})
    factors = scaled.background.hour_factors()
    assert factors[16] == pytest.approx(1.2) and factors[17] == pytest.approx(1.8)
    assert np.array_equal(background_volumes(scaled), background_volumes(sc)), "a what-if on the same volumes"
    argv = ["--backend", "sumo", "--scenario", "manhattan", "--traffic-factor", "1.2", "--date", "2024-02-22"]
    assert main([*argv, "--out", str(tmp_path / "run"), "--data-dir", str(manhattan.data_dir)]) == 2
    assert not (tmp_path / "run").exists()


def test_a_closures_file_closes_what_the_same_table_in_a_scenario_closes(manhattan, tmp_path):
    import tomllib

    holiday = SCENARIOS_DIR / "manhattan-fifth-avenue-holiday" / "scenario.toml"
    polygon = tomllib.loads(holiday.read_text())["closures"]["polygon"]
    file = tmp_path / "fifth.toml"
    file.write_text(f"[closures]\npolygon = {polygon}\n")
    as_option = build_scenario("manhattan-background", manhattan.data_dir, closures=file)
    as_scenario = build_scenario("manhattan-fifth-avenue-holiday", manhattan.data_dir)
    assert len(as_option.closed_edges) == 10
    assert as_option.closed_edges.tolist() == as_scenario.closed_edges.tolist()
    both = build_scenario("manhattan-fifth-avenue-holiday", manhattan.data_dir, closures=file)
    assert both.closed_edges.tolist() == as_scenario.closed_edges.tolist(), "the union"


@pytest.mark.parametrize(
    "text, message",
    [
        ("[closures]\nedges = [0]\n", "no edge with id 0"),
        ("[closures]\npolygon = [[1.0, 2.0]]\n", "polygon"),
        ("[closures]\nstreets = [1]\n", "unknown field 'streets'"),
        ("[traffic]\nmode = 'imposed'\n", "expected one [closures] table"),
        ("[closures\n", "not valid TOML"),
    ],
)
def test_a_bad_closures_file_is_one_line_naming_it(manhattan, tmp_path, text, message):
    file = tmp_path / "bad.toml"
    file.write_text(text)
    with pytest.raises(UsageError) as err:
        build_scenario("manhattan-background", manhattan.data_dir, closures=file)
    assert str(err.value).startswith(f"--closures {file}") and message in str(err.value), str(err.value)
    assert "\n" not in str(err.value)
