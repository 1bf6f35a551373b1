"""What a run reads of the background calibration: the store's place and key, and the calibrated
volumes. Apart from :mod:`ridepool_sumo.apps.calibrate`, which finds them, so that editing how
they are found does not touch a run's code (:func:`ridepool_sumo.results.code_digest`)."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ridepool_sumo.calibration.keys import closest_change, digest_of, key_of
from ridepool_sumo.calibration.store import calibration_dir
from ridepool_sumo.errors import UsageError
from ridepool_sumo.paths import restore_interrupted, shown_path
from ridepool_sumo.scenario import SumoScenario

_FORMAT = "background-v2"
"""v2: each clock hour's trips drawn from their own random stream (:func:`~ridepool_sumo.traffic.trips.sample_trips`)."""
_KEYED = ("warmup_s", "od_routes", "seed")
"""The settings that change what a stored hour means (rounds, tolerance and the first guess only change how it is found)."""


@dataclass(frozen=True)
class VolumeSettings:
    rounds: int = 4
    warmup_s: float = 1800.0
    tolerance: float = 0.05
    od_routes: int = 1000
    peak_trips_per_km: float = (
        18.0  # first guess: trips per hour per km of link at the slowest hour (Manhattan: ~20,000 in all)
    )
    seed: int = 0


def background_inputs(scenario: SumoScenario, settings: VolumeSettings) -> dict[str, str]:
    """The speed calibration (and so the build), the OD and jam model, SUMO's model and step, the
    keyed settings and the hourly link times (by name, so that a refusal can say which changed)."""
    if scenario.background is None:
        raise UsageError(f'scenario {scenario.name}: [traffic] mode is not "background"; nothing to calibrate')
    return {
        "format": _FORMAT,
        "speed calibration": calibration_dir(scenario).name,
        **{f"background {k}": str(v) for k, v in scenario.background.calibration_identity().items()},
        "mesosim": str(scenario.mesosim),
        "step length": str(scenario.step_length),
        "volume settings": json.dumps({k: v for k, v in asdict(settings).items() if k in _KEYED}, sort_keys=True),
        "hourly link times": digest_of(scenario.network.hourly_by_column_s),
    }


def background_key(scenario: SumoScenario, settings: VolumeSettings) -> str:
    return key_of(background_inputs(scenario, settings))


def background_dir(scenario: SumoScenario, settings: VolumeSettings = VolumeSettings()) -> Path:
    return scenario.calibration_home / f"background-{background_key(scenario, settings)}"


def stored_hours(scenario: SumoScenario, settings: VolumeSettings = VolumeSettings()) -> dict[int, dict]:
    restore_interrupted(background_dir(scenario, settings))  # a calibration killed while it stored
    path = background_dir(scenario, settings) / "volumes.json"
    return {int(h): v for h, v in json.loads(path.read_text())["hours"].items()} if path.is_file() else {}


def calibrated_volumes(
    scenario: SumoScenario, hours: list[int], settings: VolumeSettings = VolumeSettings()
) -> np.ndarray:
    """The 24 base volumes (trips per hour) for a run over ``hours``; every one must be calibrated:
    the proxy's volume, or for a scenario with a ``calibration_fleet`` the volume found with it."""
    if not background_dir(scenario, settings).is_dir():
        now = background_inputs(scenario, settings)
        change = closest_change(scenario.calibration_home, "background", now)
        raise UsageError(
            f"scenario {scenario.name}: no background volumes calibrated for its inputs"
            f" ({shown_path(scenario.calibration_home)}/{change or ' holds none'}); calibrate (hours of SUMO a clock hour): "
            f"python -m ridepool_sumo.scenario calibrate {scenario.name} --hours {min(hours)}-{max(hours) + 1}"
            + (" --with-fleet" if scenario.background.calibration_fleet else "")
        )
    stored = stored_hours(scenario, settings)
    fleet = scenario.background.calibration_fleet
    wanted = fleet.as_dict() if fleet else None
    missing = [h for h in hours if h not in stored or (wanted is not None and stored[h].get("fleet") != wanted)]
    if missing:
        window = fleet.window_hours() if fleet else None
        outside = [h for h in missing if window is not None and h not in window]
        if outside:
            raise UsageError(
                f"scenario {scenario.name}: its volumes are calibrated over clock hours {window.start}-{window.stop} (calibration_fleet window); "
                f"the run needs hour(s) {', '.join(map(str, outside))} too: run within the window, or on the scenario it extends"
            )
        span = f"{min(missing)}-{max(missing) + 1}" if window is None else f"{window.start}-{window.stop}"
        how = f" with its calibration_fleet {wanted}" if wanted else ""
        raise UsageError(
            f"scenario {scenario.name}: no background volume calibrated{how} for clock hour(s) {', '.join(map(str, missing))}; "
            f"run: python -m ridepool_sumo.scenario calibrate {scenario.name} --hours {span}"
            + (" --with-fleet" if wanted else "")
        )
    return np.array(
        [
            0.0 if h not in stored else stored[h]["volume"] if wanted else proxy_result(stored[h])["volume"]
            for h in range(24)
        ]
    )


def proxy_result(record: dict) -> dict:
    """The proxy calibration of a stored hour (the hour itself unless a fleet refined it)."""
    return record.get("proxy") or record
