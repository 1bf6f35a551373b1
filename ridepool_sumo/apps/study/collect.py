"""A study's run folders as one table (``comparison.csv``): a row per run, config and KPIs.

The run folders are read: each run's ``summary.json`` (written by the run from its own events)
or, with ``recompute=True``, :func:`ridepool_sumo.metrics.summarize` of its events, for when the
KPI code changed after the runs. The table holds everything the report says of a run, so that a
run whose folder is not on this machine (run folders are not committed) keeps its row from the
committed ``comparison.csv`` while that row is current (same code digest and background volumes,
:class:`~ridepool_sumo.apps.study.runner.RunRecord`); its ``source`` says so. A run folder that
``study run`` would not reuse (older code, another config under the same name, other background
volumes) is stale like a committed row of older code: its numbers stay in the table and out of
the report until it is run again, unless its committed row is current (re-stamped by
``tools/verify_committed.py``), which then stands for it. Failed and missing runs appear as rows
with their status.
"""

from __future__ import annotations

import functools
import json
import logging
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from ridepool_sumo.apps.study.fleet_for import fleet_configs
from ridepool_sumo.apps.study.grid import Study, variant_of
from ridepool_sumo.apps.study.paired_trips import TRIPINFO, paired_record
from ridepool_sumo.apps.study.runner import RunRecord, code_digests, failure_file, is_reusable
from ridepool_sumo.apps.study.table import STRUCTURED, read_table
from ridepool_sumo.audit import failed_checks
from ridepool_sumo.metrics import kpis_by_hour, summarize
from ridepool_sumo.results import read_run, read_tables
from ridepool_sumo.run_config import RunConfig, clock_to_seconds
from ridepool_sumo.sumo_io.outputs import read_edgedata
from ridepool_sumo.traffic.match import EDGEDATA_FILE, match_of

if TYPE_CHECKING:
    from ridepool_sumo.scenario import SumoScenario

log = logging.getLogger(__name__)
KPIS = (
    "requests",
    "served",
    "rejected",
    "service_rate",
    "mean_wait_s",
    "mean_in_vehicle_s",
    "vmt_per_passenger_min",
    "relocation_vehicle_minutes",
    "vehicle_km",
    "empty_vehicle_km",
    "occupancy_time_weighted",
    "pooled_share",
    "late_pickups",
    "late_dropoffs",
    "plan_end_error_p50_s",
    "plan_end_error_p90_s",
)
FLEET_FOR_BLOCK = "fleet-for"
RUN_FOLDER, COMMITTED_TABLE = "run folder", "committed table"  # a row's source
STALE = "stale"
"""A run of older code (a committed row whose run folder is not here, or a folder ``study run``
would not reuse): kept in the table, left out of the report's numbers, run again by ``study run``
(a committed row may instead be re-stamped by ``tools/verify_committed.py``)."""
BY_HOUR_BLOCKS = "traffic"
"""Blocks whose runs of two clock hours or more keep their KPIs per hour in the table (the
report's hour by hour: late promises pile up over an afternoon, not evenly)."""
NO_FLEET = 1
"""The fleet of a study's run without the fleet (one taxi: a run needs one), its traffic's baseline."""


def study_runs(study: Study) -> tuple[dict[str, RunConfig], dict[str, list[str]]]:
    """The grid's runs plus the bisection's runs found in ``runs/`` or in the committed table (the
    fleets it probes are not known before the search), each with its blocks."""
    configs, blocks = dict(study.runs), {k: list(v) for k, v in study.blocks.items()}
    spec = study.fleet_for
    if spec is None:
        return configs, blocks
    committed = committed_rows(study.folder)  # a fresh clone has the bisection's rows, not its folders
    fleets = _fleets_in(study.runs_dir) | {int(r["fleet"]) for r in committed.values() if r.get("fleet") is not None}
    for fleet in sorted(fleets):
        for name, config in fleet_configs(study.defaults, spec.policy, list(spec.dates), fleet).items():
            if (study.runs_dir / name).is_dir() or name in committed:
                configs.setdefault(name, config)
                blocks.setdefault(name, [])
    for name, config in configs.items():
        if (
            variant_of(config) in (spec.policy, spec.reference)
            and config.date in spec.dates
            and FLEET_FOR_BLOCK not in blocks[name]
        ):
            blocks[name].append(FLEET_FOR_BLOCK)
    return configs, blocks


def _fleets_in(runs_dir: Path) -> set[int]:
    fleets = set()
    for manifest in Path(runs_dir).glob("*/manifest.json"):
        try:
            fleets.add(int(json.loads(manifest.read_text())["config"]["fleet"]))
        except (OSError, ValueError, KeyError):
            continue
    return fleets


