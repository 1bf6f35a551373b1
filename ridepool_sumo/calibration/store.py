"""A scenario's calibration: computed by one command, committed with the scenario, read by every SUMO run.

``sumo_scenarios/<name>/calibration/calibration-<key>/`` holds ``speeds.parquet`` (per edge:
``daily`` and, with ``--hourly``, ``h00``..``h23``, whole mm/s: small enough to commit, and far
finer than a calibration can tell), ``calibration.json`` (the inputs it was
made for, the leg model, the statistics of every target) and ``report.md``. The key is of the
inputs (:mod:`.keys`): the net's build inputs, the calibration settings, the target link times and
the stop links, so a rebuilt net (other data, vType, netconvert) needs a new calibration. A run
never calibrates (hours of SUMO on a fresh machine): without a calibration for its inputs it stops
with one line naming what changed and the command that recalibrates (:func:`require_calibration`).
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from ridepool_sumo.calibration.keys import closest_change, digest_of, key_of
from ridepool_sumo.calibration.legs import fit_leg_model
from ridepool_sumo.calibration.probes import worker_count
from ridepool_sumo.calibration.routes import covering_routes, random_od_routes
from ridepool_sumo.calibration.speeds import calibrate_speeds
from ridepool_sumo.core.stops import stop_links
from ridepool_sumo.errors import UsageError
from ridepool_sumo.network import TravelTimes
from ridepool_sumo.paths import shown_path, usual_mode
from ridepool_sumo.processes import worker_pool
from ridepool_sumo.scenario import SumoScenario

log = logging.getLogger(__name__)
_FORMAT = "calibration-v1"
DAILY = "daily"
MM_PER_M = 1000.0
"""Speeds are stored in whole mm/s."""


def hour_column(hour: int) -> str:
    return f"h{hour:02d}"


@dataclass(frozen=True)
class CalibrationSettings:
    rounds: int = 3
    hourly_rounds: int = 2
    od_routes: int = 1500
    validation_routes: int = 1000
    leg_probes: int = 1000
    seed: int = 0


@dataclass
class Calibration:
    key: str
    speeds: pd.DataFrame  # per edge, columns daily [, h00..h23]
    leg_overhead_s: float
    info: dict = field(default_factory=dict)

    def speeds_for(self, hour: int | None) -> np.ndarray:
        """Speeds for the daily-mean targets (``hour=None``) or one clock hour's."""
        column = DAILY if hour is None else hour_column(hour)
        if column not in self.speeds:
            raise LookupError(
                f"no hourly calibration; run: python -m ridepool_sumo.scenario calibrate {self.info.get('scenario', 'NAME')} --hourly"
            )
        return self.speeds[column].to_numpy(np.float64)

    @property
    def hourly(self) -> bool:
        return hour_column(0) in self.speeds


def calibration_inputs(scenario: SumoScenario, settings: CalibrationSettings) -> dict[str, str]:
    """The build, the settings, the target link times and where stops sit (the leg model depends on them)."""
    net = scenario.network
    return {
        "format": _FORMAT,
        **scenario.build_inputs,
        "calibration settings": json.dumps(asdict(settings), sort_keys=True),
        "link times": digest_of(net.length_m, net.time_s, net.hourly_by_column_s),
        "stop links": digest_of(*stop_links(net)),
    }


def calibration_key(scenario: SumoScenario, settings: CalibrationSettings) -> str:
    return key_of(calibration_inputs(scenario, settings))


def calibration_dir(scenario: SumoScenario, settings: CalibrationSettings = CalibrationSettings()) -> Path:
    return scenario.calibration_home / f"calibration-{calibration_key(scenario, settings)}"


