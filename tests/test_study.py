"""Studies: the grid file, reuse and failure records, both executors, the bisection, the report."""

from __future__ import annotations

import json
import multiprocessing
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from helpers import assert_drawn_png, write_tripinfo

import ridepool_sumo.apps.study.__main__ as study_cli
import ridepool_sumo.apps.study.report_paper as report_paper
from ridepool_sumo.apps.study.__main__ import main as study_main
from ridepool_sumo.apps.study.__main__ import run_study
from ridepool_sumo.apps.study.collect import collect, current_committed_rows, record_of, study_runs
from ridepool_sumo.apps.study.executors import (
    LocalExecutor,
    RayExecutor,
    RunFailure,
    RunTask,
    execute_task,
    run_packed,
    unpack_run,
)
from ridepool_sumo.apps.study.fleet_for import bisect_fleet, fleet_configs
from ridepool_sumo.apps.study.grid import StudyError, config_identity, load_study, run_name
from ridepool_sumo.apps.study.report import write_report
from ridepool_sumo.apps.study.runner import RunRecord, is_reusable, run_configs
from ridepool_sumo.results import read_run
from ridepool_sumo.run_config import RunConfig
from ridepool_sumo.scenario import PROJECT_ROOT

TINY = """
[study]
description = "tiny"

[defaults]
start = "17:00"
end = "17:10"
fleet = 60

[[runs]]
name = "main"
date = "2024-02-22"
policy = ["myopic", "nm-rl+rl"]
"""


def write_study(folder: Path, text: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "study.toml").write_text(text)
    return folder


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


