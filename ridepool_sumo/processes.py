"""Processes that end with the process that started them.

A run killed from outside (``kill -9``, an OOM kill, a study's Ctrl-C that kills its runs) cannot
clean up, so every process this package starts watches its parent and ends itself, and the
processes it started, once the parent is gone: no planning-time rebuild or calibration worker
outlives the run it worked for.
"""

from __future__ import annotations

import concurrent.futures
import multiprocessing
import os
import threading
import time
from collections.abc import Callable
from multiprocessing.context import BaseContext

PARENT_POLL_S = 1.0


def kill_children() -> None:
    """End at once the processes this one started."""
    for child in multiprocessing.active_children():
        child.kill()


def die_with_parent(parent: int, poll_s: float = PARENT_POLL_S) -> None:
    """End this process, and the processes it started, once ``parent`` is gone (a thread polls)."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_s)
        kill_children()
        os._exit(1)

    threading.Thread(target=watch, name="die-with-parent", daemon=True).start()


def _start_worker(parent: int, initializer: Callable[..., None] | None, initargs: tuple) -> None:
    die_with_parent(parent)
    if initializer is not None:
        initializer(*initargs)


def worker_pool(
    max_workers: int,
    mp_context: BaseContext | None = None,
    initializer: Callable[..., None] | None = None,
    initargs: tuple = (),
) -> concurrent.futures.ProcessPoolExecutor:
    """A process pool whose workers end with this process (see the module docstring)."""
    return concurrent.futures.ProcessPoolExecutor(
        max_workers,
        mp_context=mp_context,
        initializer=_start_worker,
        initargs=(os.getpid(), initializer, initargs),
    )