def load_calibration(
    scenario: SumoScenario, settings: CalibrationSettings = CalibrationSettings()
) -> Calibration | None:
    """The stored calibration if it was made for this build and these settings, else None."""
    folder = calibration_dir(scenario, settings)
    try:
        info = json.loads((folder / "calibration.json").read_text())
        speeds = pd.read_parquet(folder / "speeds.parquet") / MM_PER_M
    except (OSError, ValueError):
        return None
    if info.get("key") != calibration_key(scenario, settings) or len(speeds) != scenario.network.n_edges:
        return None
    return Calibration(info["key"], speeds, float(info["leg_model"]["overhead_s"]), info)


def require_calibration(
    scenario: SumoScenario, hourly: bool = False, settings: CalibrationSettings = CalibrationSettings()
) -> Calibration:
    """The stored calibration a run needs, else one :class:`UsageError` line: what changed, and the command."""
    cal = load_calibration(scenario, settings)
    command = f"python -m ridepool_sumo.scenario calibrate {scenario.name}" + (" --hourly" if hourly else "")
    cost = "about 30 min on 2 cores for a Manhattan-sized net" if hourly else "a few minutes"
    if cal is None:
        change = closest_change(scenario.calibration_home, "calibration", calibration_inputs(scenario, settings))
        where = shown_path(scenario.calibration_home)
        why = f"{where}/{change}" if change else f"{where} holds none"
        raise UsageError(
            f"scenario {scenario.name}: no SUMO speed calibration for its inputs ({why}); calibrate ({cost}): {command}"
        )
    if hourly and not cal.hourly:
        raise UsageError(
            f"scenario {scenario.name}: its speed calibration has the daily link times only; hourly speeds "
            f"(--sumo-hourly-speeds, background traffic) need every clock hour's ({cost}): {command}"
        )
    return cal


def ensure_calibration(
    scenario: SumoScenario,
    hourly: bool = False,
    settings: CalibrationSettings = CalibrationSettings(),
    workers: int | None = None,
) -> Calibration:
    """The stored calibration, computed first when missing or stale (or without hourly speeds): for the
    ``calibrate`` command and its rounds, never for a run."""
    cal = load_calibration(scenario, settings)
    if cal is None or (hourly and not cal.hourly):
        log.info(
            "calibrating SUMO scenario %s to the data's link times%s (once per build)",
            scenario.name,
            " and hours" if hourly else "",
        )
        cal = calibrate_scenario(scenario, hourly, settings, workers)
    return cal


def calibrate_scenario(
    scenario: SumoScenario,
    hourly: bool = False,
    settings: CalibrationSettings = CalibrationSettings(),
    workers: int | None = None,
) -> Calibration:
    """Calibrate per-edge speeds (daily, and every clock hour if ``hourly``) and the leg model."""
    net = scenario.network
    travel = TravelTimes(net, use_cache=net.n_nodes > 500)
    rng = np.random.default_rng([settings.seed, 3])
    turns = scenario.turns()
    od = random_od_routes(travel, settings.validation_routes + settings.od_routes, rng, turns)
    routes = od + covering_routes(travel, od, rng, turns)
    n_workers = worker_count(workers)
    targets = [(DAILY, net.time_s)] + ([(hour_column(h), net.hourly_time_s(h)) for h in range(24)] if hourly else [])
    columns, stats = {}, {}
    with worker_pool(n_workers) as pool:
        for name, target in tqdm(targets, desc="calibrating speeds", unit="target", disable=len(targets) == 1):
            start = scenario.speed_limits_mps if name == DAILY else None
            if name != DAILY:  # start from the daily loss per edge: length / (target - loss)
                loss = net.time_s - net.length_m / columns[DAILY]
                start = net.length_m / np.maximum(target - loss, 1e-3)
            fit = calibrate_speeds(
                scenario,
                target,
                routes,
                settings.validation_routes,
                pool,
                rounds=settings.rounds if name == DAILY else settings.hourly_rounds,
                batches=n_workers,
                seed=settings.seed,
                start_speeds=start,
                speed_limits=scenario.speed_limits_mps,
            )
            columns[name], stats[name] = fit.speeds_mps, fit.summary()
            log.info(
                "%s: routes p10/p50/p90 %s -> %s; %d unreachable, %d unobserved edges",
                name,
                stats[name]["before"]["routes_p10_p50_p90"],
                stats[name]["after"]["routes_p10_p50_p90"],
                fit.unreachable,
                fit.unobserved,
            )
        legs = fit_leg_model(
            scenario, travel, columns[DAILY], pool, n=settings.leg_probes, batches=n_workers, seed=settings.seed
        )
    info = {
        "key": calibration_key(scenario, settings),
        "inputs": calibration_inputs(scenario, settings),
        "scenario": scenario.name,
        "build_key": scenario.build_key,
        "settings": asdict(settings),
        "probe_routes": {"od": len(od), "covering": len(routes) - len(od), "validation": settings.validation_routes},
        "targets": stats,
        "leg_model": legs.as_dict(),
    }
    speeds = (
        pd.DataFrame(columns).mul(MM_PER_M).round().div(MM_PER_M)
    )  # as stored: a fresh and a loaded one drive alike
    _write(calibration_dir(scenario, settings), speeds, info)
    return Calibration(info["key"], speeds, legs.overhead_s, info)


