"""Run what a study is missing: reuse finished runs, record failures, show progress.

A run folder is reused when its manifest has the same config (less the data directory), the
same code digest (:func:`ridepool_sumo.results.code_digest`: the code and its own scenario's
files, so that a scenario added to a study keeps the runs of the others) and, for a run with background
traffic, the background volumes its scenario gives now (they follow the data's hourly link times,
an input that is in neither: new data makes the run stale). A run that fails leaves
``runs/<name>.failed.json`` (config, error, traceback), and its outputs until the error in
``runs/<name>.failed/``, and the others go on; the next ``study run`` tries it again.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable, Collection, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ridepool_sumo.apps.study.executors import RunFailure, RunTask
from ridepool_sumo.apps.study.grid import config_identity
from ridepool_sumo.errors import UsageError
from ridepool_sumo.results import code_digest
from ridepool_sumo.run_config import RunConfig
from ridepool_sumo.traffic.trips import window_hours

log = logging.getLogger(__name__)
FAILED_SUFFIX = ".failed.json"


@dataclass
class Progress:
    """What one call did: run names by outcome."""

    reused: list[str] = field(default_factory=list)
    committed: list[str] = field(default_factory=list)  # no run folder here, a current row in comparison.csv
    ran: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)  # name -> error line

    def line(self) -> str:
        return f"{len(self.ran)} ran, {len(self.reused)} reused, {len(self.committed)} from the committed table, {len(self.failed)} failed"


def failure_file(runs_dir: Path, name: str) -> Path:
    return Path(runs_dir) / f"{name}{FAILED_SUFFIX}"


VolumesOf = Callable[[RunConfig], "np.ndarray | None"]
"""The 24 base background volumes a run of this config would drive now (None: its scenario does not build here)."""


@dataclass(frozen=True)
class RunRecord:
    """What decides whether a finished run is still the run its config would make now: read from
    its manifest, or from its row in the study's committed ``comparison.csv`` when the run folder
    is not on this machine (run folders are not committed)."""

    code_digest: str | None
    traffic: str | None  # the SUMO traffic mode; None for a static run
    background_volumes: list[float] | None  # the 24 base volumes it drove

    @classmethod
    def of_manifest(cls, manifest: dict) -> RunRecord:
        sumo = manifest.get("sumo") or {}
        return cls(manifest.get("code_digest"), sumo.get("traffic"), sumo.get("background_volumes"))

    def is_current(self, config: RunConfig, digest: str, volumes_of: VolumesOf | None = None) -> bool:
        if self.code_digest != digest:
            return False
        if self.traffic != "background":
            return True
        used, now = self.background_volumes, (volumes_of or background_volumes_of)(config)
        hours = window_hours(*config.window_s())
        return used is not None and now is not None and all(used[h] == now[h] for h in hours)


def is_reusable(folder: Path, config: RunConfig, digest: str, volumes_of: VolumesOf | None = None) -> bool:
    try:
        manifest = json.loads((folder / "manifest.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    same_config = {k: v for k, v in manifest.get("config", {}).items() if k != "data_dir"} == config_identity(config)
    return same_config and RunRecord.of_manifest(manifest).is_current(config, digest, volumes_of)


def background_volumes_of(config: RunConfig) -> np.ndarray | None:
    """The base volumes a run of ``config`` would drive now (a scenario edit changes them)."""
    from ridepool_sumo.scenario import build_scenario
    from ridepool_sumo.traffic.volumes import background_volumes

    try:
        return background_volumes(build_scenario(config.scenario, config.data_dir))
    except UsageError:
        return None


def code_digests(configs: Iterable[RunConfig]) -> dict[tuple[str, str], str]:
    """The code digest a run of each (scenario, backend) among ``configs`` would have now."""
    return {key: code_digest(*key) for key in sorted({(c.scenario, c.backend) for c in configs})}


def run_configs(
    configs: Mapping[str, RunConfig],
    runs_dir: Path,
    executor,
    desc: str = "runs",
    progress: bool = True,
    committed: Collection[str] = (),
) -> Progress:
    """Make sure ``runs_dir/<name>`` is a finished run of each config, unless it is in
    ``committed`` (the runs whose rows in the study's committed table are current: a run whose
    folder is not here, or is of older code whose results ``tools/verify_committed.py`` found
    unchanged); returns what it did."""
    runs_dir = Path(runs_dir)
    runs_dir.mkdir(parents=True, exist_ok=True)
    digests = code_digests(configs.values())
    done = Progress()
    todo: list[tuple[str, RunTask]] = []
    for name, config in configs.items():
        folder, digest = runs_dir / name, digests[config.scenario, config.backend]
        if is_reusable(folder, config, digest):
            done.reused.append(name)
        elif name in committed:  # no folder here, or one of older code whose row was re-stamped
            done.committed.append(name)
        else:
            todo.append((name, RunTask(config, str(folder), overwrite=True)))
    log.info(
        "%s: %d to run, %d reused, %d in the committed table only (code %s)",
        desc,
        len(todo),
        len(done.reused),
        len(done.committed),
        ", ".join(digests.values()),
    )
    if not todo:
        return done
    bar = tqdm(
        total=len(configs),
        initial=len(done.reused) + len(done.committed),
        desc=desc,
        unit="run",
        disable=not progress,
        smoothing=0.0,
    )
    t0 = time.perf_counter()
    try:
        for i, outcome in executor.run([task for _, task in todo]):
            name, task = todo[i]
            if isinstance(outcome, RunFailure):
                done.failed[name] = record_failure(
                    runs_dir, name, task.config, outcome, digests[task.config.scenario, task.config.backend]
                )
                log.error("run %s failed: %s", name, done.failed[name])
            else:
                failure_file(runs_dir, name).unlink(missing_ok=True)
                done.ran.append(name)
                rate = outcome[1].get("service_rate")
                log.info(
                    "run %s done in %.0f s (service %s)",
                    name,
                    outcome[1]["wall_time_s"],
                    "-" if rate is None else f"{rate:.2%}",
                )
            bar.update(1)
    finally:
        bar.close()
    log.info("%s: %s in %.0f s", desc, done.line(), time.perf_counter() - t0)
    return done


def record_failure(runs_dir: Path, name: str, config: RunConfig, failure: RunFailure, digest: str) -> str:
    """Write the failure record beside the run folders; returns the one-line error."""
    record = {
        "run": name,
        "config": config_identity(config),
        "error": failure.error,
        "traceback": failure.traceback,
        "code_digest": digest,
        "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    failure_file(runs_dir, name).write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    return failure.error
