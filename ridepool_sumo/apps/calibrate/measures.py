"""The two measures of a calibration round: the proxy (background trips plus OD-model trips standing in
for the fleet, each hour on its own, in parallel) and the fleet (a real controller run over the hours)."""

from __future__ import annotations

import concurrent.futures
import logging
import multiprocessing
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ridepool_sumo.calibration.routes import random_od_routes
from ridepool_sumo.core.params import ServiceParams
from ridepool_sumo.network import TravelTimes
from ridepool_sumo.processes import worker_pool
from ridepool_sumo.scenario import SumoScenario
from ridepool_sumo.sim.sumo.session import TAXI_SPACE_M
from ridepool_sumo.sumo_io.command import sumo_command
from ridepool_sumo.sumo_io.outputs import read_edgedata
from ridepool_sumo.traffic.gridlock import BackgroundStalls
from ridepool_sumo.traffic.match import EDGEDATA_FILE
from ridepool_sumo.traffic.trips import with_warmup, write_trips
from ridepool_sumo.traffic.volumes import VolumeSettings
from ridepool_sumo.traffic.world import BackgroundWorld

log = logging.getLogger(__package__)
STEP_S = ServiceParams().step_s
"""The rounds apply the jam rule at the controller's step, as a run does."""


FleetRun = Callable[[np.ndarray, range, Path, Callable[[float], bool]], None]
"""Runs the fleet over these clock hours with these 24 base volumes in a folder, its SUMO edgeData
in ``folder / EDGEDATA_FILE``; the predicate, asked once SUMO has reached each controller step's
time, ends the run there when true."""


Measured = tuple[np.ndarray, np.ndarray, float]
"""An hour measured: realised link times, entries, and the wall time of its run per hour it had run."""


OnHour = Callable[[int, Measured], bool]
"""Takes an hour as it is measured; false ends a window's run there."""


Measure = Callable[[np.ndarray, list[int], OnHour], None]
"""Simulates these (pending) hours with these volumes, each on its own or (a window) all in one
run, and hands each hour to the :data:`OnHour` as it finishes."""


def route_sets(scenario: SumoScenario, hours: range, settings: VolumeSettings) -> dict[int, list]:
    """Each hour's random OD routes on the data's times of that hour (seeded by hour)."""
    net = scenario.network
    return {
        h: random_od_routes(
            TravelTimes(net, net.hourly_time_s(h)),
            settings.od_routes,
            np.random.default_rng([settings.seed, h]),
            scenario.turns(),
        )
        for h in hours
    }


