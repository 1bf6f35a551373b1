"""The round driver of the background calibration: rounds of a measure until every hour is within the
tolerance or the rounds are used up, each hour stored as soon as it is measured."""

from __future__ import annotations

import logging
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ridepool_sumo.apps.calibrate.measures import FleetRun, Measure, Measured, OnHour, proxy_measure, route_sets
from ridepool_sumo.apps.calibrate.search import (
    MAX_STEP,
    WINDOW_MAX_STEP,
    StartingPoints,
    context_of,
    elasticity_of,
    first_guess,
    next_volume,
    repeat_check,
    resume,
    starting_points,
    step_window,
    stored_rounds,
    unsettled,
)
from ridepool_sumo.apps.calibrate.store import HourResult, store
from ridepool_sumo.calibration.store import ensure_calibration
from ridepool_sumo.errors import UsageError
from ridepool_sumo.scenario import SumoScenario
from ridepool_sumo.sumo_io.outputs import read_edgedata
from ridepool_sumo.traffic.match import EDGEDATA_FILE, Match, free_flow_route_median, match_of
from ridepool_sumo.traffic.volumes import VolumeSettings, proxy_result, stored_hours
from ridepool_sumo.traffic.world import BackgroundWorld, free_flow_hour, free_flow_times

log = logging.getLogger(__package__)
ResultOf = Callable[[int, list[tuple[float, float]], Match, list[float], list[list[float]] | None], HourResult]
"""An hour's result from its (volume, route median) per round, its last match, the rounds' wall
times and (a window) their contexts."""


def calibrate_volumes(
    scenario: SumoScenario,
    hours: range,
    settings: VolumeSettings = VolumeSettings(),
    data_dir: Path | str | None = None,
    progress: bool = True,
    workers: int = 1,
    start_volumes: dict[int, float] | None = None,
) -> dict[int, HourResult]:
    """Calibrate ``hours`` with the fleet proxy (``workers`` hours at a time), store them beside
    any stored before, write the report; returns them. ``start_volumes``: where the hours not
    stored yet start (trips per hour), instead of the rule of :func:`starting_points`."""
    world = BackgroundWorld.of(scenario, data_dir)
    hour = free_flow_hour(scenario)
    speeds = ensure_calibration(scenario, hourly=hour is not None).speeds_for(hour)
    proxy = world.fleet_proxy_volume(scenario.background.fleet_proxy)
    start = starting_points(
        first_guess(world, settings), stored_hours(scenario, settings), hours, settings.tolerance, start_volumes
    )
    measure = proxy_measure(world, speeds, settings, proxy, workers)

    def result_of(
        h: int, history: list[tuple[float, float]], match: Match, walls: list[float], contexts: list[list[float]] | None
    ) -> HourResult:
        return HourResult(float(history[-1][0]), match, history, round_wall_s=walls)

    return _rounds(
        scenario,
        hours,
        start,
        measure,
        settings,
        "with the fleet proxy",
        progress,
        result_of,
        lambda done: store(scenario, settings, done, proxy),
    )


