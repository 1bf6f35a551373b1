"""The background calibration's store: per calibrated hour its volume, match and rounds, under the key of
its inputs; adopting a store found elsewhere."""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from ridepool_sumo.apps.calibrate.report import write_report
from ridepool_sumo.errors import UsageError
from ridepool_sumo.paths import atomic_folder
from ridepool_sumo.scenario import SumoScenario
from ridepool_sumo.traffic.match import Match
from ridepool_sumo.traffic.volumes import (
    VolumeSettings,
    background_dir,
    background_inputs,
    background_key,
    proxy_result,
    stored_hours,
)

log = logging.getLogger(__package__)


@dataclass
class HourResult:
    volume: float
    match: Match
    history: list[tuple[float, float]]  # (volume, route median) of every round
    fleet: dict | None = None  # the calibration fleet, when the rounds ran it (else the proxy's)
    proxy: dict | None = None  # with the fleet: the proxy result the rounds started from
    round_wall_s: list[float] = field(default_factory=list)
    contexts: list[list[float]] | None = None  # a window's rounds: the volumes the hours before it drove in each

    def as_dict(self) -> dict:
        doc = {
            "volume": self.volume,
            **self.match.as_dict(),
            "history": [list(h) for h in self.history],
            "round_wall_s": self.round_wall_s,
        }
        if self.fleet is not None:
            doc.update(fleet=self.fleet, proxy=self.proxy)
        if self.contexts is not None:
            doc["contexts"] = self.contexts
        return doc


def read_stored(path: Path, where: str) -> dict:
    """A calibration's ``volumes.json`` stored elsewhere, its hours' volumes checked; else one
    line naming ``where`` (the option and file) and what is wrong."""
    try:
        doc = json.loads(Path(path).read_text())
        records = {int(h): r for h, r in doc["hours"].items()}
        volumes = {h: (float(r["volume"]), float(proxy_result(r)["volume"])) for h, r in records.items()}
    except FileNotFoundError:
        raise UsageError(
            f"{where}: no such file (a calibration's volumes.json, e.g. sumo_scenarios/NAME/calibration/background-KEY/volumes.json)"
        ) from None
    except json.JSONDecodeError as exc:
        raise UsageError(f"{where}: not JSON ({exc.msg}, line {exc.lineno})") from None
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise UsageError(
            f'{where}: not a calibration\'s volumes.json ("hours": {{HOUR: {{"volume": TRIPS, ...}}}}): {type(exc).__name__} {exc}'
        ) from None
    bad = [h for h, v in volumes.items() if not (0 <= h < 24 and min(v) > 0)]
    if bad:
        raise UsageError(f"{where}: hour {bad[0]}: a clock hour 0-23 with a positive volume expected")
    return doc


def volumes_from(path: Path, fleet: dict | None) -> tuple[dict[int, float], dict[int, float]]:
    """Start volumes from a calibration stored elsewhere (its ``volumes.json``: another machine's
    cache, or the copy a study keeps): each hour's proxy volume, and its volume with the fleet
    where it was found with this ``fleet`` (the calibration fleet's ``as_dict``). Only a start: the
    rounds measure them here."""
    records = {int(h): r for h, r in read_stored(path, f"--start-from {path}")["hours"].items()}
    proxy = {h: float(proxy_result(r)["volume"]) for h, r in records.items()}
    return proxy, {h: float(r["volume"]) for h, r in records.items() if fleet is not None and r.get("fleet") == fleet}


def adopt(scenario: SumoScenario, path: Path, settings: VolumeSettings = VolumeSettings()) -> Path:
    """Store a calibration found elsewhere (another machine's build, a study's copy) as this
    scenario's, without a SUMO run: only where its key is the key here, i.e. it was found on the
    same build, speed calibration, data, OD model, SUMO model and keyed settings, so that its
    rounds are what this machine's would be as far as SUMO repeats across machines (a run's
    edgeData tells: the study report's realised-vs-data table). Each hour is marked adopted (from
    where, when) until a round here measures it again; the store must hold no other hours."""
    where = f"--adopt {path}"
    doc = read_stored(path, where)
    key = background_key(scenario, settings)
    if doc.get("key") != key:
        raise UsageError(
            f"{where}: found for scenario {doc.get('scenario')} with key {doc.get('key')}, not {scenario.name}'s key {key} here "
            "(its build, speed calibration, data or settings differ): use --start-from to calibrate from its volumes instead"
        )
    folder = background_dir(scenario, settings)

    def unmarked(hours: dict) -> dict:
        return {int(h): {k: v for k, v in r.items() if k != "adopted"} for h, r in hours.items()}

    stored = stored_hours(scenario, settings)
    if stored and unmarked(stored) != unmarked(doc["hours"]):
        raise UsageError(
            f"{where}: {folder} already holds a calibration of hour(s) {', '.join(map(str, sorted(stored)))}; remove that folder to adopt this one"
        )
    mark = {"from": str(path), "on": time.strftime("%Y-%m-%d")}
    doc = {
        **doc,
        "hours": {h: {**r, "adopted": mark} for h, r in doc["hours"].items()},
    }  # where this store's hours came from, even if adopted there too
    with atomic_folder(folder) as staging:
        (staging / "volumes.json").write_text(json.dumps(doc, indent=2) + "\n")
        write_report(doc, staging)
    return folder


def store(
    scenario: SumoScenario, settings: VolumeSettings, results: dict[int, HourResult], proxy_volume: float | None = None
) -> Path:
    """Merge ``results`` into the stored calibration and rewrite its report (atomically);
    ``proxy_volume`` None keeps the stored one."""
    folder = background_dir(scenario, settings)
    hours = {**stored_hours(scenario, settings), **{h: r.as_dict() for h, r in results.items()}}
    if proxy_volume is None:
        proxy_volume = json.loads((folder / "volumes.json").read_text())["fleet_proxy_trips_per_hour"]
    doc = {
        "key": background_key(scenario, settings),
        "inputs": background_inputs(scenario, settings),
        "scenario": scenario.name,
        "settings": asdict(settings),
        "fleet_proxy_trips_per_hour": proxy_volume,
        "hours": {str(h): hours[h] for h in sorted(hours)},
    }
    with atomic_folder(folder) as staging:
        (staging / "volumes.json").write_text(json.dumps(doc, indent=2) + "\n")
        write_report(doc, staging)
    return folder
