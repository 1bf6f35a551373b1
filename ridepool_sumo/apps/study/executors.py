"""Where runs execute: a local process pool (default) or a Ray cluster.

Both take :class:`RunTask` s and yield ``(index, outcome)`` as runs finish, where the outcome is
``(folder, summary)`` or the exception that ended the run, so one failure never stops the rest.
A run is a pure function of its config, so the executor changes where it runs, never what it gives.

Ray workers need the package (same code), the data directory (``$RIDEPOOL_DATA`` or
``../shared/data`` beside their checkout) and a writable cache; they write each run to a local
temporary folder and ship it back whole (a failed run its ``<out>.failed/`` folder), so the
cluster needs no shared file system.
"""

from __future__ import annotations

import dataclasses
import io
import logging
import multiprocessing
import multiprocessing.connection
import os
import signal
import tarfile
import tempfile
import traceback
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from ridepool_sumo.errors import UsageError
from ridepool_sumo.paths import CACHE_ENV, DATA_ENV, atomic_folder
from ridepool_sumo.processes import die_with_parent, kill_children
from ridepool_sumo.run_config import RunConfig
from ridepool_sumo.sim.simulation import execute_run, failed_run_folder


@dataclass(frozen=True)
class RunTask:
    config: RunConfig
    out: str
    overwrite: bool = False


@dataclass(frozen=True)
class RunFailure:
    """Why a run ended early, as plain text: any exception travels back from any worker."""

    error: str  # "Type: first line of the message"
    traceback: str
    outputs: bytes | None = None  # a remote run's ``<out>.failed/`` folder, packed (see run_packed)


Outcome = tuple[str, dict] | RunFailure


def execute_task(task: RunTask) -> tuple[str, dict] | RunFailure:
    """Run one task in this process; returns (run folder, summary) or the failure."""
    try:
        folder, summary = execute_run(task.config, Path(task.out), overwrite=task.overwrite, progress=False)
    except Exception as exc:  # recorded as the run's failure; the other runs go on
        return RunFailure(f"{type(exc).__name__}: {exc}".splitlines()[0], "".join(traceback.format_exception(exc)))
    return str(folder), summary


def lost(exc: BaseException) -> RunFailure:
    """A remote worker that died (crash, killed) rather than failed."""
    return RunFailure(
        f"worker lost: {type(exc).__name__}: {exc}".splitlines()[0], "".join(traceback.format_exception(exc))
    )


def died(exitcode: int, log: Path) -> RunFailure:
    """A local run whose process ended without an outcome: its signal (SIGSEGV, SIGKILL: an OOM
    kill or ``kill -9``) or exit code, and the last lines it logged."""
    cause = f"signal {signal.Signals(-exitcode).name}" if exitcode < 0 else f"exit code {exitcode}"
    tail = log.read_text(errors="replace").splitlines()[-LOG_TAIL:] if log.is_file() else []
    return RunFailure(f"worker died: {cause}", "last log lines:\n" + "\n".join(tail))


LOG_TAIL = 20


def _run_in_child(task: RunTask, conn, log: str, parent: int, poll_s: float) -> None:
    """A run's own process: its output (SUMO's included) to its log; the outcome back through ``conn``."""
    die_with_parent(parent, poll_s)
    fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s", force=True)
    conn.send(execute_task(task))
    conn.close()


def start_run_process(task: RunTask, log: Path, poll_s: float = 1.0):
    """A fresh (spawned) process for one run that ends with this one; returns (process, connection)."""
    ctx = multiprocessing.get_context("spawn")
    receive, send = ctx.Pipe(duplex=False)
    process = ctx.Process(target=_run_in_child, args=(task, send, str(log), os.getpid(), poll_s), daemon=False)
    process.start()
    send.close()
    return process, receive


def _received(conn) -> Outcome | None:
    """What a run's process sent, or None when it died first (its end of the pipe closed unwritten)."""
    try:
        return conn.recv() if conn.poll() else None
    except EOFError:
        return None