def simulate_hours(
    world: BackgroundWorld,
    volumes: np.ndarray,
    hours: range,
    speeds: np.ndarray,
    settings: VolumeSettings,
    proxy_volume: float,
    folder: Path,
    options: tuple[str, ...] = (),
) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """One SUMO run over ``hours`` (after the warm-up); per hour (realised link times, entries).
    ``options``: more SUMO options (``tools/bench/sumo_background_options.py`` compares some)."""
    import libsumo

    sc = world.scenario
    t_measure, t_end = hours.start * 3600.0, hours.stop * 3600.0
    t_begin = max(0.0, t_measure - settings.warmup_s)
    trips = world.trips(with_warmup(volumes + proxy_volume, t_begin, t_measure), t_begin, t_end, settings.seed)
    routes = write_trips(trips, sc.sumo_edge_ids, folder / "background.rou.xml")
    additional = folder / "edgedata.add.xml"
    additional.write_text(
        f'<additional>\n    <edgeData id="match" file="{EDGEDATA_FILE}" begin="{t_measure}" end="{t_end}" period="3600" excludeEmpty="true"/>\n</additional>\n'
    )
    cmd = sumo_command(
        sc.net_file,
        [sc.background.vtype_file, additional],
        begin=t_begin,
        end=t_end,
        seed=settings.seed,
        step_length=sc.step_length,
        routes=routes,
        mesosim=sc.mesosim,
    )  # as in a run: no global teleport, the vType's rule
    libsumo.start(cmd + list(options))
    try:
        for e, v in zip(sc.sumo_edge_ids, speeds.tolist()):
            libsumo.edge.setMaxSpeed(e, v)
        stalls, t = BackgroundStalls(), t_begin
        while t < t_end:
            t = min(t + STEP_S, t_end)
            libsumo.simulationStep(t)
            stalls.relieve(libsumo, TAXI_SPACE_M)
    finally:
        libsumo.close()
    data = read_edgedata(folder / EDGEDATA_FILE, sc.sumo_edge_ids)
    return {int(begin // 3600) % 24: v for begin, v in data.items()}


_world: BackgroundWorld | None = None
"""A worker process's world (inherited from the parent: the pool forks, so it is not pickled per hour)."""


def _set_world(world: BackgroundWorld) -> None:
    global _world
    _world = world


def _proxy_hour(job: tuple[np.ndarray, int, np.ndarray, VolumeSettings, float]) -> Measured:
    """Hour ``job[1]`` simulated on its own with the fleet proxy, in a folder of its own."""
    volumes, hour, speeds, settings, proxy_volume = job
    wall0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="background-") as tmp:
        measured = simulate_hours(_world, volumes, range(hour, hour + 1), speeds, settings, proxy_volume, Path(tmp))
    n = _world.scenario.network.n_edges
    hour_data = measured.get(hour)  # none: no car in the hour, nothing measured
    if hour_data is None:
        realised, entered = np.full(n, np.nan), np.zeros(n)
    else:
        realised, entered = hour_data.travel_time_s, hour_data.entered
    return realised, entered, time.perf_counter() - wall0


def proxy_measure(
    world: BackgroundWorld, speeds: np.ndarray, settings: VolumeSettings, proxy_volume: float, workers: int = 1
) -> Measure:
    """A :data:`Measure` that simulates the hours with the fleet proxy, ``workers`` at a time
    (each hour on its own: all are measured, whatever the :data:`OnHour` returns)."""

    def measure(volumes: np.ndarray, hours: list[int], on_hour: OnHour) -> None:
        jobs = {h: (volumes, h, speeds, settings, proxy_volume) for h in hours}
        if workers <= 1 or len(jobs) <= 1:
            _set_world(world)
            for h, job in jobs.items():
                on_hour(h, _proxy_hour(job))
            return
        with worker_pool(
            min(workers, len(jobs)),
            mp_context=multiprocessing.get_context("fork"),
            initializer=_set_world,
            initargs=(world,),
        ) as pool:
            futures = {pool.submit(_proxy_hour, job): h for h, job in jobs.items()}
            for f in concurrent.futures.as_completed(futures):
                on_hour(futures[f], f.result())

    return measure


def controller_fleet_run(scenario: SumoScenario, seed: int = 0, data_dir: Path | str | None = None) -> FleetRun:
    """A :data:`FleetRun` of the scenario's calibration fleet: the controller as ``run --backend
    sumo`` runs it over the hours of the fleet's day, up to the window's end (the hours' traffic
    does not depend on the drain after it, which at gridlock volumes can last for hours)."""
    from ridepool_sumo.run_config import RunConfig
    from ridepool_sumo.sim.simulation import fleet_traffic

    fleet = scenario.background.calibration_fleet

    def run(volumes: np.ndarray, hours: range, folder: Path, stop: Callable[[float], bool]) -> None:
        config = RunConfig(
            date=fleet.date,
            start=f"{hours.start:02d}:00",
            end=f"{hours.stop:02d}:00",
            fleet=fleet.size,
            policy=fleet.policy,
            backend="sumo",
            seed=seed,
            scenario=scenario.name,
            data_dir=None if data_dir is None else str(data_dir),
        )
        info = fleet_traffic(config, folder, volumes, stop=stop)
        bg = info["traffic"].get("background", {})
        log.info(
            "fleet run of (up to) %02d-%02d h: %.0f s wall, SUMO stepping %.0f s; %s background trips, %s teleports",
            hours.start,
            hours.stop,
            info["wall_s"],
            info["sumo"]["stepping_s"],
            bg.get("trips_departed", "?"),
            info["traffic"].get("teleports", "?"),
        )

    return run
