"""Worker processes end with the process that started them, however it ends."""

from __future__ import annotations

import multiprocessing
import os
import signal
import time
from pathlib import Path

from ridepool_sumo.processes import worker_pool


def _pool_owner(conn) -> None:
    """Stands for a run: a worker pool with one busy worker, then it waits to be killed."""
    pool = worker_pool(1)
    pool.submit(time.sleep, 0.0).result()  # the worker is up
    conn.send(pool.submit(os.getpid).result())
    time.sleep(120.0)


def _alive(pid: int) -> bool:
    """Running, not a zombie nobody has reaped yet."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state not in ("Z", "X")


def test_a_pool_worker_ends_when_the_process_that_owns_the_pool_is_killed():
    """SIGKILL lets the owner clean up nothing (a study ending its runs, an OOM kill): its worker
    notices within a second or two and ends itself, instead of rebuilding travel times for nobody."""
    ctx = multiprocessing.get_context("spawn")
    receive, send = ctx.Pipe(duplex=False)
    owner = ctx.Process(target=_pool_owner, args=(send,))
    owner.start()
    assert receive.poll(60.0)
    worker = receive.recv()
    assert worker != owner.pid and _alive(worker)
    os.kill(owner.pid, signal.SIGKILL)
    owner.join()
    deadline = time.monotonic() + 10.0
    while _alive(worker) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _alive(worker)
