"""Run one simulation: a pure function of its config to a run folder.

``python -m ridepool_sumo.run --backend static --policy myopic --fleet 1000 --date 2024-02-22
--start 17:00 --end 18:00 --seed 0 --out results/demo``
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ridepool_sumo.audit import audit_books, failed_checks
from ridepool_sumo.cli import add_data_dir_option, parse_date, positive_int, setup_logging
from ridepool_sumo.core.params import ServiceParams
from ridepool_sumo.data.calibrated import DAILY_FILE, HOURLY_FILE, SAMPLE_FILE, TOP_ZONES_FILE
from ridepool_sumo.data.errors import DataError
from ridepool_sumo.data.requests import load_requests
from ridepool_sumo.data.roads import DAY_TYPES
from ridepool_sumo.data.zones import ZONES_FILE
from ridepool_sumo.demand import demand_for_day
from ridepool_sumo.inputs import ManhattanInputs, load_inputs
from ridepool_sumo.learning.values_io import SHIPPED_VALUES, load_values
from ridepool_sumo.metrics import kpi_table, summarize
from ridepool_sumo.network.hourly import HourlyTravelTimes
from ridepool_sumo.paths import data_file, sha256_of
from ridepool_sumo.policies import POLICIES, make_policy
from ridepool_sumo.policies.rebalancing import REBALANCERS, make_rebalancer
from ridepool_sumo.results import code_digest, data_checksums, git_commit, package_versions, write_run
from ridepool_sumo.sim.controller import Controller
from ridepool_sumo.sim.static_backend import StaticBackend

log = logging.getLogger(__name__)
BACKENDS = ("static", "sumo")


@dataclass(frozen=True)
class RunConfig:
    date: str
    start: str = "00:00"
    end: str = "24:00"
    fleet: int = 1000
    policy: str = "myopic"
    backend: str = "static"
    seed: int = 0
    beta: float | None = None
    link_times: str = "daily"
    scenario: str = "manhattan"
    plan_times: str = "sumo"
    tt_refresh_min: float = 5.0
    sumo_hourly_speeds: bool = False
    rebalancing: str = "none"
    rebalance_every_s: float = 30.0
    values: str | None = None
    lam: float | None = None
    positions_period_s: float = 30.0
    demand_file: str | None = None
    tlc_file: str | None = None
    initial_positions: str | None = None
    data_dir: str | None = None

    def window_s(self) -> tuple[float, float]:
        start, end = clock_to_seconds(self.start), clock_to_seconds(self.end)
        if end <= start:
            raise ValueError(f"--end ({self.end}) must be after --start ({self.start})")
        return start, end


def clock_to_seconds(text: str) -> float:
    try:
        hh, mm = text.split(":")
        h, m = int(hh), int(mm)
    except ValueError:
        raise ValueError(f"not a clock time HH:MM: {text!r}") from None
    if not (0 <= h <= 24 and 0 <= m < 60) or (h == 24 and m):
        raise ValueError(f"clock time out of range: {text!r}")
    return float(h * 3600 + m * 60)


def day_type_of(date: str) -> str:
    weekday = parse_date(date).weekday()
    return "sat" if weekday == 5 else "sun" if weekday == 6 else "week"


def initial_nodes(config: RunConfig, n_nodes: int, node_index: dict[int, int]) -> np.ndarray:
    """Seeded uniformly random start nodes, or the ``vehicle,node_id`` CSV given by the user."""
    if config.initial_positions is None:
        return np.random.default_rng([config.seed, 1]).integers(0, n_nodes, config.fleet).astype(np.int32)
    path = Path(config.initial_positions)
    df = pd.read_csv(path)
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


def load_demand(config: RunConfig, inputs: ManhattanInputs) -> tuple[pd.DataFrame, list[Path]]:
    """The day's requests and the input files they came from (for the manifest's checksums)."""
    if config.demand_file:
        path = Path(config.demand_file)
        return load_requests(path, inputs.network.n_nodes, inputs.zones.n_zones), [path]
    date = parse_date(config.date)
    if config.tlc_file:
        return demand_for_day(inputs, date, config.seed, Path(config.tlc_file)), [Path(config.tlc_file)]
    files = [data_file(inputs.data_dir, f) for f in (SAMPLE_FILE, DAILY_FILE, HOURLY_FILE, TOP_ZONES_FILE)]
    return demand_for_day(inputs, date, config.seed), files


def execute_run(
    config: RunConfig, out: Path, overwrite: bool = False, progress: bool = True, inputs: ManhattanInputs | None = None
) -> tuple[Path, dict]:
    """Simulate ``config`` and write its run folder; returns (folder, summary)."""
    wall0 = time.perf_counter()
    validate(config)
    start_s, end_s = config.window_s()
    inputs = inputs or load_inputs(config.data_dir, day_type_of(config.date))
    requests, demand_files = load_demand(config, inputs)
    params = ServiceParams()
    policy = make_policy(config.policy, params, **policy_options(config, inputs))
    values = load_table(config) if config.rebalancing == "rl" else None
    rebalancer = make_rebalancer(config.rebalancing, params, policy, values=values, zones=inputs.zones, seed=config.seed)
    nodes = initial_nodes(config, inputs.network.n_nodes, inputs.network.node_index)
    staging = Path(tempfile.mkdtemp(prefix="sumo-", dir=Path(out).parent if Path(out).parent.exists() else None))
    try:
        backend = make_backend(config, inputs, params, staging, start_s)
        controller = Controller(backend, policy, backend.travel_times, params, inputs.zones.node_zone, rebalancer, config.rebalance_every_s)
        try:
            result = controller.run(requests, nodes, start_s, end_s, progress=progress, positions_period_s=config.positions_period_s)
        finally:
            if config.backend == "sumo":  # shared tables back to the daily mean
                inputs.travel_times.refresh(inputs.network.time_s)
        summary = run_summary(result, backend, wall0)
        summary["checks"] = audit_books(result.tables, params.capacity, staging if config.backend == "sumo" else None)
        manifest = run_manifest(config, inputs, policy, params, requests, demand_files, backend, summary)
        folder = write_run(out, result.tables, summary, manifest, overwrite=overwrite, extra={"sumo": staging} if config.backend == "sumo" else None)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return folder, summary


def validate(config: RunConfig) -> None:
    if config.backend not in BACKENDS:
        raise ValueError(f"unknown backend {config.backend!r}; available: {', '.join(BACKENDS)}")
    if config.link_times not in ("daily", "hourly"):
        raise ValueError(f"--link-times must be daily or hourly, got {config.link_times!r}")
    if config.fleet <= 0:
        raise ValueError("--fleet must be positive")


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
    if backend.name == "sumo":
        summary["timings"]["sumo"] = dict(backend.timings)
    return summary


def run_manifest(config, inputs, policy, params, requests, demand_files, backend, summary) -> dict:
    input_files = [data_file(inputs.data_dir, f) for f in ("manhattan/points.csv", "manhattan/edges.csv", DAY_TYPES[inputs.network.day_type], ZONES_FILE)]
    manifest = {
        "config": dataclasses.asdict(config),
        "seed": config.seed,
        "backend": config.backend,
        "policy": policy.describe(),
        "service_params": params.as_dict(),
        "demand": requests.attrs.get("provenance", {}),
        "versions": package_versions(),
        "git_commit": git_commit(),
        "code_digest": code_digest(),
        "data_dir": str(inputs.data_dir),
        "data_checksums": data_checksums(input_files + demand_files, inputs.data_dir),
        "travel_time_key": inputs.travel_times.key,
        "values": values_provenance(config),
        "wall_time_s": summary["wall_time_s"],
    }
    if backend.name == "sumo":
        manifest["sumo"] = {
            "net_file": str(backend.scenario.net_file),
            "version": sumo_version(),
            "dispatch_errors": backend.dispatch_errors,
            "out_of_order_stops": backend.out_of_order_stops,
            "stale_stops_released": backend.stale_stops_released,
            "idle_drives": backend.idle_drives,
            "stops_resumed_after_redispatch": backend.stops_resumed,
            "calibration": backend.calibration.key,
            "leg_overhead_calibrated_s": backend.calibration.leg_overhead_s,
            "leg_overhead_final_s": backend.stop_model.leg_overhead_s,
        }
    return manifest


def policy_options(config: RunConfig, inputs: ManhattanInputs) -> dict:
    """Keyword options of the policy factory: β for the cost policies, the value table for nm-rl."""
    if config.policy == "nm-rl":
        values = load_table(config)
        if values.n_zones != inputs.zones.n_zones:
            raise ValueError(f"value table has {values.n_zones} zones, the zone map {inputs.zones.n_zones}")
        return {"values": values, "node_zone": inputs.zones.node_zone, **({} if config.lam is None else {"lam": config.lam})}
    return {} if config.beta is None else {"beta": config.beta}


def load_table(config: RunConfig):
    """The value table of nm-rl matching and rl rebalancing: ``--values`` or the shipped one."""
    return load_values(Path(config.values) if config.values else SHIPPED_VALUES)[0]


def values_provenance(config: RunConfig) -> dict | None:
    """Which value table the run used (path and checksum), if any."""
    if config.policy != "nm-rl" and config.rebalancing != "rl":
        return None
    folder = Path(config.values) if config.values else SHIPPED_VALUES
    folder = folder if folder.is_dir() else folder.parent
    return {"path": str(folder), "sha256": sha256_of(folder / "values.parquet")}


def make_backend(config: RunConfig, inputs: ManhattanInputs, params: ServiceParams, sumo_output: Path, start_s: float):
    """The static-link-time simulator (daily-mean or clock-hour link times) or the SUMO backend, as the config asks."""
    if config.backend == "static":
        times = HourlyTravelTimes(inputs.network, start_s) if config.link_times == "hourly" else inputs.travel_times
        return StaticBackend(times, params)
    from ridepool_sumo.scenario import build_scenario
    from ridepool_sumo.sim.sumo_backend import SumoBackend

    scenario = build_scenario(config.scenario, inputs.data_dir)
    return SumoBackend(
        scenario, inputs.travel_times, params, sumo_output, plan_times=config.plan_times,
        refresh_s=60.0 * config.tt_refresh_min, seed=config.seed, hourly_speeds=config.sumo_hourly_speeds,
    )  # fmt: skip


def sumo_version() -> str:
    import libsumo

    return str(libsumo.getVersion()) if hasattr(libsumo, "getVersion") else "unknown"


def default_out(config: RunConfig) -> Path:
    window = f"{config.start.replace(':', '')}-{config.end.replace(':', '')}"
    rebalancing = "" if config.rebalancing == "none" else f"+{config.rebalancing}"
    return Path("results") / f"{config.date}_{window}_{config.backend}_{config.policy}{rebalancing}_f{config.fleet}_s{config.seed}"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m ridepool_sumo.run", description="Simulate one day (or window) of pooled ride-hailing dispatch.")
    p.add_argument("--backend", choices=BACKENDS, default="static", help="what moves the vehicles (default: static link times)")
    p.add_argument("--policy", choices=sorted(POLICIES), default="myopic")
    p.add_argument("--fleet", type=positive_int, default=1000, help="number of vehicles (default 1000)")
    p.add_argument("--date", default="2024-02-22", help="service date YYYY-MM-DD (default: the paper's first test day)")
    p.add_argument("--start", default="00:00", help="window start HH:MM; earlier requests are not simulated")
    p.add_argument("--end", default="24:00", help="window end HH:MM; later requests are not simulated, the fleet drains")
    p.add_argument("--seed", type=int, default=0, help="seed of demand synthesis and initial positions")
    p.add_argument("--beta", type=float, default=None, help="override the policy's β (NM-beta lookahead weight)")
    p.add_argument("--rebalancing", choices=REBALANCERS, default="none", help="idle-vehicle rebalancing (default none)")
    p.add_argument("--rebalance-every", dest="rebalance_every_s", type=float, default=30.0, help="τ: seconds between rebalancing rounds")
    p.add_argument("--values", default=None, help="nm-rl / rl rebalancing: value table folder (default: the shipped 14-day table)")
    p.add_argument("--lambda", dest="lam", type=float, default=None, help="nm-rl: λ scaling the immediate cost gain (default: measured)")
    p.add_argument("--positions-period", dest="positions_period_s", type=float, default=30.0, help="seconds between recorded vehicle positions")
    p.add_argument("--link-times", choices=("daily", "hourly"), default="daily", help="static link times: daily mean (paper) or by clock hour")
    p.add_argument("--scenario", default="manhattan", help="SUMO scenario under sumo_scenarios/ (backend sumo)")
    p.add_argument("--tt", dest="plan_times", choices=("sumo", "static"), default="sumo", help="backend sumo: plan with SUMO-measured (default) or static link times")
    p.add_argument("--tt-refresh-min", type=float, default=5.0, help="backend sumo: minutes between travel-time refreshes from SUMO")
    p.add_argument("--sumo-hourly-speeds", action="store_true", help="backend sumo: set link speeds from the data's hourly times every hour")
    p.add_argument("--demand", dest="demand_file", default=None, help="Requests parquet/CSV (default: calibrated generator)")
    p.add_argument("--tlc", dest="tlc_file", default=None, help="real TLC trip-record file to take the day's requests from")
    p.add_argument("--initial-positions", default=None, help="CSV vehicle,node_id of start positions (default: random nodes)")
    p.add_argument("--out", type=Path, default=None, help="run folder (default: results/<date>_<window>_<backend>_<policy>_f<fleet>_s<seed>)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing run folder")
    p.add_argument("--no-progress", action="store_true")
    add_data_dir_option(p)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging()
    fields = {f.name for f in dataclasses.fields(RunConfig)}
    config = RunConfig(**{k: v for k, v in vars(args).items() if k in fields})
    try:
        parse_date(config.date)
        config.window_s()
    except (argparse.ArgumentTypeError, ValueError) as exc:
        parser.error(str(exc))
    out = args.out or default_out(config)
    folder, summary = execute_run(config, out, overwrite=args.overwrite, progress=not args.no_progress)
    print()
    print(kpi_table({f"{config.backend}/{config.policy}/{config.fleet}": summary}))
    print(f"\nwall time {summary['wall_time_s']:.1f} s; run folder: {folder}")
    failed = failed_checks(summary["checks"])
    if failed:
        print(f"BOOK CHECKS FAILED ({', '.join(failed)}); details: python -m ridepool_sumo.check {folder}", file=sys.stderr)
        return 1
    print("book checks: all passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
