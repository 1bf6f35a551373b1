"""Studies: the grid file, reuse, committed and stale rows, failure records, the bisection."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pandas as pd
import pytest
from helpers import assert_drawn_png, write_tripinfo
from study_helpers import TINY, InThisProcess, write_study

import ridepool_sumo.apps.study.__main__ as study_cli
import ridepool_sumo.apps.study.report_paper as report_paper
from ridepool_sumo.apps.study.__main__ import main as study_main
from ridepool_sumo.apps.study.__main__ import run_study
from ridepool_sumo.apps.study.collect import collect, current_committed_rows, record_of, study_runs
from ridepool_sumo.apps.study.executors import (
    LocalExecutor,
)
from ridepool_sumo.apps.study.fleet_for import bisect_fleet, fleet_configs
from ridepool_sumo.apps.study.grid import StudyError, config_identity, load_study, run_name
from ridepool_sumo.apps.study.report import write_report
from ridepool_sumo.apps.study.runner import RunRecord, background_volumes_of, is_reusable, run_configs
from ridepool_sumo.results import code_digest
from ridepool_sumo.run_config import RunConfig
from ridepool_sumo.scenario import PROJECT_ROOT


def test_grid_is_the_product_of_lists_and_shared_runs_carry_every_block(tmp_path):
    folder = write_study(
        tmp_path / "s",
        TINY + '\n[[runs]]\nname = "tau"\ndate = "2024-02-22"\npolicy = "nm-rl+rl"\nrebalance_every_s = [30, 120]\n',
    )
    study = load_study(folder)
    assert len(study.runs) == 3  # myopic, nm-rl+rl at tau 30 (in both blocks), nm-rl+rl at tau 120
    shared = run_name(
        RunConfig(date="2024-02-22", start="17:00", end="17:10", fleet=60, policy="nm-rl", rebalancing="rl")
    )
    assert study.blocks[shared] == ["main", "tau"]
    tau120 = [n for n, c in study.runs.items() if c.rebalance_every_s == 120.0]
    assert len(tau120) == 1 and tau120[0] != shared and tau120[0].startswith(shared + "_")
    assert study.runs[tau120[0]].rebalancing == "rl" and isinstance(study.runs[tau120[0]].rebalance_every_s, float)


@pytest.mark.parametrize(
    "extra, message",
    [
        ("colour = 3\n", "unknown field 'colour'"),
        ('fleet = "many"\n', "field 'fleet': Input should be a valid integer"),
        ("fleet = 12.5\n", "field 'fleet': not a whole number"),
        ("lam = -1\n", "field 'lam': Input should be greater than or equal to 0"),
        ('link_times = "hourly"\nbackend = "sumo"\n', "--link-times applies to --backend static only"),
        ('start = "18:00"\n', "must be after --start"),
        ("fleet = []\n", "field 'fleet' is an empty list"),
    ],
)
def test_bad_study_file_is_one_line_naming_file_and_field(tmp_path, capsys, extra, message):
    folder = write_study(tmp_path / "s", TINY + extra)
    with pytest.raises(StudyError, match=message):
        load_study(folder)
    assert study_main(["report", str(folder)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert str(folder / "study.toml") in err and message.split("'")[0] in err


def test_study_runs_reuses_records_failures_and_reports(tmp_path):
    """Two good runs and one that fails (its start positions file is missing): the good ones land
    with passing book checks, the failure is recorded, a second call reruns only the failure."""
    folder = write_study(
        tmp_path / "s",
        TINY + '\n[[runs]]\nname = "broken"\ndate = "2024-02-22"\ninitial_positions = "/nonexistent/positions.csv"\n',
    )
    study = load_study(folder)
    first = run_configs(study.runs, study.runs_dir, InThisProcess(), progress=False)
    assert len(first.ran) == 2 and len(first.failed) == 1
    broken = next(iter(first.failed))
    record = json.loads((study.runs_dir / f"{broken}.failed.json").read_text())
    assert "positions.csv" in record["error"] and "Traceback" in record["traceback"]
    second = run_configs(study.runs, study.runs_dir, InThisProcess(), progress=False)
    assert sorted(second.reused) == sorted(first.ran) and list(second.failed) == [broken]

    table = collect(study)
    assert sorted(table["status"]) == ["failed", "ok", "ok"]
    ok = table[table["status"] == "ok"]
    assert (ok["checks_failed"] == "").all(), ok["checks_failed"].tolist()
    summaries = {n: json.loads((study.runs_dir / n / "summary.json").read_text()) for n in ok["run"]}
    assert ok.set_index("run")["service_rate"].to_dict() == {n: s["service_rate"] for n, s in summaries.items()}
    report = write_report(study, table).read_text()
    assert "## Main results" in report and broken in report
    assert_drawn_png(folder / "figures" / "matching_static.png")
    assert pd.read_csv(folder / "comparison.csv").shape[0] == 3


def test_a_run_whose_folder_is_gone_keeps_its_committed_row_while_it_is_current(tmp_path, capsys, monkeypatch):
    """Run folders are not committed: on another machine a study keeps a run's row of the committed
    comparison.csv (same KPIs, its source said) and does not run it again, until the row is stale
    (another code digest, or a SUMO row from a table too old to say its traffic mode); a table
    that is not one is one line naming it. A stale row stays in the table (a report rebuilt without
    its folder keeps it), out of the report's numbers. (The reports' figures are another test's.)"""
    monkeypatch.setattr(report_paper, "plot_panels", lambda stats, variants, path, title: path)
    study = load_study(write_study(tmp_path / "s", TINY))
    assert run_study(study, InThisProcess(), progress=False) == 0
    before = pd.read_csv(study.folder / "comparison.csv").set_index("run")
    gone = sorted(study.runs)[0]
    shutil.rmtree(study.runs_dir / gone)

    table = collect(study).set_index("run")
    assert table.loc[gone, "status"] == "ok" and table.loc[gone, "source"] == "committed table"
    assert (
        table.loc[gone, "served"] == before.loc[gone, "served"]
        and table.loc[gone, "service_rate"] == before.loc[gone, "service_rate"]
    )
    assert (table.drop(index=gone)["source"] == "run folder").all()
    again = run_configs(
        study.runs,
        study.runs_dir,
        LocalExecutor(workers=1),
        progress=False,
        committed=set(current_committed_rows(study)),
    )
    assert again.committed == [gone] and not again.ran and not (study.runs_dir / gone).exists()
    assert "1 of the finished from the committed `comparison.csv`" in write_report(study, collect(study)).read_text()

    stale = pd.read_csv(study.folder / "comparison.csv", dtype={"code_digest": str})
    stale.loc[stale["run"] == gone, "code_digest"] = "0123456789abcdef"
    stale.to_csv(study.folder / "comparison.csv", index=False)
    kept = collect(study).set_index("run").loc[gone]
    assert kept["status"] == "stale" and kept["served"] == before.loc[gone, "served"], "kept, not dropped"
    assert gone not in set(current_committed_rows(study)), "run again by the next study run"
    report = write_report(study, collect(study)).read_text()
    assert "1 stale (runs of older code" in report and "0 missing" in report
    rewritten = pd.read_csv(study.folder / "comparison.csv", dtype={"code_digest": str}).set_index("run")
    assert rewritten.loc[gone, "code_digest"] == "0123456789abcdef", "a report keeps the stale row's record"
    assert record_of({"backend": "sumo", "code_digest": "abc"}) == RunRecord(None, None, None)
    (study.folder / "comparison.csv").write_text("run;status\n")
    assert study_main(["report", str(study.folder)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1 and "comparison.csv: not a study table" in err


def test_a_run_folder_of_older_code_is_stale_unless_its_committed_row_was_re_stamped(tmp_path, monkeypatch):
    """A run folder that ``study run`` would not reuse (here: made by other code) is out of the
    report's numbers and run again, as a committed row of older code is; while its committed row
    is current (re-stamped once a re-run gave the same results), that row stands for it and
    nothing runs."""
    monkeypatch.setattr(report_paper, "plot_panels", lambda stats, variants, path, title: path)
    study = load_study(write_study(tmp_path / "s", TINY))
    assert run_study(study, InThisProcess(), progress=False) == 0
    old = sorted(study.runs)[0]
    manifest_file = study.runs_dir / old / "manifest.json"
    manifest = json.loads(manifest_file.read_text())
    manifest_file.write_text(json.dumps({**manifest, "code_digest": "0123456789abcdef"}))

    row = collect(study).set_index("run").loc[old]
    assert row["status"] == "ok" and row["source"] == "committed table", "the re-stamped row stands for it"
    again = run_configs(
        study.runs, study.runs_dir, InThisProcess(), progress=False, committed=set(current_committed_rows(study))
    )
    assert again.committed == [old] and not again.ran

    table = pd.read_csv(study.folder / "comparison.csv", dtype={"code_digest": str})
    table.loc[table["run"] == old, "code_digest"] = "0123456789abcdef"
    table.to_csv(study.folder / "comparison.csv", index=False)
    row = collect(study).set_index("run").loc[old]
    assert row["status"] == "stale" and row["source"] == "run folder"
    assert "1 stale (runs of older code" in write_report(study, collect(study)).read_text()
    again = run_configs(
        study.runs, study.runs_dir, InThisProcess(), progress=False, committed=set(current_committed_rows(study))
    )
    assert again.ran == [old] and json.loads(manifest_file.read_text())["code_digest"] == manifest["code_digest"]


def test_the_bisection_s_committed_rows_are_runs_of_the_study_without_their_folders(tmp_path):
    """The fleets a bisection probed are known only from its runs: on a machine without the run
    folders they come from the committed table, so that a report rebuilt there keeps them."""
    study = load_study(
        write_study(
            tmp_path / "s",
            TINY + '\n[fleet_for]\npolicy = "nm-rl"\nreference = "myopic"\nreference_fleet = 60\n'
            'dates = ["2024-02-22"]\nlow = 40\nhigh = 60\nstep = 10\n',
        )
    )
    probed = next(iter(fleet_configs(study.defaults, "nm-rl", ["2024-02-22"], 50)))
    assert probed not in study_runs(study)[0]
    row = {"run": probed, "status": "ok", "backend": "static", "code_digest": "abc", "fleet": 50}
    pd.DataFrame([row]).to_csv(study.folder / "comparison.csv", index=False)
    configs, blocks = study_runs(study)
    assert configs[probed].fleet == 50 and "fleet-for" in blocks[probed]


def test_a_background_run_is_stale_once_its_volumes_are_recalibrated(tmp_path):
    """Same config and code: an imposed-traffic run is reused; a background run only while the
    volumes calibrated for its window (17:00-18:30 drives hours 17 and 18) are the ones it drove,
    and never when its manifest does not say (an older run) or the hours are not calibrated now."""
    config = RunConfig(date="2024-02-22", start="17:00", end="18:30", backend="sumo", scenario="manhattan-background")
    drove = [0.0] * 17 + [20_000.0, 15_000.0] + [0.0] * 5

    def folder_with(sumo: dict) -> Path:
        folder = tmp_path / str(len(list(tmp_path.iterdir())))
        folder.mkdir()
        manifest = {"config": {**config_identity(config), "data_dir": "/anywhere"}, "code_digest": "abc", "sumo": sumo}
        (folder / "manifest.json").write_text(json.dumps(manifest))
        return folder

    background = folder_with({"traffic": "background", "background_volumes": drove})
    now = list(drove)
    assert is_reusable(background, config, "abc", lambda c: now) and not is_reusable(
        background, config, "abd", lambda c: now
    )
    now[16] = 1.0  # an hour outside the window
    assert is_reusable(background, config, "abc", lambda c: now)
    now[18] = 16_000.0
    assert not is_reusable(background, config, "abc", lambda c: now)
    assert not is_reusable(background, config, "abc", lambda c: None)
    assert not is_reusable(folder_with({"traffic": "background"}), config, "abc", lambda c: drove)
    assert is_reusable(folder_with({"traffic": "imposed"}), config, "abc", lambda c: None)


PAIRS = """
[study]
description = "pairs"

[defaults]
date = "2024-02-22"
start = "16:00"
end = "17:00"
backend = "sumo"
scenario = "manhattan-background"
policy = "myopic"

[[runs]]
name = "traffic"
fleet = [1, 2000]

[[runs]]
name = "other-seed"
fleet = 2000
seed = 1
"""


def test_the_study_table_pairs_each_background_run_with_its_run_without_the_fleet(tmp_path):
    """Runs of one scenario, day, window and seed drove the same trips. With 2,000 taxis bg0 takes
    660 s (600 s without the fleet), bg1 680 s (700 s), bg2 is taken off the network, bg4 (800 s
    without) 5,000 s: at 16 h three trips in both, changes +60, -20, +4,200 (median +60, mean
    1,413.3; within 1 h in both: +20), one without the fleet only; bg3 departs after the window. The
    no-fleet run has no pair, nor the run of another seed (no run without the fleet of its trips)."""
    study = load_study(write_study(tmp_path / "s", PAIRS))
    t16 = 16 * 3600.0
    trips = {
        (1, 0): [
            ("bg0", t16, 600, ""),
            ("bg1", t16 + 10, 700, ""),
            ("bg2", t16 + 20, 500, ""),
            ("bg4", t16 + 30, 800, ""),
            ("bg3", t16 + 3600, 400, ""),
        ],
        (2000, 0): [
            ("bg0", t16, 660, ""),
            ("bg1", t16 + 10, 680, ""),
            ("bg2", t16 + 20, 900, "traci"),
            ("bg4", t16 + 30, 5000, ""),
            ("bg3", t16 + 3600, 900, ""),
        ],
        (2000, 1): [("bg0", t16, 100, "")],
    }
    names = {}
    volumes = background_volumes_of(next(iter(study.runs.values())))  # the runs are current: collect pairs them
    for name, config in study.runs.items():
        folder = study.runs_dir / name
        folder.mkdir(parents=True)
        (folder / "manifest.json").write_text(
            json.dumps(
                {
                    "config": config_identity(config),
                    "code_digest": code_digest(config.scenario, "sumo"),
                    "sumo": {"traffic": "background", "background_volumes": volumes.tolist()},
                }
            )
        )
        (folder / "summary.json").write_text("{}")
        write_tripinfo(folder, trips[config.fleet, config.seed])
        names[config.fleet, config.seed] = name
    table = collect(study).set_index("run")
    paired = table.loc[names[2000, 0], "background_paired"]
    assert list(paired) == ["16"]
    assert paired["16"] == pytest.approx(
        {
            "both": 3,
            "mean change [s]": 4240 / 3,
            "median change [s]": 60.0,
            "mean change, both within 1 h [s]": 20.0,
            "base only": 1,
            "run only": 0,
        }
    )
    assert table.loc[[names[1, 0], names[2000, 1]], "background_paired"].isna().all()


def test_bisection_finds_the_smallest_fleet_on_the_step_grid():
    """service(f) = f / 2000 reaches 0.7 first at f = 1400: probes 2000, 1000, then midpoints on the
    50-vehicle grid 1500, 1250, 1375, 1425 (or so) until the bracket is 1350 | 1400."""
    probed = []

    def service_at(fleet):
        probed.append(fleet)
        return fleet / 2000

    answer = bisect_fleet(service_at, 0.7, 1000, 2000, 50)
    assert answer.fleet == 1400 and answer.below == 1350
    assert probed[:2] == [2000, 1000] and all(f % 50 == 0 for f in probed) and len(probed) <= 8
    assert bisect_fleet(lambda f: 0.5, 0.7, 1000, 2000, 50).fleet is None
    assert bisect_fleet(lambda f: 0.9, 0.7, 1000, 2000, 50).fleet == 1000


def test_every_shipped_study_loads_and_its_runs_are_valid():
    """A study file committed under results/ with a bad field or an unknown scenario would fail
    only hours into its first run; each loads, and each run's options pass ``run``'s checks."""
    from ridepool_sumo.sim.simulation import validate

    folders = sorted(p.parent for p in (PROJECT_ROOT / "results").glob("*/study.toml"))
    assert [f.name for f in folders] == ["adlershof", "congestion", "paper", "sumo-twin"], "at most four, by design"
    for folder in folders:
        study = load_study(folder)
        assert study.runs, folder
        for config in study.runs.values():
            validate(config)


def test_a_study_whose_runs_all_fail_writes_its_report_and_exits_1(tmp_path, capsys, monkeypatch):
    """Every run failing is a report of failures and exit 1, not a traceback; a quick study with a
    value outside its domain is one line and writes nothing. (Runs in this process: where a run
    runs is the local executor's tests' business.)"""
    monkeypatch.setattr(study_cli, "make_executor", lambda *args: InThisProcess())
    folder = write_study(
        tmp_path / "s",
        TINY.replace('policy = ["myopic", "nm-rl+rl"]', 'policy = "myopic"\ninitial_positions = "/nonexistent.csv"'),
    )
    assert study_main(["run", str(folder), "--workers", "1", "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err
    report = (folder / "report.md").read_text()
    assert "1 failed" in report and "/nonexistent.csv" in report
    assert study_main(["run", str(folder), "--workers", "1", "--no-progress"]) == 1  # the table it wrote reads back
    quick = tmp_path / "q"
    assert study_main(["quick", str(quick), "--policies", "myopic", "--fleets", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{quick / 'study.toml'}: [[runs]] 'main': field 'fleet'" in err[0]
    assert not quick.exists()