def _write(folder: Path, speeds: pd.DataFrame, info: dict) -> None:
    """All files at once: written to a temporary folder, then renamed over the old one."""
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = usual_mode(Path(tempfile.mkdtemp(prefix="calibration.", dir=folder.parent)))
    speeds.mul(MM_PER_M).round().astype(np.int32).to_parquet(tmp / "speeds.parquet", index=False, compression="zstd")
    (tmp / "calibration.json").write_text(json.dumps(info, indent=2) + "\n")
    (tmp / "report.md").write_text(report_markdown(info))
    if folder.exists():
        shutil.rmtree(folder)
    os.replace(tmp, folder)


def report_markdown(info: dict) -> str:
    """The calibration table (per target: before and after) and the leg model, as Markdown."""
    fmt = lambda q: " / ".join(f"{v:.3f}" for v in q)  # noqa: E731
    lines = [
        f"# SUMO calibration of scenario `{info['scenario']}`",
        "",
        "Realised / target travel time of lone probes in SUMO, p10 / median / p90, over driven edges and over the",
        f"routes of {info['probe_routes']['validation']} random OD pairs; before = speed limit length / target time,",
        "after = calibrated speeds. Unreachable: edges at the speed cap still > 3 % slow; unobserved: driven by no probe.",
        "",
        "| target | edges before | edges after | routes before | routes after | unreachable | unobserved |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, s in info["targets"].items():
        b, a = s["before"], s["after"]
        lines.append(
            f"| {name} | {fmt(b['edges_p10_p50_p90'])} | {fmt(a['edges_p10_p50_p90'])} | {fmt(b['routes_p10_p50_p90'])} | {fmt(a['routes_p10_p50_p90'])} | {s['unreachable_edges']} | {s['unobserved_edges']} |"
        )
    legs = info["leg_model"]
    lines += [
        "",
        f"## Leg model ({legs['legs']} stop-to-stop probe legs, daily speeds)",
        "",
        f"realised = {legs['a_s']:.2f} s + {legs['b']:.4f} x planned (least squares); planner's per-leg term: "
        f"**{legs['overhead_s']:.2f} s** (mean of realised - planned); |residual| p50 {legs['residual_p50_p90_s'][0]:.1f} s, p90 {legs['residual_p50_p90_s'][1]:.1f} s.",
        "",
        "| leg length [m] | legs | a [s] | b | mean realised - planned [s] |",
        "|---|---|---|---|---|",
    ]
    for row in legs["by_length"]:
        lo, hi = row["length_m"]
        lines.append(
            f"| {lo:.0f}-{'' if hi is None else f'{hi:.0f}'} | {row['legs']} | {row['a_s']:.2f} | {row['b']:.4f} | {row['mean_extra_s']:.2f} |"
        )
    return "\n".join(lines) + "\n"