class LocalExecutor:
    """Each run in a fresh process of its own, ``workers`` at a time, all ending with the study:
    a run whose process dies (a libsumo crash, an OOM kill, ``kill -9``) is that run's failure, with
    its signal and last log lines (``<run>.log``), and the other runs go on."""

    def __init__(self, workers: int | None = None, poll_s: float = 1.0):
        self.workers = max(1, workers or (os.cpu_count() or 1))
        self.poll_s = poll_s

    def run(self, tasks: list[RunTask]) -> Iterator[tuple[int, Outcome]]:
        pending = list(enumerate(tasks))
        running: dict[int, tuple] = {}  # index -> (process, connection, log)
        try:
            while pending or running:
                while pending and len(running) < self.workers:
                    i, task = pending.pop(0)
                    log = Path(f"{task.out}.log")
                    log.parent.mkdir(parents=True, exist_ok=True)
                    running[i] = (*start_run_process(task, log, self.poll_s), log)
                ready = multiprocessing.connection.wait(
                    [c for _, c, _ in running.values()] + [p.sentinel for p, _, _ in running.values()]
                )
                for i in [i for i, (p, c, _) in running.items() if c in ready or p.sentinel in ready]:
                    process, conn, log = running.pop(i)
                    outcome = _received(conn)
                    process.join()
                    conn.close()
                    if outcome is None:
                        yield i, died(process.exitcode, log)
                        continue
                    log.unlink(missing_ok=True)
                    yield i, outcome
        except BaseException:
            # SIGINT to this process alone (not Ctrl-C's process group) leaves the runs going,
            # 45 min at the evening peak: they end with the study
            kill_children()
            raise

    def close(self) -> None:
        """Nothing outlives :meth:`run` here."""


def run_packed(task: RunTask) -> tuple[bytes, dict] | RunFailure:
    """Run into a local temporary folder and return it as a tar archive (for remote workers)."""
    with tempfile.TemporaryDirectory(prefix="ridepool-run-") as tmp:
        outcome = execute_task(RunTask(task.config, str(Path(tmp) / "run"), overwrite=True))
        if isinstance(outcome, RunFailure):
            failed = failed_run_folder(Path(tmp) / "run")
            return dataclasses.replace(outcome, outputs=pack(failed)) if failed.is_dir() else outcome
        folder, summary = outcome
        return pack(Path(folder)), summary


def pack(folder: Path) -> bytes:
    """``folder`` as a tar archive in memory (what a remote worker ships back)."""
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w") as tar:
        tar.add(folder, arcname=".")
    return buffer.getvalue()


def unpack_run(archive: bytes, out: Path, overwrite: bool) -> Path:
    """Put a shipped run folder at ``out`` whole (unpacked beside it, then renamed)."""
    with atomic_folder(out, overwrite) as tmp, tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        tar.extractall(tmp, filter="data")
    return out


class RayExecutor:
    """Runs as Ray tasks (one CPU each). ``address=None`` starts a local Ray with ``workers`` CPUs
    and passes it this process's data and cache settings; ``"auto"`` or ``HOST:PORT`` joins an
    existing cluster, whose workers use their own."""

    def __init__(self, address: str | None = None, workers: int | None = None):
        try:
            import ray
        except ImportError:
            raise UsageError('--executor ray needs Ray: pip install -e ".[ray]"') from None
        self.ray = ray
        self.started_here = not ray.is_initialized()
        if self.started_here:
            if address is None:
                env = {k: os.environ[k] for k in (DATA_ENV, CACHE_ENV) if k in os.environ}
                ray.init(
                    num_cpus=workers or os.cpu_count(),
                    runtime_env={"env_vars": env},
                    include_dashboard=False,
                    log_to_driver=False,
                )
            else:
                ray.init(address=address, log_to_driver=False)

    def run(self, tasks: list[RunTask]) -> Iterator[tuple[int, Outcome]]:
        remote = self.ray.remote(num_cpus=1, max_retries=0)(run_packed)
        pending = {remote.remote(task): i for i, task in enumerate(tasks)}
        while pending:
            done, _ = self.ray.wait(list(pending), num_returns=1)
            i = pending.pop(done[0])
            try:
                outcome = self.ray.get(done[0])
            except Exception as exc:  # the worker died or Ray lost the task
                yield i, lost(exc)
                continue
            if isinstance(outcome, RunFailure):
                if outcome.outputs is not None:
                    unpack_run(outcome.outputs, failed_run_folder(Path(tasks[i].out)), overwrite=True)
                yield i, dataclasses.replace(outcome, outputs=None)
            else:
                archive, summary = outcome
                yield i, (str(unpack_run(archive, Path(tasks[i].out), tasks[i].overwrite)), summary)

    def close(self) -> None:
        if self.started_here:
            self.ray.shutdown()


def make_executor(name: str, workers: int | None = None, address: str | None = None):
    if name == "local":
        return LocalExecutor(workers)
    if name == "ray":
        return RayExecutor(address, workers)
    raise ValueError(f"unknown executor {name!r}; available: local, ray")
