"""Where runs execute: a local process pool (default) or a Ray cluster.

Both take :class:`RunTask` s and yield ``(index, outcome)`` as runs finish, where the outcome is
``(folder, summary)`` or the exception that ended the run, so one failure never stops the rest.
A run is a pure function of its config, so the executor changes where it runs, never what it gives.

Ray workers need the package (same code), the data directory (``$RIDEPOOL_DATA`` or
``../shared/data`` beside their checkout) and a writable cache; they write each run to a local
temporary folder and ship it back whole, so the cluster needs no shared file system.
"""

from __future__ import annotations

import concurrent.futures
import io
import multiprocessing
import os
import shutil
import tarfile
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from ridepool_sumo.data.errors import UsageError
from ridepool_sumo.paths import CACHE_ENV, DATA_ENV, usual_mode
from ridepool_sumo.sim.simulation import RunConfig, execute_run

Outcome = tuple[str, dict] | BaseException


@dataclass(frozen=True)
class RunTask:
    config: RunConfig
    out: str
    overwrite: bool = False


def execute_task(task: RunTask) -> tuple[str, dict]:
    """Run one task in this process; returns (run folder, summary)."""
    folder, summary = execute_run(task.config, Path(task.out), overwrite=task.overwrite, progress=False)
    return str(folder), summary


class LocalExecutor:
    """A pool of fresh processes on this machine (spawned: no state inherited from the caller)."""

    def __init__(self, workers: int | None = None):
        self.workers = max(1, workers or (os.cpu_count() or 1))

    def run(self, tasks: list[RunTask]) -> Iterator[tuple[int, Outcome]]:
        if self.workers == 1:
            for i, task in enumerate(tasks):
                yield i, _call(task)
            return
        context = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(max_workers=min(self.workers, len(tasks)) or 1, mp_context=context) as pool:
            futures = {pool.submit(execute_task, task): i for i, task in enumerate(tasks)}
            for future in concurrent.futures.as_completed(futures):
                exc = future.exception()
                yield futures[future], exc if exc is not None else future.result()

    def close(self) -> None:
        """Nothing outlives :meth:`run` here."""


def _call(task: RunTask) -> Outcome:
    try:
        return execute_task(task)
    except Exception as exc:  # recorded as the run's failure by the caller
        return exc


def run_packed(task: RunTask) -> tuple[bytes, dict]:
    """Run into a local temporary folder and return it as a tar archive (for remote workers)."""
    with tempfile.TemporaryDirectory(prefix="ridepool-run-") as tmp:
        folder, summary = execute_task(RunTask(task.config, str(Path(tmp) / "run"), overwrite=True))
        buffer = io.BytesIO()
        with tarfile.open(fileobj=buffer, mode="w") as tar:
            tar.add(folder, arcname=".")
        return buffer.getvalue(), summary


def unpack_run(archive: bytes, out: Path, overwrite: bool) -> Path:
    """Put a shipped run folder at ``out`` whole (unpacked beside it, then renamed)."""
    out = Path(out)
    if out.exists() and not overwrite:
        raise FileExistsError(f"run folder {out} exists")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = usual_mode(Path(tempfile.mkdtemp(prefix=out.name + ".tmp-", dir=out.parent)))
    try:
        with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
            tar.extractall(tmp, filter="data")
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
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
                ray.init(num_cpus=workers or os.cpu_count(), runtime_env={"env_vars": env}, include_dashboard=False, log_to_driver=False)
            else:
                ray.init(address=address, log_to_driver=False)

    def run(self, tasks: list[RunTask]) -> Iterator[tuple[int, Outcome]]:
        remote = self.ray.remote(num_cpus=1, max_retries=0)(run_packed)
        pending = {remote.remote(task): i for i, task in enumerate(tasks)}
        while pending:
            done, _ = self.ray.wait(list(pending), num_returns=1)
            i = pending.pop(done[0])
            try:
                archive, summary = self.ray.get(done[0])
                yield i, (str(unpack_run(archive, Path(tasks[i].out), tasks[i].overwrite)), summary)
            except Exception as exc:
                yield i, getattr(exc, "cause", None) or exc

    def close(self) -> None:
        if self.started_here:
            self.ray.shutdown()


def make_executor(name: str, workers: int | None = None, address: str | None = None):
    if name == "local":
        return LocalExecutor(workers)
    if name == "ray":
        return RayExecutor(address, workers)
    raise ValueError(f"unknown executor {name!r}; available: local, ray")
