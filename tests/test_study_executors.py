"""Where a study's runs run: local worker processes (killed, interrupted, dying) and Ray."""

from __future__ import annotations

import json
import multiprocessing
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from study_helpers import TINY, write_study

from ridepool_sumo.apps.study.executors import (
    LocalExecutor,
    RayExecutor,
    RunFailure,
    RunTask,
    run_packed,
    unpack_run,
)
from ridepool_sumo.apps.study.grid import load_study
from ridepool_sumo.apps.study.runner import run_configs
from ridepool_sumo.results import read_run
from ridepool_sumo.run_config import RunConfig
from ridepool_sumo.scenario import PROJECT_ROOT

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
