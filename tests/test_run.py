"""End to end on the real Manhattan inputs: run folders, manifest, reproducibility, the CLI."""

from __future__ import annotations

import json

import pytest
from helpers import parse_stopinfo
from invariants import check_run_invariants

from ridepool_sumo.apps.run import main
from ridepool_sumo.errors import UsageError
from ridepool_sumo.metrics import summarize
from ridepool_sumo.results import read_run, table_digest
from ridepool_sumo.run_config import RunConfig
from ridepool_sumo.sim.recorder import EVENT_TABLES
from ridepool_sumo.sim.simulation import RunFailed, execute_run, failed_run_folder

WINDOW = {"date": "2024-02-22", "start": "17:00", "end": "17:20", "fleet": 500}


@pytest.fixture(scope="module")
def base_run(tmp_path_factory, manhattan):
    out = tmp_path_factory.mktemp("runs") / "base"
    execute_run(RunConfig(**WINDOW, seed=0), out, progress=False, inputs=manhattan)
    return out


def test_run_folder_is_complete_and_consistent(base_run):
    tables, summary, manifest = read_run(base_run)
    assert set(tables) == set(EVENT_TABLES)
    check_run_invariants(tables, capacity=6)
    # KPIs are a pure function of the events
    recomputed = summarize(tables)
    assert all(summary[k] == recomputed[k] for k in recomputed)
    assert summary["requests"] == len(tables["requests"]) > 1000
    assert 0.5 < summary["service_rate"] < 1.0
    assert manifest["config"]["fleet"] == 500 and manifest["seed"] == 0
    assert manifest["demand"]["synthetic"] is True
    assert "manhattan/week.csv" in manifest["data_checksums"]
    assert manifest["versions"]["numpy"] and manifest["versions"]["libsumo"]
    assert {k: table_digest(v) for k, v in tables.items()} == manifest["event_digests"]
    assert not list(base_run.parent.glob("*.tmp-*"))
    # requests outside the window are not simulated
    assert tables["requests"]["t_submit_s"].between(17 * 3600, 17 * 3600 + 1200, inclusive="left").all()


def test_same_seed_same_events_other_seed_other_events(tmp_path, base_run, manhattan):
    _, _, first = read_run(base_run)
    execute_run(RunConfig(**WINDOW, seed=0), tmp_path / "again", progress=False, inputs=manhattan)
    execute_run(RunConfig(**WINDOW, seed=1), tmp_path / "other", progress=False, inputs=manhattan)
    again = json.loads((tmp_path / "again" / "manifest.json").read_text())
    other = json.loads((tmp_path / "other" / "manifest.json").read_text())
    assert again["event_digests"] == first["event_digests"]
    assert all(other["event_digests"][k] != first["event_digests"][k] for k in ("requests", "stops", "positions"))


def test_existing_run_folder_is_not_clobbered(tmp_path, base_run, manhattan):
    with pytest.raises(UsageError, match="--overwrite"):
        execute_run(RunConfig(**WINDOW), base_run, progress=False, inputs=manhattan)


