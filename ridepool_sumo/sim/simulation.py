"""One simulation: a pure function of its :class:`RunConfig` to a run folder.

:func:`execute_run` loads the inputs and the day's demand, builds the policy, rebalancer and backend
(:func:`prepare_run` does all but the backend), runs the controller, checks the books and writes
the folder (events, summary, manifest) atomically; a run that stops on an error leaves what it did
until then in ``<out>.failed/`` (:func:`failed_run_folder`). The ``run`` command, studies and learning all
call it.
"""

from __future__ import annotations

import logging
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ridepool_sumo.audit import audit_books
from ridepool_sumo.core.params import ServiceParams
from ridepool_sumo.data.calibrated import DAILY_FILE, HOURLY_FILE, SAMPLE_FILE, TOP_ZONES_FILE
from ridepool_sumo.data.day import demand_for_day
from ridepool_sumo.data.requests import load_requests
from ridepool_sumo.errors import DataError, UsageError, read_csv_table
from ridepool_sumo.inputs import Inputs, load_inputs
from ridepool_sumo.learning.values_io import LAMBDA_KEY, load_values, shipped_values
from ridepool_sumo.metrics import summarize
from ridepool_sumo.network import TravelTimes
from ridepool_sumo.network.hourly import HourlyTravelTimes
from ridepool_sumo.paths import data_file, sha256_of, usual_mode
from ridepool_sumo.policies import make_policy
from ridepool_sumo.policies.base import MatchingPolicy
from ridepool_sumo.policies.rebalancing import Rebalancer, make_rebalancer
from ridepool_sumo.results import code_digest, data_checksums, git_commit, package_versions, write_run
from ridepool_sumo.run_config import RunConfig, parse_date
from ridepool_sumo.scenario.build import SCENARIOS_DIR
from ridepool_sumo.scenario.spec import read_closures, read_spec
from ridepool_sumo.sim.controller import Controller, RunAborted
from ridepool_sumo.sim.static_backend import StaticBackend

log = logging.getLogger(__name__)
FAILED_RUN_SUFFIX = ".failed"


class RunFailed(RuntimeError):
    """A run that stopped on an error; its events and SUMO outputs up to then are in ``folder``."""

    def __init__(self, message: str, folder: Path):
        super().__init__(f"{message} (its events and SUMO outputs until then: {folder})")
        self.folder = folder


def failed_run_folder(out: Path) -> Path:
    """Where a failed run of ``out`` keeps its outputs: beside ``out``, so that nothing takes it for
    a finished run, and replaced by the next attempt."""
    return Path(f"{out}{FAILED_RUN_SUFFIX}")


def day_type_of(date: str) -> str:
    weekday = parse_date(date).weekday()
    return "sat" if weekday == 5 else "sun" if weekday == 6 else "week"


def initial_nodes(config: RunConfig, n_nodes: int, node_index: dict[int, int]) -> np.ndarray:
    """Seeded uniformly random start nodes, or the ``vehicle,node_id`` CSV given by the user."""
    if config.initial_positions is None:
        return np.random.default_rng([config.seed, 1]).integers(0, n_nodes, config.fleet).astype(np.int32)
    path = Path(config.initial_positions)
    df = read_csv_table(path, "--initial-positions")
    if "node_id" not in df.columns:
        raise DataError(path, "missing column", column="node_id")
    if len(df) != config.fleet:
        raise DataError(path, f"{len(df)} rows for a fleet of {config.fleet}")
    nodes = np.empty(len(df), dtype=np.int32)
    for i, node_id in enumerate(df["node_id"].tolist()):
        if node_id not in node_index:
            raise DataError(path, f"unknown node id {node_id!r}", row=i + 2, column="node_id")
        nodes[i] = node_index[node_id]
    return nodes


def load_demand(config: RunConfig, inputs: Inputs) -> tuple[pd.DataFrame, list[Path]]:
    """The day's requests and the input files they came from (for the manifest's checksums)."""
    if config.demand_file:
        path = Path(config.demand_file)
        return load_requests(path, inputs.network.n_nodes, inputs.zones.n_zones), [path]
    date = parse_date(config.date)
    if inputs.city is not None:
        tlc = Path(config.tlc_file) if config.tlc_file else None
        return demand_for_day(inputs, date, config.seed, tlc), [inputs.city.spec.trips_file]
    if config.tlc_file:
        return demand_for_day(inputs, date, config.seed, Path(config.tlc_file)), [Path(config.tlc_file)]
    files = [data_file(inputs.data_dir, f) for f in (SAMPLE_FILE, DAILY_FILE, HOURLY_FILE, TOP_ZONES_FILE)]
    return demand_for_day(inputs, date, config.seed), files