def calibrate_with_fleet(
    scenario: SumoScenario,
    hours: range,
    fleet_run: FleetRun,
    settings: VolumeSettings = VolumeSettings(),
    progress: bool = True,
    start_volumes: dict[int, float] | None = None,
) -> dict[int, HourResult]:
    """Refine ``hours``' stored proxy calibration with the real fleet on the road (``fleet_run``:
    the hours one after the other, each in a run of its own; with the fleet's ``window``, one run
    of the window per round), store and report them; returns them. Hours stored with this fleet
    continue their rounds; the others start at their proxy volume, or at ``start_volumes``."""
    fleet = scenario.background.calibration_fleet
    if fleet is None:
        raise UsageError(
            f"scenario {scenario.name}: --with-fleet needs [background] calibration_fleet = {{ size = ..., policy = ..., date = ... }} in its file"
        )
    window = fleet.window_hours()
    max_step = MAX_STEP if window is None else WINDOW_MAX_STEP
    if window is not None and hours != window:
        raise UsageError(
            f"scenario {scenario.name}: its calibration_fleet runs clock hours {window.start}-{window.stop} as one window; "
            f"calibrate those (--hours {window.start}-{window.stop}), not {hours.start}-{hours.stop}"
        )
    stored = stored_hours(scenario, settings)
    missing = [h for h in hours if h not in stored]
    if missing:
        raise UsageError(
            f"scenario {scenario.name}: clock hour(s) {', '.join(map(str, missing))} have no proxy calibration to start from; run calibrate without --with-fleet first"
        )
    proxies = {h: proxy_result(stored[h]) for h in hours}
    elasticity = {h: elasticity_of([tuple(r) for r in proxies[h]["history"]]) for h in hours}
    start = StartingPoints(
        np.array([stored[h]["volume"] if h in stored else 0.0 for h in range(24)]),
        elasticity,
        {h: [] for h in hours},
        {h: [] for h in hours},
    )
    continued = [h for h in hours if stored[h].get("fleet") == fleet.as_dict()]
    for h in hours:
        if h not in continued:
            start.volumes[h] = (start_volumes or {}).get(h, proxies[h]["volume"])
        elif window is None:
            start.volumes[h], start.history[h], start.walls[h] = resume(
                stored[h], elasticity[h], settings.tolerance, max_step
            )
        else:  # where the last round left the window; the earliest hour not settled steps (module doc)
            start.volumes[h], (start.history[h], start.walls[h]) = float(stored[h]["volume"]), stored_rounds(stored[h])
            start.contexts[h] = [list(map(float, c)) for c in stored[h].get("contexts", [])]
    if window is not None:
        contexts = {h: start.contexts.get(h, []) for h in hours}
        step_window(
            start.volumes,
            start.history,
            contexts,
            hours,
            unsettled(start.volumes, start.history, contexts, hours, settings.tolerance),
            elasticity,
            max_step,
        )

    def fleet_hours(volumes: np.ndarray, run_hours: range, on_hour: OnHour) -> None:
        """One fleet run over ``run_hours``, each hour handed to ``on_hour`` as SUMO ends it (and
        flushes its edgeData interval); the run stops where ``on_hour`` says false."""
        wall0, handed, stopped = time.perf_counter(), [], []
        with tempfile.TemporaryDirectory(prefix="background-") as tmp:
            edgedata = Path(tmp) / EDGEDATA_FILE

            def hand_over(t: float) -> bool:
                if t <= run_hours.start * 3600.0 or t % 3600.0:
                    return False
                for begin, (realised, entered, _) in sorted(read_edgedata(edgedata, scenario.sumo_edge_ids).items()):
                    h = int(begin // 3600) % 24
                    if h not in handed:
                        handed.append(h)
                        if not on_hour(h, (realised, entered, (time.perf_counter() - wall0) / len(handed))):
                            stopped.append(h)
                            if h + 1 < run_hours.stop:
                                log.info(
                                    "the fleet run stops at %02d:00: the hours after %02d h would be measured after volumes about to change",
                                    h + 1,
                                    h,
                                )
                            return True
                return False

            fleet_run(volumes, run_hours, Path(tmp), hand_over)
        if not stopped and handed != list(run_hours):
            raise RuntimeError(f"the fleet run measured clock hours {handed}, not {list(run_hours)}")

    def measure(volumes: np.ndarray, pending: list[int], on_hour: OnHour) -> None:
        if window is not None:  # the window from its start, up to the first hour measured outside the tolerance
            fleet_hours(volumes, window, on_hour)
            return
        for h in pending:
            fleet_hours(volumes, range(h, h + 1), on_hour)

    def result_of(
        h: int, history: list[tuple[float, float]], match: Match, walls: list[float], contexts: list[list[float]] | None
    ) -> HourResult:
        return HourResult(float(history[-1][0]), match, history, fleet.as_dict(), proxies[h], walls, contexts)

    over = "" if window is None else f" over {window.start:02d}-{window.stop:02d} h as one window"
    what = f"with {fleet.size} {fleet.policy} taxis{over}"
    return _rounds(
        scenario,
        hours,
        start,
        measure,
        settings,
        what,
        progress,
        result_of,
        lambda done: store(scenario, settings, done),
        max_step,
        window=window is not None,
    )


def _rounds(
    scenario: SumoScenario,
    hours: range,
    start: StartingPoints,
    measure: Measure,
    settings: VolumeSettings,
    what: str,
    progress: bool,
    result_of: ResultOf,
    keep: Callable[[dict[int, HourResult]], object],
    max_step: tuple[float, float] = MAX_STEP,
    window: bool = False,
) -> dict[int, HourResult]:
    """Measure, match and step each hour's volume until its route median is within tolerance of 1
    or the rounds are used up; each hour goes to ``keep`` with its rounds so far as soon as it is
    measured (a later call continues them). ``measure`` is given the pending hours and may measure
    more (a window run measures the settled hours before its earliest pending one too): every hour
    it hands over is recorded, and told whether it is within the tolerance. ``window``: the hours
    are one window, pending while not settled (:func:`unsettled`), and only the earliest pending
    one steps (:func:`step_window`). Returns every hour measured."""
    net = scenario.network
    free = free_flow_times(scenario)
    routes = route_sets(scenario, hours, settings)
    for h in hours:
        floor = free_flow_route_median(free, net.hourly_time_s(h), routes[h])
        if floor > 1.0 + settings.tolerance:
            log.warning(
                "clock hour %02d: free flow alone realises %.2f of the data's route times, so no background volume "
                "can bring it within ±%.0f %%; its rounds lower the volume",
                h,
                floor,
                100 * settings.tolerance,
            )
    volumes, elasticity = start.volumes.copy(), start.elasticity
    history = {h: list(start.history[h]) for h in hours}
    walls = {h: list(start.walls[h]) for h in hours}
    contexts = {h: list(start.contexts.get(h, [])) for h in hours}
    matches: dict[int, Match] = {}

    def open_hours() -> list[int]:
        """Hours with rounds left to do: a stored hour within the tolerance is done, and the
        rounds stored count toward ``settings.rounds`` (so calling again resumes, and repeats nothing)."""
        if window:
            return unsettled(volumes, history, contexts, hours, settings.tolerance)
        return [
            h
            for h in hours
            if len(history[h]) < settings.rounds
            and not (history[h] and abs(history[h][-1][1] - 1.0) <= settings.tolerance)
        ]

    pending = open_hours()
    results: dict[int, HourResult] = {}
    done_rounds = max(len(history[h]) for h in hours) if window else 0  # a window's rounds run every hour
    bar = tqdm(
        range(done_rounds, max(settings.rounds, done_rounds)),
        desc=f"calibrating background volumes {hours.start:02d}-{hours.stop:02d} h {what}",
        unit="round",
        disable=not progress,
    )
    for round_no in bar:
        if not pending:
            log.info(
                "clock hours %02d-%02d %s: every one within ±%.0f %%",
                hours.start,
                hours.stop,
                what,
                100 * settings.tolerance,
            )
            break
        wall0, measured = time.perf_counter(), []
        log.info(
            "round %d (%s) starts, trips an hour: %s",
            round_no + 1,
            what,
            ", ".join(
                f"{h:02d} h {volumes[h]:,.0f}" + ("" if h in pending else " (settled)")
                for h in (hours if window else pending)
            ),
        )

        def take(h: int, hour: Measured, measured: list[int] = measured) -> bool:
            """Record, store and log the hour; whether it is within the tolerance."""
            realised, entered, wall = hour
            measured.append(h)
            matches[h] = match_of(realised, entered, net.hourly_time_s(h), free, routes[h])
            if window:
                repeat_check(h, volumes, history[h], contexts[h], matches[h].routes[1], hours)
                contexts[h].append(context_of(volumes, hours, h))
            history[h].append((float(volumes[h]), matches[h].routes[1]))
            walls[h].append(wall)
            results[h] = result_of(h, history[h], matches[h], walls[h], contexts[h] if window else None)
            keep({h: results[h]})
            log.info("clock hour %02d at %.0f trips an hour: route median %.3f", h, volumes[h], matches[h].routes[1])
            return abs(matches[h].routes[1] - 1.0) <= settings.tolerance

        measure(volumes, pending, take)
        log.info(
            "round %d (%s, %.0f s): route medians %s",
            round_no + 1,
            what,
            time.perf_counter() - wall0,
            " ".join(f"{h:02d}h {matches[h].routes[1]:.2f}" for h in sorted(measured)),
        )
        pending = open_hours()
        if window:
            step_window(volumes, history, contexts, hours, pending, elasticity, max_step)
        else:
            for h in pending:
                volumes[h] = next_volume(history[h], elasticity[h], max_step)
        bar.set_postfix(hours_left=len(pending))
    return results