def collect(study: Study, recompute: bool = False) -> pd.DataFrame:
    configs, blocks = study_runs(study)
    carried, measured = current_committed_rows(study), committed_rows(study.folder)
    no_fleet = {_trips_key(c): name for name, c in configs.items() if c.backend == "sumo" and c.fleet == NO_FLEET}
    digests = code_digests(configs.values())
    rows = []
    for name, config in configs.items():
        row = {
            "run": name,
            "blocks": ";".join(blocks[name]),
            "date": config.date,
            "start": config.start,
            "end": config.end,
            "backend": config.backend,
            "scenario": config.scenario,
            "world": config.scenario + config.what_if_name() + config.planning_name()
            if config.backend == "sumo"
            else "static",
            "variant": variant_of(config),
            "fleet": config.fleet,
            "seed": config.seed,
            "rebalance_every_s": config.rebalance_every_s,
            "values": Path(config.values).name if config.values else "shipped",
        }
        columns = run_columns(study.runs_dir, name, config, recompute)
        digest = digests[config.scenario, config.backend]
        if columns["status"] == "ok" and not is_reusable(study.runs_dir / name, config, digest):
            columns["status"] = STALE  # a folder ``study run`` would run again
        if columns["status"] in ("missing", STALE) and name in carried:  # a current row (re-stamped) stands for it
            columns = {k: v for k, v in carried[name].items() if k not in row} | {
                "status": "ok",
                "source": COMMITTED_TABLE,
            }
        elif columns["status"] == "missing" and name in measured:  # kept, not reported, until re-run or re-stamped
            columns = {k: v for k, v in measured[name].items() if k not in row} | {
                "status": STALE,
                "source": COMMITTED_TABLE,
            }
        elif columns["status"] == "ok":
            if by_hour(config, blocks[name]):
                columns["kpis_by_hour"] = hourly_kpis(study.runs_dir / name)
            if columns.get("traffic") == "background":
                columns["background_paired"] = _paired_with_no_fleet(
                    study.runs_dir, name, config, no_fleet.get(_trips_key(config))
                )
        rows.append({**row, **as_json_values(columns)})
    table = pd.DataFrame(rows)
    for column in ("code_digest", "wall_time_s", "checks_failed", "source"):  # a study whose runs all failed has none
        if column not in table.columns:
            table[column] = None
    return table.sort_values(
        ["blocks", "backend", "variant", "fleet", "date", "seed", "run"], kind="stable"
    ).reset_index(drop=True)


def as_json_values(columns: dict) -> dict:
    """Structured values as the committed table gives them back (JSON's types: string keys, lists),
    so that a fresh row and a committed one read alike."""
    return {k: json.loads(json.dumps(v)) if k in STRUCTURED and v is not None else v for k, v in columns.items()}


def _trips_key(config: RunConfig) -> tuple:
    """What a run's background trips file depends on: runs alike in it drove the same trips."""
    return config.scenario + config.what_if_name(), config.date, config.start, config.end, config.seed


def _paired_with_no_fleet(runs_dir: Path, name: str, config: RunConfig, base: str | None) -> str | None:
    """The run's background trips paired with the study's run of the same trips without the fleet
    (:func:`~ridepool_sumo.apps.study.paired_trips.paired_record`), when both folders are here."""
    if (
        base is None
        or config.fleet == NO_FLEET
        or not (runs_dir / name / TRIPINFO).is_file()
        or not (runs_dir / base / TRIPINFO).is_file()
    ):
        return None
    return paired_record(runs_dir / name, runs_dir / base, clock_to_seconds(config.start), clock_to_seconds(config.end))


def current_committed_rows(study: Study) -> dict[str, dict]:
    """The committed rows of the study's runs that are still current (the code digest and the
    background volumes a run of their config would have now): a run without its folder here keeps
    its row (as does one whose folder here is of older code), and ``study run`` does not run it again."""
    configs, _ = study_runs(study)
    digests = code_digests(configs.values())
    current = {}
    for name, row in committed_rows(study.folder).items():
        config = configs.get(name)
        if config is not None and record_of(row).is_current(config, digests[config.scenario, config.backend]):
            current[name] = row
    return current


def committed_rows(folder: Path) -> dict[str, dict]:
    """The finished runs' rows of the study's committed table as it stands (none without one),
    current or stale: a report made without their folders keeps the measurements of older code
    (status ``stale``) instead of dropping them."""
    table = read_table(folder)
    if table is None:
        return {}
    return {r["run"]: r for r in table[table["status"].isin(["ok", STALE])].to_dict("records")}


def by_hour(config: RunConfig, blocks: list[str]) -> bool:
    """Whether the table keeps a run's KPIs by hour (:data:`BY_HOUR_BLOCKS`)."""
    hours = (clock_to_seconds(config.end) - clock_to_seconds(config.start)) / 3600.0
    return hours >= 2 and any(b.startswith(BY_HOUR_BLOCKS) for b in blocks)


def hourly_kpis(folder: Path) -> dict[str, dict[str, float]]:
    """A run's KPIs per clock hour of submission (:func:`~ridepool_sumo.metrics.kpis_by_hour`), as
    the study table keeps them: {"HH": {kpi: value}}."""
    table = kpis_by_hour(read_tables(folder, ("requests", "legs")))
    return {f"{int(h):02d}": {k: float(v) for k, v in row.items()} for h, row in table.iterrows()}