@dataclass
class PreparedRun:
    """What a run simulates, loaded and built: inputs, demand, policy, rebalancer, start nodes."""

    config: RunConfig
    inputs: Inputs
    requests: pd.DataFrame
    demand_files: list[Path]
    params: ServiceParams
    policy: MatchingPolicy
    rebalancer: Rebalancer | None
    nodes: np.ndarray

    def controller(self, backend) -> Controller:
        return Controller(
            backend,
            self.policy,
            backend.travel_times,
            self.params,
            self.inputs.zones.node_zone,
            self.rebalancer,
            self.config.rebalance_every_s,
            self.config.margin,
        )

    def simulate(self, backend, progress: bool):
        """Run the controller on ``backend`` over the window (shared tables back to the daily mean
        after a SUMO run)."""
        start_s, end_s = self.config.window_s()
        try:
            return self.controller(backend).run(
                self.requests,
                self.nodes,
                start_s,
                end_s,
                progress=progress,
                positions_period_s=self.config.positions_period_s,
            )
        finally:
            if self.config.backend == "sumo":
                self.inputs.travel_times.refresh(self.inputs.network.time_s)


def prepare_run(config: RunConfig, inputs: Inputs | None = None) -> PreparedRun:
    """Check ``config`` and load and build everything its run needs but the backend."""
    validate(config)
    inputs = inputs or load_inputs(config.data_dir, day_type_of(config.date), config.scenario)
    requests, demand_files = load_demand(config, inputs)
    for reason, n in requests.attrs.get("provenance", {}).get("dropped", {}).items():
        if n:
            log.warning("dropped %d requests from the demand: %s", n, reason.replace("_", " "))
    params = ServiceParams()
    policy = make_policy(config.policy, params, **policy_options(config, inputs))
    values = load_table(config) if config.rebalancing == "rl" else None
    rebalancer = make_rebalancer(
        config.rebalancing, params, policy, values=values, zones=inputs.zones, seed=config.seed
    )
    nodes = initial_nodes(config, inputs.network.n_nodes, inputs.network.node_index)
    return PreparedRun(config, inputs, requests, demand_files, params, policy, rebalancer, nodes)


def execute_run(
    config: RunConfig, out: Path, overwrite: bool = False, progress: bool = True, inputs: Inputs | None = None
) -> tuple[Path, dict]:
    """Simulate ``config`` and write its run folder; returns (folder, summary)."""
    wall0 = time.perf_counter()
    if Path(out).exists() and not overwrite:
        validate(config)
        raise UsageError(f"--out {out}: the run folder exists; choose another --out or pass --overwrite")
    run = prepare_run(config, inputs)
    inputs, params, requests = run.inputs, run.params, run.requests
    staging = usual_mode(
        Path(tempfile.mkdtemp(prefix="sumo-", dir=Path(out).parent if Path(out).parent.exists() else None))
    )
    try:
        backend = make_backend(config, inputs, params, staging, config.window_s()[0])
        try:
            result = run.simulate(backend, progress)
        except RunAborted as exc:
            raise RunFailed(str(exc), write_failed_run(out, exc, run, backend, staging, wall0)) from exc
        summary = run_summary(result, backend, wall0)
        summary["dropped_requests"] = dict(requests.attrs.get("provenance", {}).get("dropped", {}))
        summary["checks"] = audit_books(result.tables, params.capacity, staging if config.backend == "sumo" else None)
        manifest = run_manifest(config, inputs, run.policy, params, requests, run.demand_files, backend, summary)
        extra = None
        if config.backend == "sumo":  # a replay sumo-gui opens (moved out of staging first), and SUMO's outputs
            from ridepool_sumo.sim.replay_config import REPLAY_DIR, write_replay

            extra = {
                REPLAY_DIR: write_replay(result.tables, backend.scenario, staging / REPLAY_DIR).parent,
                "sumo": staging,
            }
        folder = write_run(out, result.tables, summary, manifest, overwrite=overwrite, extra=extra)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    if failed_run_folder(out).exists():
        log.info("removing %s: this run of it finished", failed_run_folder(out))
        shutil.rmtree(failed_run_folder(out))
    return folder, summary


def write_failed_run(out: Path, exc: RunAborted, run: PreparedRun, backend, staging: Path, wall0: float) -> Path:
    """Write ``<out>.failed/``: the events until the error, SUMO's outputs (closed, so complete up to
    then) and a summary that says where it stopped. No KPIs: over an unfinished run they would
    mislead."""
    status = exc.output.tables["requests"]["status"].value_counts()
    summary = {
        "failed": str(exc),
        "stopped_at_s": exc.clock_s,
        "requests_by_status": {str(k): int(n) for k, n in status.items() if n},
        "wall_time_s": time.perf_counter() - wall0,
    }
    manifest = run_manifest(
        run.config, run.inputs, run.policy, run.params, run.requests, run.demand_files, backend, summary
    )
    extra = {"sumo": staging} if run.config.backend == "sumo" else None
    folder = write_run(failed_run_folder(out), exc.output.tables, summary, manifest, overwrite=True, extra=extra)
    log.error("the run stopped at t=%.0f s: %s; what it did until then is in %s", exc.clock_s, exc, folder)
    return folder