def test_cli_nm_beta_with_demand_file(tmp_path, base_run, capsys):
    tables, _, _ = read_run(base_run)
    demand = tables["requests"][
        ["request_id", "t_submit_s", "origin_node", "dest_node", "origin_zone", "dest_zone"]
    ].assign(date="2024-02-22")
    demand.to_csv(tmp_path / "demand.csv", index=False)
    args = ["--policy", "nm-beta", "--fleet", "500", "--date", "2024-02-22", "--start", "17:00", "--end", "17:20"]
    assert main([*args, "--demand", str(tmp_path / "demand.csv"), "--out", str(tmp_path / "nm"), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "service rate" in printed and "static/nm-beta/500" in printed
    nm_tables, summary, manifest = read_run(tmp_path / "nm")
    assert manifest["policy"]["beta"] == 0.005
    assert len(nm_tables["requests"]) == len(tables["requests"])
    check_run_invariants(nm_tables, capacity=6)


def test_sumo_backend_on_a_short_manhattan_window(tmp_path, manhattan):
    config = RunConfig(date="2024-02-22", start="08:00", end="08:05", fleet=200, backend="sumo", tt_refresh_min=2.0)
    folder, summary = execute_run(config, tmp_path / "sumo", progress=False, inputs=manhattan)
    tables, _, manifest = read_run(folder)
    req = tables["requests"]
    assert set(req["status"].astype(str)) <= {"served", "rejected"} and summary["served"] > 0.8 * summary["requests"]
    assert (folder / "sumo" / "fcd.parquet").is_file() and (folder / "sumo" / "stopinfo.xml").is_file()
    assert (folder / "sumo" / "tripinfo.xml").is_file()
    assert manifest["backend"] == "sumo" and manifest["sumo"]["dispatch_errors"] == 0
    assert summary["timings"]["sumo"]["stepping_s"] > 0
    # the shared travel-time tables are back to the static daily mean for the next user
    assert (manhattan.travel_times.edge_times_s == manhattan.network.time_s).all()


def test_a_failed_run_keeps_its_events_and_sumo_outputs_until_the_next_attempt(tmp_path, manhattan, monkeypatch):
    """A run that stops on an error (here: no time to drain) leaves ``<out>.failed/`` with the events
    up to then (passengers still aboard), SUMO's closed outputs and the error, never ``<out>``; the
    next attempt that finishes replaces it."""
    import ridepool_sumo.sim.controller as controller

    config = RunConfig(date="2024-02-22", start="08:00", end="08:05", fleet=200, backend="sumo")
    out = tmp_path / "sumo"
    with monkeypatch.context() as patch:
        patch.setattr(controller, "MAX_DRAIN_S", 0.0)
        with pytest.raises(RunFailed, match=r"vehicles still have stops 0 s after the window.*sumo\.failed") as failure:
            execute_run(config, out, progress=False, inputs=manhattan)
    failed = failure.value.folder
    assert failed == failed_run_folder(out) and not out.exists()
    tables, summary, manifest = read_run(failed)
    status = tables["requests"]["status"].astype(str).value_counts()
    assert (
        status.get("onboard", 0) + status.get("assigned", 0) > 0
        and summary["requests_by_status"] == status[status > 0].to_dict()
    )
    assert summary["stopped_at_s"] > 8 * 3600 + 300 and "still have stops" in summary["failed"]
    assert manifest["config"]["fleet"] == 200 and manifest["sumo"]["dispatch_errors"] == 0
    sumo = parse_stopinfo(failed / "sumo" / "stopinfo.xml")  # every act we booked is in SUMO's closed output
    ours = tables["stops"].assign(kind=lambda d: d["kind"].astype(str))
    assert set(zip(ours["vehicle"], ours["kind"], ours["request_id"])) <= set(
        zip(sumo["vehicle"], sumo["kind"], sumo["request_id"])
    )
    assert not list(tmp_path.glob("*.tmp-*"))
    execute_run(config, out, progress=False, inputs=manhattan)
    assert out.is_dir() and not failed.exists()


@pytest.mark.parametrize(
    "args, message",
    [
        (["--fleet", "0"], "--fleet: Input should be greater than or equal to 1, got '0'"),
        (["--fleet", "-5"], "--fleet: Input should be greater than or equal to 1, got '-5'"),
        (["--fleet", "12.5"], "--fleet:"),
        (["--start", "18:00", "--end", "17:00"], "--end (17:00) must be after --start (18:00)"),
        (["--start", "25:00"], "--start: clock time out of range"),
        (["--date", "2024-13-40"], "not a date (YYYY-MM-DD): '2024-13-40'"),
        (["--date", "2024-02-30"], "not a date (YYYY-MM-DD): '2024-02-30'"),
        (["--policy", "nm-rl", "--lambda", "-1"], "--lambda: Input should be greater than or equal to 0"),
        (["--beta", "nan"], "--beta: Input should be a finite number"),
        (["--sumo-hourly-speeds"], "--sumo-hourly-speeds applies to --backend sumo only"),
        (["--backend", "sumo", "--tt-refresh-min", "0"], "--tt-refresh-min: Input should be greater than 0"),
    ],
)
def test_bad_run_options_are_one_line_and_exit_2(args, message, tmp_path, capsys):
    """A value outside its declared domain, or an option that does not apply, is the one error line
    (no usage text), exit 2, nothing written."""
    assert main([*args, "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "run").exists()