def record_of(row: dict) -> RunRecord:
    """A committed row's record; a row written before the table held the traffic mode has none."""
    if "traffic" not in row and row.get("backend") == "sumo":
        return RunRecord(None, None, None)
    return RunRecord(row.get("code_digest"), row.get("traffic"), row.get("background_volumes"))


def traffic_columns(summary: dict) -> dict:
    """SUMO's side of a run: its background trips, gridlock teleports and reliefs (for taxis) and where the wall time went."""
    traffic = summary.get("sumo_traffic", {})
    background = traffic.get("background", {})
    sumo = summary.get("timings", {}).get("sumo", {})
    return {
        "background_trips": background.get("trips_departed"),
        "background_finished": background.get("trips_finished"),
        "background_removed": background.get("trips_removed"),
        "background_never_entered": traffic.get("background_dropped", {}).get("unstarted"),
        "background_mean_duration_s": background.get("mean_duration_s"),
        "background_median_duration_s": background.get("median_duration_s"),
        "background_mean_time_loss_s": background.get("mean_time_loss_s"),
        "background_by_hour": background.get("by_depart_hour"),
        "teleports": traffic.get("teleports"),
        "gridlock_stopped_short": traffic.get("gridlock_stopped_short"),
        "gridlock_removed": traffic.get("gridlock_removed"),
        "gridlock_removed_for_background": traffic.get("gridlock_removed_for_background"),
        "gridlock_rerouted": traffic.get("gridlock_rerouted"),
        "gridlock_let_in": traffic.get("gridlock_let_in"),
        "sumo_stepping_s": sumo.get("stepping_s"),
    }


def run_columns(runs_dir: Path, name: str, config: RunConfig, recompute: bool) -> dict:
    """A run folder's columns of the study table (its KPIs, checks, traffic, digests); or its failure."""
    folder = runs_dir / name
    if (folder / "manifest.json").is_file():
        tables, summary, manifest = (
            read_run(folder) if recompute else ({}, _json(folder / "summary.json"), _json(folder / "manifest.json"))
        )
        if recompute:
            summary = {**summary, **summarize(tables)}
        sumo, edgedata = manifest.get("sumo") or {}, folder / "sumo" / EDGEDATA_FILE
        return {
            "status": "ok",
            "source": RUN_FOLDER,
            **{k: summary.get(k) for k in KPIS},
            "rejections_by_hour": summary.get("rejections_by_hour"),
            "checks_failed": ";".join(failed_checks(summary["checks"])) if "checks" in summary else "not checked",
            "wall_time_s": summary.get("wall_time_s"),
            **traffic_columns(summary),
            "traffic": sumo.get("traffic"),
            "background_volumes": sumo.get("background_volumes") or None,
            "background_factors": sumo.get("background_factors") or None,
            "realised_vs_data": (
                realised_vs_data(edgedata, _scenario(config.scenario), functools.partial(_routes, config.scenario))
            )
            if edgedata.is_file()
            else None,
            "code_digest": manifest.get("code_digest"),
            "requests_digest": manifest.get("event_digests", {}).get("requests", "")[:16],
        }
    failed = failure_file(runs_dir, name)
    if failed.is_file():
        return {"status": "failed", "error": _json(failed).get("error")}
    return {"status": "missing"}


def realised_vs_data(
    edgedata: Path, scenario: SumoScenario, routes_of: Callable[[int], list[np.ndarray]]
) -> dict[str, list[float]]:
    """SUMO's own edgeData of a background run against the data's link times of each hour:
    {hour: [p10, median, p90 over the hour's routes ``routes_of(hour)`` (the calibration target),
    the same over edges weighted by the vehicles that entered them]}."""
    from ridepool_sumo.traffic.world import free_flow_times

    net, out = scenario.network, {}
    for begin, (realised, entered, _) in read_edgedata(edgedata, scenario.sumo_edge_ids).items():
        if not entered.any():  # the last second SUMO writes as an interval when it closes after a drain
            continue
        hour = int(begin // 3600) % 24
        m = match_of(realised, entered, net.hourly_time_s(hour), free_flow_times(scenario), routes_of(hour))
        out[f"{hour:02d}"] = [*m.routes, *m.edges]
    return out


@functools.cache
def _scenario(name: str) -> SumoScenario:
    from ridepool_sumo.scenario import build_scenario

    return build_scenario(name)


@functools.cache
def _routes(scenario_name: str, hour: int) -> list[np.ndarray]:
    """The 1,000 random routes of the hour's data times that the calibration is matched on."""
    from ridepool_sumo.calibration.routes import random_od_routes
    from ridepool_sumo.network import TravelTimes

    scenario = _scenario(scenario_name)
    net = scenario.network
    return random_od_routes(
        TravelTimes(net, net.hourly_time_s(hour)), 1000, np.random.default_rng([0, hour]), scenario.turns()
    )


def _json(path: Path) -> dict:
    return json.loads(Path(path).read_text(encoding="utf-8"))