def validate(config: RunConfig) -> None:
    """What the config's own checks cannot see: a SUMO run's scenario file (one line now, not after
    loading the inputs)."""
    if config.backend == "sumo":
        spec = read_spec(config.scenario, SCENARIOS_DIR)
        factors = config.traffic_factor != 1.0 or config.traffic_factor_by_hour
        if factors and spec.traffic != "background":
            raise UsageError(
                f"--traffic-factor/--traffic-factor-by-hour scale background traffic; scenario {config.scenario} has none "
                "(its link times are imposed): choose a scenario with background traffic, e.g. manhattan-background"
            )
        if config.closures is not None:
            read_closures(Path(config.closures), "--closures")


def run_summary(result, backend, wall0: float) -> dict:
    """KPIs from the events, plus where the wall time went."""
    summary = summarize(result.tables)
    t = result.timings
    steps = np.asarray(t.step_wall_s)
    summary["wall_time_s"] = time.perf_counter() - wall0
    summary["timings"] = {
        "backend_s": t.backend_s,
        "matching_s": t.matching_s,
        "dispatch_s": t.dispatch_s,
        "recording_s": t.recording_s,
        "steps": t.steps,
        "step_mean_s": float(steps.mean()) if len(steps) else None,
        "step_p99_s": float(np.quantile(steps, 0.99)) if len(steps) else None,
    }
    info = backend.run_info()
    if info is not None:
        summary["timings"]["sumo"] = info.timings
        summary["sumo_traffic"] = info.traffic
    return summary


def run_manifest(config, inputs, policy, params, requests, demand_files, backend, summary) -> dict:
    input_files = inputs.input_files
    manifest = {
        "config": config.model_dump(),
        "seed": config.seed,
        "backend": config.backend,
        "policy": policy.describe(),
        "service_params": params.as_dict(),
        "demand": requests.attrs.get("provenance", {}),
        "versions": package_versions(),
        "git_commit": git_commit(),
        "code_digest": code_digest(config.scenario, config.backend),
        "data_dir": str(inputs.data_dir),
        "data_checksums": data_checksums(
            input_files + demand_files + ([Path(config.closures)] if config.closures else []), inputs.data_dir
        ),
        "travel_time_key": inputs.travel_times.key,
        "values": values_provenance(config),
        "wall_time_s": summary["wall_time_s"],
    }
    info = backend.run_info()
    if info is not None:
        manifest["sumo"] = info.manifest
    return manifest


def policy_options(config: RunConfig, inputs: Inputs) -> dict:
    """Keyword options of the policy factory: β for the cost policies, the value table for nm-rl."""
    if config.policy == "nm-rl":
        values, manifest = load_values(values_folder(config), option="--values" if config.values else None)
        lam = config.lam if config.lam is not None else manifest.get(LAMBDA_KEY)  # the table's λ (paper Eq. 7)
        if values.n_zones != inputs.zones.n_zones:
            raise DataError(
                values_folder(config), f"value table has {values.n_zones} zones, the zone map {inputs.zones.n_zones}"
            )
        return {
            "values": values,
            "node_zone": inputs.zones.node_zone,
            **({} if lam is None else {"lam": float(lam)}),
        }
    return {} if config.beta is None else {"beta": config.beta}


def values_folder(config: RunConfig) -> Path:
    return Path(config.values) if config.values else shipped_values(config.scenario)


def load_table(config: RunConfig):
    """The value table of nm-rl matching and rl rebalancing: ``--values`` or the shipped one."""
    return load_values(values_folder(config), option="--values" if config.values else None)[0]


def values_provenance(config: RunConfig) -> dict | None:
    """Which value table the run used (path and checksum), if any."""
    if config.policy != "nm-rl" and config.rebalancing != "rl":
        return None
    folder = values_folder(config)
    folder = folder if folder.is_dir() else folder.parent
    return {"path": str(folder), "sha256": sha256_of(folder / "values.parquet")}


def make_backend(
    config: RunConfig,
    inputs: Inputs,
    params: ServiceParams,
    sumo_output: Path,
    start_s: float,
):
    """The static-link-time simulator (daily-mean or clock-hour link times) or the SUMO backend, as the config asks."""
    if config.backend == "static":
        times = HourlyTravelTimes(inputs.network, start_s) if config.link_times == "hourly" else inputs.travel_times
        return StaticBackend(times, params)
    from ridepool_sumo.scenario import build_scenario, with_traffic_factors
    from ridepool_sumo.sim.sumo.backend import SumoBackend

    scenario = with_traffic_factors(
        build_scenario(config.scenario, inputs.data_dir, closures=config.closures and Path(config.closures)),
        config.traffic_factor,
        config.traffic_factor_by_hour,
    )
    travel_times = TravelTimes(scenario.planning_network) if len(scenario.closed_edges) else inputs.travel_times
    return SumoBackend(
        scenario,
        travel_times,
        params,
        sumo_output,
        plan_times=config.plan_times,
        refresh_s=60.0 * config.tt_refresh_min,
        seed=config.seed,
        hourly_speeds=config.sumo_hourly_speeds,
        day=parse_date(config.date).toordinal(),
    )


def default_out(config: RunConfig) -> Path:
    return Path("results") / config.folder_name()