class InThisProcess:
    """An executor that runs each task here, one after the other: for tests of what a study does
    with finished runs, not of where they run (the local executor's tests spawn processes)."""

    def run(self, tasks: list[RunTask]):
        for i, task in enumerate(tasks):
            yield i, execute_task(task)

    def close(self) -> None:
        """Nothing to end."""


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
    assert "1 stale (committed rows of older code" in report and "0 missing" in report
    rewritten = pd.read_csv(study.folder / "comparison.csv", dtype={"code_digest": str}).set_index("run")
    assert rewritten.loc[gone, "code_digest"] == "0123456789abcdef", "a report keeps the stale row's record"
    assert record_of({"backend": "sumo", "code_digest": "abc"}) == RunRecord(None, None, None)
    (study.folder / "comparison.csv").write_text("run;status\n")
    assert study_main(["report", str(study.folder)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1 and "comparison.csv: not a study table" in err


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
    for name, config in study.runs.items():
        folder = study.runs_dir / name
        folder.mkdir(parents=True)
        (folder / "manifest.json").write_text(
            json.dumps({"config": config_identity(config), "code_digest": "x", "sumo": {"traffic": "background"}})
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


CHILD_WITH_RUN = """
import sys
from ridepool_sumo.run_config import RunConfig
from ridepool_sumo.apps.study.executors import RunTask, start_run_process
process, _ = start_run_process(RunTask(RunConfig(date="2024-02-22", fleet=2000), sys.argv[1] + "/run"), sys.argv[1] + "/run.log", 0.1)
print(process.pid, flush=True)
process.join()
"""


def alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"  # a zombie has ended
    except FileNotFoundError:
        return False


def test_local_workers_end_when_the_study_is_killed(tmp_path):
    """SIGKILL the process that started a run (SIGTERM without Ctrl-C's process group): the run's
    process, busy with a full day, is gone within seconds instead of finishing it."""
    child = subprocess.Popen(
        [sys.executable, "-c", CHILD_WITH_RUN, str(tmp_path)], stdout=subprocess.PIPE, text=True, cwd=PROJECT_ROOT
    )
    worker = int(child.stdout.readline())
    child.kill()
    child.wait()
    deadline = time.monotonic() + 10.0
    while alive(worker) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not alive(worker)


def under_way(logs: list[Path], timeout_s: float = 60.0) -> bool:
    """Whether every run log has content (its run is under way) within ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not all(p.exists() and p.stat().st_size > 0 for p in logs):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def writer_of(log: Path) -> int | None:
    """The child process whose output goes to ``log``."""
    for child in multiprocessing.active_children():
        try:
            if os.readlink(f"/proc/{child.pid}/fd/1") == str(log):
                return child.pid
        except OSError:
            continue
    return None


def test_a_run_whose_process_dies_is_one_failed_run_and_the_others_go_on(tmp_path):
    """The first run's process is killed (SIGKILL, as an OOM kill) while it runs: that run is a
    failure naming the signal and its last log lines; the other two finish, one of them started
    in its place."""

    tasks = [
        RunTask(RunConfig(date="2024-02-22", start="17:00", end="17:05", fleet=20, seed=s), str(tmp_path / f"run{s}"))
        for s in range(3)
    ]
    victim: list[int] = []
    log = tmp_path / "run0.log"

    def kill_the_first_run() -> None:
        """Once the first run has logged (it is under way), SIGKILL the process writing its log."""
        if under_way([log]) and (pid := writer_of(log)) is not None:
            victim.append(pid)
            os.kill(pid, signal.SIGKILL)

    killer = threading.Thread(target=kill_the_first_run)
    killer.start()
    outcomes = dict(LocalExecutor(workers=2, poll_s=0.1).run(tasks))
    killer.join()
    assert victim
    failed = outcomes[0]
    assert isinstance(failed, RunFailure) and failed.error == "worker died: signal SIGKILL", failed
    assert "last log lines" in failed.traceback and (tmp_path / "run0.log").is_file()
    for i in (1, 2):
        folder, summary = outcomes[i]
        assert Path(folder).is_dir() and summary["checks"]["passed"] and not Path(f"{folder}.log").exists()


CHILD_WITH_STUDY = """
import sys
from ridepool_sumo.run_config import RunConfig
from ridepool_sumo.apps.study.executors import LocalExecutor, RunTask
tasks = [RunTask(RunConfig(date="2024-02-22", fleet=2000, seed=s), f"{sys.argv[1]}/run{s}") for s in (0, 1)]
print("started", flush=True)
for _ in LocalExecutor(2).run(tasks):
    pass
"""


def test_local_workers_end_when_the_study_alone_is_interrupted(tmp_path):
    """SIGINT to the study's process only (``kill -INT``, not Ctrl-C's process group), while its
    two workers run full days (a minute each here): the study ends within seconds and takes its
    workers with it, instead of waiting for their runs."""
    env = {**os.environ, "PYTHONPATH": str(PROJECT_ROOT)}
    child = subprocess.Popen(
        [sys.executable, "-c", CHILD_WITH_STUDY, str(tmp_path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        cwd=PROJECT_ROOT,
        env=env,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        assert child.stdout.readline().strip() == "started"
        assert under_way([tmp_path / "run0.log", tmp_path / "run1.log"]), "the workers are into their runs"
        workers = [int(p) for p in Path(f"/proc/{child.pid}/task/{child.pid}/children").read_text().split()]
        assert len(workers) >= 2, workers
        child.send_signal(signal.SIGINT)
        child.wait(timeout=20.0)
    finally:
        child.kill()  # a study that did not end takes its workers along (its pool's initializer)
    assert not list(tmp_path.glob("run*/summary.json")), "the runs were cut short, not finished"
    deadline = time.monotonic() + 10.0
    while any(alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(alive(w) for w in workers)


def test_a_remote_run_that_fails_ships_back_what_it_did(tmp_path, monkeypatch):
    """What a Ray worker does, in this process: a run that fails packs its ``<out>.failed/`` folder
    into the failure, which unpacks to the events and the error."""
    import ridepool_sumo.sim.controller as controller

    monkeypatch.setattr(controller, "MAX_DRAIN_S", 0.0)
    outcome = run_packed(
        RunTask(RunConfig(date="2024-02-22", start="17:00", end="17:10", fleet=60), str(tmp_path / "unused"))
    )
    assert isinstance(outcome, RunFailure) and "still have stops" in outcome.error and outcome.outputs
    folder = unpack_run(outcome.outputs, tmp_path / "run.failed", overwrite=False)
    tables, summary, _ = read_run(folder)
    assert summary["failed"] in outcome.error and len(tables["requests"]) == sum(summary["requests_by_status"].values())


@pytest.mark.slow
def test_ray_executor_gives_the_local_digests(tmp_path):
    """Slow, ~30 s: a local Ray starts and runs the study."""
    pytest.importorskip("ray")
    folder = write_study(tmp_path / "s", TINY)
    study = load_study(folder)
    local, remote = tmp_path / "local", tmp_path / "ray"
    run_configs(study.runs, local, LocalExecutor(workers=1), progress=False)
    executor = RayExecutor(workers=2)
    try:
        done = run_configs(study.runs, remote, executor, progress=False)
    finally:
        executor.close()
    assert sorted(done.ran) == sorted(study.runs) and not done.failed
    for name in study.runs:
        digests = [json.loads((root / name / "manifest.json").read_text())["event_digests"] for root in (local, remote)]
        assert digests[0] == digests[1] and len(digests[0]) == 6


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


def test_report_headlines_are_computed_from_the_table(tmp_path):
    """NM-RL serving 0.90 vs myopic 0.80 is +12.5 % of myopic (the paper's +8.4 % at 700 beside it,
    diff +4.1); R-RL's wait of 240 s vs NM-RL's 300 s is -20.0 %."""
    folder = write_study(tmp_path / "s", TINY)
    rows = []
    for variant, service, wait in (("myopic", 0.80, 330.0), ("nm-rl", 0.90, 300.0), ("nm-rl+rl", 0.95, 240.0)):
        for date in ("2024-02-22", "2024-02-23"):
            rows.append(
                {
                    "run": f"{variant}-{date}",
                    "blocks": "main",
                    "status": "ok",
                    "date": date,
                    "start": "00:00",
                    "end": "24:00",
                    "backend": "static",
                    "variant": variant,
                    "fleet": 700,
                    "seed": 0,
                    "rebalance_every_s": 30.0,
                    "values": "shipped",
                    "service_rate": service,
                    "mean_wait_s": wait,
                    "mean_in_vehicle_s": 1200.0,
                    "vmt_per_passenger_min": 8.0,
                    "relocation_vehicle_minutes": 0.0,
                    "served": 100,
                    "late_pickups": 0,
                    "late_dropoffs": 0,
                    "rejections_by_hour": json.dumps([0] * 24),
                    "checks_failed": "",
                    "wall_time_s": 1.0,
                    "code_digest": "x",
                }
            )
    report = write_report(load_study(folder), pd.DataFrame(rows)).read_text()
    matching = report.split("### NM-RL vs myopic")[1].split("###")[0]
    row = next(cells(line) for line in matching.splitlines() if line.startswith("|") and cells(line)[0] == "700")
    assert row[1:4] == ["+12.5", "+8.4", "+4.1"]
    rebalancing = report.split("### Rebalancing vs NM-RL")[1]
    wait_row = next(cells(line) for line in rebalancing.splitlines() if "R-RL" in line and "wait" in line)
    assert wait_row[2:5] == ["700: -20.0", "-20.0", "-27.3"]


def test_report_twin_and_value_sections_from_the_table(tmp_path):
    """Static: myopic 0.60, NM-RL 0.70 (+10 pp); SUMO: 0.55 and 0.63 (+8 pp): SUMO keeps 80 %.
    NM-RL on SUMO with a SUMO-learned table (0.61) is listed beside the shipped table's 0.63."""
    folder = write_study(tmp_path / "s", TINY)
    rows = []
    for backend, variant, values, service, block in (
        ("static", "myopic", "shipped", 0.60, "twin"),
        ("static", "nm-rl", "shipped", 0.70, "twin"),
        ("sumo", "myopic", "shipped", 0.55, "twin"),
        ("sumo", "nm-rl", "shipped", 0.63, "twin"),
        ("sumo", "nm-rl", "sumo-table", 0.61, "sumo-values"),
    ):
        rows.append(
            {
                "run": f"{backend}-{variant}-{values}",
                "blocks": block,
                "status": "ok",
                "date": "2024-02-22",
                "start": "16:00",
                "end": "20:00",
                "backend": backend,
                "variant": variant,
                "fleet": 700,
                "seed": 0,
                "rebalance_every_s": 30.0,
                "values": values,
                "service_rate": service,
                "mean_wait_s": 300.0,
                "mean_in_vehicle_s": 1200.0,
                "vmt_per_passenger_min": 8.0,
                "relocation_vehicle_minutes": 0.0,
                "served": 100,
                "late_pickups": 1,
                "late_dropoffs": 2,
                "rejections_by_hour": json.dumps([0] * 24),
                "checks_failed": "",
                "wall_time_s": 1.0,
                "code_digest": "x",
            }
        )
    report = write_report(load_study(folder), pd.DataFrame(rows)).read_text()
    gain = next(
        cells(line) for line in report.splitlines() if line.startswith("|") and cells(line)[:2] == ["700", "NM-RL"]
    )
    assert gain[2:] == ["+10.00 (1)", "+8.00 (1)", "80 %"]
    values = [cells(line) for line in report.split("## NM-RL on SUMO")[1].splitlines() if line.startswith("| sumo")]
    assert [(v[3], v[4]) for v in values] == [("shipped", "63.00"), ("sumo-table", "61.00")]
    assert (folder / "figures" / "twin_static_vs_sumo.png").is_file()


def test_report_background_by_hour_against_the_run_without_the_fleet(tmp_path):
    """Without the fleet 600 s at 16:00 and 1,000 s at 17:00; with it 660 s (+10.0 %) and 900 s
    (-10.0 %); over the window 840 s vs 800 s: 5.0 % longer, and the median 714 s vs 700 s: 2.0 %.
    The table's pairing of the fleet run with it is the paired table's one row (no-fleet: none).
    The volumes the runs drove (base x factor, the table's copy of their manifests), and no copy of
    a calibration that is not stored here."""
    folder = write_study(tmp_path / "s", TINY)
    base, factors = np.arange(24) * 1000.0, [1.0] * 17 + [1.2] * 7
    rows = []
    for fleet, variant, block, by_hour, mean, median in (
        (1, "myopic", "traffic-no-fleet", (600.0, 1000.0), 800.0, 700.0),
        (2000, "nm-rl", "traffic", (660.0, 900.0), 840.0, 714.0),
    ):
        hours = {
            f"{h}": {
                "trips_departed": 100,
                "trips_finished": 90,
                "trips_removed": 4,
                "mean_duration_s": d,
                "median_duration_s": d - 50.0,
                "mean_time_loss_s": 0.0,
            }
            for h, d in zip((16, 17), by_hour)
        }
        rows.append(
            {
                "run": f"bg-{fleet}",
                "blocks": block,
                "status": "ok",
                "date": "2024-02-22",
                "start": "16:00",
                "end": "18:00",
                "backend": "sumo",
                "scenario": "manhattan-background",
                "variant": variant,
                "fleet": fleet,
                "seed": 0,
                "rebalance_every_s": 30.0,
                "values": "shipped",
                "service_rate": 0.9,
                "mean_wait_s": 300.0,
                "mean_in_vehicle_s": 1200.0,
                "vmt_per_passenger_min": 8.0,
                "relocation_vehicle_minutes": 0.0,
                "served": 100,
                "late_pickups": 0,
                "late_dropoffs": 0,
                "plan_end_error_p50_s": 0.0,
                "rejections_by_hour": [0] * 24,
                "checks_failed": "",
                "wall_time_s": 60.0,
                "code_digest": "x",
                "background_trips": 200,
                "background_finished": 180,
                "background_removed": 8,
                "background_never_entered": 3 * fleet,
                "background_mean_duration_s": mean,
                "background_median_duration_s": median,
                "background_mean_time_loss_s": 0.0,
                "background_by_hour": hours,
                "teleports": 0,
                "gridlock_stopped_short": 0,
                "gridlock_removed": 0,
                "gridlock_removed_for_background": 0,
                "gridlock_rerouted": 0,
                "gridlock_let_in": 0,
                "sumo_stepping_s": 30.0,
                "traffic": "background",
                "background_volumes": base.tolist(),
                "background_factors": factors,
                "background_paired": None
                if fleet == 1
                else {
                    "16": {
                        "both": 85,
                        "mean change [s]": 30.4,
                        "median change [s]": 12.0,
                        "mean change, both within 1 h [s]": 8.0,
                        "base only": 5,
                        "run only": 2,
                    }
                },
            }
        )
    report = write_report(load_study(folder), pd.DataFrame(rows)).read_text()
    paired = [
        cells(line)
        for line in report.split("paired trip by trip")[1].split("Background trips an hour")[0].splitlines()
        if line.startswith("| manhattan-background")
    ]
    assert paired == [["manhattan-background", "NM-RL, 2,000", "16", "85", "12", "30", "8", "5", "2"]]
    assert (
        "makes the median background trip 2.0 % longer (714 s vs 700 s) and the mean background trip 5.0 % longer (840 s vs 800 s) than without the fleet"
        in report
    )
    runs = {
        c[1]: c
        for c in map(
            cells, report.split("Background traffic (")[1].split("Background trips by departure hour")[0].splitlines()
        )
        if len(c) > 6 and c[0] == "manhattan-background"
    }
    assert runs["NM-RL, 2,000"][2:5] == ["200", "180", "8"] and runs["NM-RL, 2,000"][5] == "6000"
    by_hour = {
        (c[1], c[2]): c
        for c in map(
            cells, report.split("Background trips by departure hour")[1].split("paired trip by trip")[0].splitlines()
        )
        if len(c) > 6 and c[0] == "manhattan-background"
    }
    assert by_hour[("NM-RL, 2,000", "16")][-1] == "10.0" and by_hour[("NM-RL, 2,000", "17")][-1] == "-10.0"
    assert by_hour[("Myopic, 1", "17")][-4:] == ["4", "950.0", "1000.0", ""]
    assert (folder / "figures" / "background_by_hour.png").is_file()
    drove = [
        cells(line)
        for line in report.split("Background trips an hour the runs drove")[1]
        .split("Wall time per window hour")[0]
        .splitlines()
        if line.startswith("| manhattan-background")
    ]
    assert drove == [["manhattan-background", "16,000", "20,400", "no"]]  # not the scenario's base volumes


def cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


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


THREE_RUNS = TINY.replace('policy = ["myopic", "nm-rl+rl"]', 'policy = "myopic"\nseed = [0, 1, 2]')


@pytest.mark.slow
@pytest.mark.parametrize("kill_after_s", [3.0, 7.0, 11.0], ids=["early", "mid", "late"])
def test_a_study_killed_at_any_moment_loses_and_repeats_nothing_that_finished(tmp_path, kill_after_s):
    """``study run`` SIGKILLed (with its run processes) at a moment inside its three runs, then run
    again: every run that had finished is kept as it was (same manifest, not run again) and the
    others are run, so the study ends whole. (Slow: three kill points, each a study and a rerun.)"""
    folder = write_study(tmp_path / "s", THREE_RUNS)
    env = {**os.environ, "PYTHONPATH": str(PROJECT_ROOT)}
    cmd = [sys.executable, "-m", "ridepool_sumo.study", "run", str(folder), "--workers", "1", "--no-progress"]
    child = subprocess.Popen(
        cmd, cwd=PROJECT_ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    time.sleep(kill_after_s)
    os.killpg(child.pid, signal.SIGKILL)
    child.wait()
    runs = folder / "runs"
    finished = {p.name: (p / "manifest.json").read_text() for p in runs.glob("*") if (p / "manifest.json").is_file()}
    again = subprocess.run(cmd, cwd=PROJECT_ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    assert f"{3 - len(finished)} ran, {len(finished)} reused" in again.stderr, again.stderr[-2000:]
    for name, manifest in finished.items():
        assert (runs / name / "manifest.json").read_text() == manifest
    assert len([p for p in runs.glob("*") if (p / "manifest.json").is_file()]) == 3


def test_the_realised_vs_data_section_with_no_measured_run_is_empty_not_an_error():
    """A traffic study whose background runs are all stale or missing has no edgeData rows: the
    section is left out (an empty selection once made pandas drop every column)."""
    from ridepool_sumo.apps.study.report_traffic import TrafficSections

    class Lines(TrafficSections):
        def __init__(self):
            self.lines = []

        def add(self, *lines):
            self.lines += lines

    columns = {"world": ["manhattan-background"], "variant": ["myopic"], "fleet": [2000], "start": ["17:00"]}
    measured = pd.DataFrame(
        {**columns, "end": ["18:00"], "realised_vs_data": [{"17": [0.9, 1.0, 1.1, 0.8, 0.95, 1.2]}]}
    )
    for rows, expect in ((measured.iloc[:0], 0), (measured.assign(realised_vs_data=[float("nan")]), 0), (measured, 1)):
        report = Lines()
        report.realised_vs_data(rows)
        assert sum("| 17" in str(line) or "17 " in str(line) for line in report.lines) >= expect
        assert bool(report.lines) == bool(expect)


def test_a_day_of_measured_hours_gets_the_by_hour_figure(tmp_path):
    """A run of a day (kept by clock hour) is drawn hour by hour (routes and links, each with its
    band); a run of one hour is not."""
    from helpers import assert_drawn_png

    columns = {"world": ["manhattan-background"] * 2, "variant": ["myopic"] * 2, "fleet": [2000] * 2}
    day = {f"{h:02d}": [0.95, 1.0 + h / 100, 1.05, 0.9, 1.01, 1.1] for h in range(24)}
    rows = pd.DataFrame(
        {
            **columns,
            "start": ["00:00", "17:00"],
            "end": ["24:00", "18:00"],
            "realised_vs_data": [day, {"17": [0.9, 1.0, 1.1, 0.8, 0.95, 1.2]}],
        }
    )
    report = sections_in(tmp_path)
    report.realised_vs_data(rows.iloc[1:])
    assert report.drawn == []
    report.realised_vs_data(rows)
    assert report.drawn == ["match_by_hour.png"]
    assert_drawn_png(tmp_path / "match_by_hour.png")


def test_a_window_by_hour_puts_the_runs_side_by_side(tmp_path):
    """Each run's hourly service and late shares in one cell per hour, in per cent, a run that did
    not cover an hour left blank, and a figure named by the window."""
    from helpers import assert_drawn_png

    def hours(late: float, first: int) -> dict:
        return {
            f"{h:02d}": {
                "requests": 100 + h,
                "service_rate": 1.0 - late,
                "late_pickup_share": late,
                "late_dropoff_share": 2 * late,
            }
            for h in range(first, 20)
        }

    rows = pd.DataFrame(
        {
            "world": ["static", "manhattan-background"],
            "variant": ["myopic", "nm-rl"],
            "kpis_by_hour": [hours(0.0, 16), hours(0.01, 17)],
        }
    )
    report = sections_in(tmp_path)
    report.window_by_hour(rows, "16:00", "20:00")
    table = next(line for line in report.lines if "manhattan-background, NM-RL" in str(line))
    header, _, *body = table.splitlines()
    assert [c.strip() for c in header.strip("|").split("|")] == [
        "hour",
        "manhattan-background, NM-RL",
        "static, Myopic",
    ]
    cells = {r.strip("|").split("|")[0].strip(): [c.strip() for c in r.strip("|").split("|")[1:]] for r in body}
    assert cells["17"] == ["99.0 / 1.0 / 2.0", "100.0 / 0.0 / 0.0"]
    assert cells["16"] == ["", "100.0 / 0.0 / 0.0"]
    assert list(cells) == ["16", "17", "18", "19"]
    assert report.drawn == ["by_hour_1600-2000.png"]
    assert_drawn_png(tmp_path / "by_hour_1600-2000.png")


def sections_in(folder):
    """The traffic sections writing figures into ``folder``, recording lines and figure names."""
    from ridepool_sumo.apps.study.report_traffic import TrafficSections

    class Recording(TrafficSections):
        def __init__(self):
            self.lines, self.figures, self.drawn = [], folder, []

        def add(self, *lines):
            self.lines += lines

        def figure(self, path, caption):
            self.drawn.append(path.name)

    return Recording()


def test_the_table_keeps_by_hour_the_traffic_runs_of_two_hours_or_more():
    from ridepool_sumo.apps.study.collect import by_hour
    from ridepool_sumo.run_config import RunConfig

    def window(start: str, end: str) -> RunConfig:
        return RunConfig(date="2024-02-22", start=start, end=end)

    evening, peak = window("16:00", "20:00"), window("17:00", "18:00")
    assert by_hour(evening, ["traffic-plus-20"]) and by_hour(window("00:00", "24:00"), ["traffic-day"])
    assert not by_hour(peak, ["traffic-planning"]), "one hour: its row says it all"
    assert not by_hour(evening, ["twin"]), "not a traffic block"
