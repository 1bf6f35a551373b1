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

import concurrent.futures
import dataclasses
import io
import multiprocessing
import os
import tarfile
import tempfile
import threading
import time
import traceback
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from ridepool_sumo.errors import UsageError
from ridepool_sumo.paths import CACHE_ENV, DATA_ENV, atomic_folder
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
    """A worker that died (crash, killed) rather than failed."""
    return RunFailure(
        f"worker lost: {type(exc).__name__}: {exc}".splitlines()[0], "".join(traceback.format_exception(exc))
    )


def kill_children() -> None:
    """End at once the processes this one started (a pool's workers, a worker's own)."""
    for child in multiprocessing.active_children():
        child.kill()


def _die_with_parent(parent: int, poll_s: float) -> None:
    """Pool initializer: end this worker, and the processes it started, once ``parent`` is gone.

    A pool's workers outlive a study killed by SIGTERM (only Ctrl-C reaches the whole process
    group): they finished their runs 15 min later and would have replaced the newer study's run
    folders with older code's."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_s)
        kill_children()
        os._exit(1)

    threading.Thread(target=watch, name="die-with-parent", daemon=True).start()


def local_pool(workers: int, poll_s: float = 1.0) -> concurrent.futures.ProcessPoolExecutor:
    """Fresh processes (spawned: no state inherited from the caller) that end with this one."""
    return concurrent.futures.ProcessPoolExecutor(
        max_workers=workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_die_with_parent,
        initargs=(os.getpid(), poll_s),
    )


class LocalExecutor:
    """A pool of fresh processes on this machine that dies with the study."""

    def __init__(self, workers: int | None = None):
        self.workers = max(1, workers or (os.cpu_count() or 1))

    def run(self, tasks: list[RunTask]) -> Iterator[tuple[int, Outcome]]:
        if self.workers == 1:
            for i, task in enumerate(tasks):
                yield i, execute_task(task)
            return
        with local_pool(min(self.workers, len(tasks)) or 1) as pool:
            try:
                futures = {pool.submit(execute_task, task): i for i, task in enumerate(tasks)}
                for future in concurrent.futures.as_completed(futures):
                    exc = future.exception()
                    yield futures[future], lost(exc) if exc is not None else future.result()
            except BaseException:
                # SIGINT to this process alone (not Ctrl-C's process group) leaves the workers
                # running, and leaving the pool would wait for their runs, 45 min at the evening peak
                kill_children()
                pool.shutdown(wait=False, cancel_futures=True)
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
