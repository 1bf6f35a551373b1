"""Background volumes per clock hour, calibrated so that SUMO realises the data's hourly link times.

Each hour is calibrated on its own: a round simulates it alone (after ``warmup_s`` at its volume;
with ``[background] jam_relief = "stall"``, applying that rule every controller step as a run does),
the background trips plus the fleet proxy (``[background] fleet_proxy`` vehicles' worth of OD-model
trips, standing in for a typical fleet), and measures it with SUMO's edgeData: the median of
realised / data over the data's shortest routes between 1,000 random node pairs (the quantity a
dispatcher plans with). So an hour's result does not depend on which hours are calibrated with it
in one call, the hours of a round run in parallel (``workers``), and an hour within ``tolerance``
of 1 is done while the others go on. Each hour is stored with its rounds so far as soon as a round
has measured it, so that a long calibration stopped half-way, even within a round, keeps all it
measured (a later call continues the hours from there). Between rounds an hour's volume moves in
log volume vs log median (:func:`next_volume`: a secant step, at most x1.25 up or /2 down; once rounds lie on
both sides of 1, between the closest of them) until its median is within tolerance or the rounds
are used up. The result of its last round (the volume and the match it gave) is what is stored,
with every round's history, and the route median free flow alone gives (the floor: an hour whose
floor lies above the tolerance cannot be met, which the log says before its rounds and the report
shows).

Where an hour starts (:func:`starting_points`): a stored hour continues its stored rounds (a
second call adds rounds to the first's, whose measurements stay valid: same key); else, when
other hours are stored, the nearest one's volume scaled by the two hours' first guesses (so the
known hour fixes the scale of the first guess's daily profile), with the elasticity fitted over
that hour's rounds; else the first guess with elasticity 1/3. (Started from the bare first guess at
17:00, Manhattan's round 2 doubled the volume past the tipping point, a round of > 25 min.) A
given start volume (``calibrate --start-volume``) replaces the volume of that rule for the hours
not stored yet: the rule extrapolates from the nearest stored hour, and where that is far (on
Manhattan 08-10 h from 07:00 gave 24-32k trips an hour, past the tipping point near 21k) a start
below the tipping point is both faster and surer.

Stored in the scenario's build (:mod:`~ridepool_sumo.traffic.volumes`: its key and what a run
reads): ``background-<key>/volumes.json`` (per calibrated hour: volume, match, rounds),
``report.md`` and ``hourly_match.png``. The key covers the build, the speed
calibration, the OD model's settings, the fleet proxy, SUMO's model and step, and these settings;
the scenario's volume factors and closures are not in it: they are the what-ifs applied to it.
Calibrating more hours later adds them to the same store.

*With the fleet* (``calibrate --with-fleet``): the proxy is only a stand-in, and a poor one (on
Manhattan at 17:00 the proxy-calibrated volume left the runs' routes at 0.84 of the data's times
with the real 2,000 taxis on the road, against 0.98 with the proxy). So each hour's proxy result
is refined by rounds that are real runs of the controller (``[background] calibration_fleet``: a
fleet size, policy and day) over the hours, measured by the run's own edgeData, the secant's first
step taking its slope from the proxy rounds. The hour then stores the fleet's volume and match,
the fleet it was found with and the proxy result it started from (one fleet per hour: a
scenario with another ``calibration_fleet`` refuses the stored volume rather than use it
silently). A scenario with a ``calibration_fleet`` drives the fleet's volumes, one without it the
proxy's, so both can share the store. A second call continues the hours stored with the same fleet.

*Carried over a window* (``calibration_fleet`` with ``window = [16, 20]``): hours calibrated one by
one each start from a 30 min warm-up at their own volume and an idle fleet, so they miss the queues
and the backlog an earlier hour leaves. On Manhattan's evening peak under the stall rule, 19:00
calibrated alone realised 0.98 and, run alone with the fleet, 0.89; run after 16-18 h it tipped
into gridlock at 1.92. With a window every round is one fleet run from the window's start, each
hour measured where the run leaves it. An hour's median depends on the hours before it, not
after, so the hours settle in order (a Gauss-Seidel order): an hour is settled when its last
round ran at its present volume after the present volumes of the hours before it (its context,
stored with each round) and was within the tolerance. A round runs the window from its start
and reads each hour's edgeData as SUMO ends the hour (SUMO flushes an interval as it ends); it
stops at the end of the first hour outside the tolerance, and only that hour steps, at most +10 %
or −20 % a round (:data:`WINDOW_MAX_STEP`), by its rounds in its present context (:func:`in_context`). Stepping every hour at once was tried
first and fails at the peak: 16:00 raised 10 % (0.87 to 0.93) moved 17:00 from 0.95 to 1.12 at an
unchanged volume, and 18:00 from 1.12 to 1.52 though it was lowered 10 %. Each hour's background
trips are drawn on their own (:mod:`~ridepool_sumo.traffic.trips`), so the settled hours a round
runs again drive the trips they drove (the log says where SUMO nevertheless measures them
differently); a round stops at the end of the hour that steps, because the hours after it would
be measured in a context its step is about to change, and goes on past an hour within the
tolerance, which so settles in the round that measured it (stopping there, as the rounds first
did, cost each hour one run of the window up to it). The round that settles the last hour ran
the whole window, so the stored result is then one consistent run of it; it is tagged with the
window: a run reads these volumes only for a scenario whose ``calibration_fleet`` has the same
window.
"""

from __future__ import annotations

import concurrent.futures
import json
import logging
import multiprocessing
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ridepool_sumo.calibration.routes import random_od_routes
from ridepool_sumo.calibration.store import ensure_calibration
from ridepool_sumo.core.params import ServiceParams
from ridepool_sumo.errors import UsageError
from ridepool_sumo.network import TravelTimes
from ridepool_sumo.paths import atomic_folder
from ridepool_sumo.scenario import SumoScenario
from ridepool_sumo.sim.sumo.session import TAXI_SPACE_M
from ridepool_sumo.sumo_io.command import sumo_command
from ridepool_sumo.sumo_io.outputs import read_edgedata
from ridepool_sumo.traffic.gridlock import BackgroundStalls
from ridepool_sumo.traffic.match import EDGEDATA_FILE, Match, free_flow_route_median, match_of
from ridepool_sumo.traffic.trips import with_warmup, write_trips
from ridepool_sumo.traffic.volumes import VolumeSettings, background_dir, background_key, proxy_result, stored_hours
from ridepool_sumo.traffic.world import BackgroundWorld, free_flow_hour, free_flow_times

log = logging.getLogger(__name__)
MAX_STEP = (1.25, 2.0)
"""How far one round may move an hour's volume (up, down) before rounds bracket its target (see :func:`next_volume`)."""
WINDOW_MAX_STEP = (1.10, 1.25)
"""The same in a window's rounds (up, down): an hour stepped up past the tipping point gridlocks
every hour after it for that round; a step down cannot, and costs at most a round that then
brackets the target. Past the tipping point the median falls slowly at first: Manhattan's 18:00
went 1.21 → 1.11 → 0.95 in two steps of −9 %, its 19:00 started at 1.35."""
STEP_S = ServiceParams().step_s
"""With ``jam_relief = "stall"`` the rounds apply the rule at the controller's step, as a run does."""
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


def parse_hours(text: str) -> range:
    """``16-20`` (clock hours 16..19) or ``17`` -> a range of clock hours."""
    try:
        a, _, b = text.partition("-")
        first, end = int(a), int(b) if b else int(a) + 1
    except ValueError:
        raise UsageError(f"--hours: expected START-END clock hours (e.g. 16-20), got {text!r}") from None
    if not 0 <= first < end <= 24:
        raise UsageError(f"--hours: {text!r} must lie within 0-24 with START < END")
    return range(first, end)


def first_guess(world: BackgroundWorld, settings: VolumeSettings) -> np.ndarray:
    """Volumes proportional to each hour's slowdown over free flow, the slowest at ``peak_trips_per_km``."""
    net = world.scenario.network
    slowdown = np.array([net.hourly_time_s(h).sum() / world.free_flow_s.sum() - 1.0 for h in range(24)])
    slowdown = np.maximum(slowdown, 0.05)
    peak = settings.peak_trips_per_km * net.length_m.sum() / 1000.0
    return peak * slowdown / slowdown.max()


@dataclass
class StartingPoints:
    """Where the rounds start: the 24 volumes of the first round, each hour's assumed elasticity,
    and a stored hour's earlier rounds (their wall times and, in a window, their contexts), which
    its new rounds continue."""

    volumes: np.ndarray
    elasticity: dict[int, float]
    history: dict[int, list[tuple[float, float]]]
    walls: dict[int, list[float]]
    contexts: dict[int, list[list[float]]] = field(default_factory=dict)


def starting_points(
    first: np.ndarray,
    stored: dict[int, dict],
    hours: range,
    tolerance: float,
    start_volumes: dict[int, float] | None = None,
) -> StartingPoints:
    """See the module doc: a stored hour continues its own proxy rounds (from their next step, or
    at its volume again when that was within ``tolerance``); else the nearest stored hour's volume
    (circular distance, the earlier on a tie) scaled by ``first[h] / first[nearest]``, or the
    hour's ``start_volumes`` when given, with the elasticity fitted over its rounds; else the
    first guess (or ``start_volumes``) and 1/3."""
    start = StartingPoints(np.array(first, dtype=float), {}, {h: [] for h in hours}, {h: [] for h in hours})
    known, given = sorted(stored), start_volumes or {}
    for h in hours:
        if h not in stored and h in given:
            start.volumes[h] = given[h]
        if not known:
            start.elasticity[h] = 1.0 / 3.0
            continue
        nearest = min(known, key=lambda k: (min(abs(h - k), 24 - abs(h - k)), k))
        record = proxy_result(stored[nearest])
        start.elasticity[h] = elasticity_of([tuple(r) for r in record["history"]])
        if nearest != h:
            if h not in given:
                start.volumes[h] = record["volume"] * first[h] / first[nearest]
            continue
        start.volumes[h], start.history[h], start.walls[h] = resume(record, start.elasticity[h], tolerance)
    return start


def read_stored(path: Path, where: str) -> dict:
    """A calibration's ``volumes.json`` stored elsewhere, its hours' volumes checked; else one
    line naming ``where`` (the option and file) and what is wrong."""
    try:
        doc = json.loads(Path(path).read_text())
        records = {int(h): r for h, r in doc["hours"].items()}
        volumes = {h: (float(r["volume"]), float(proxy_result(r)["volume"])) for h, r in records.items()}
    except FileNotFoundError:
        raise UsageError(
            f"{where}: no such file (a calibration's volumes.json, e.g. sumo_scenarios/NAME/build/background-KEY/volumes.json)"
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
    if doc.get("scenario") != scenario.name or doc.get("key") != key:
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


def resume(
    record: dict, elasticity: float, tolerance: float, max_step: tuple[float, float] = MAX_STEP
) -> tuple[float, list[tuple[float, float]], list[float]]:
    """Where a stored hour's rounds go on: its volume again when its last round was within
    ``tolerance``, else the next step; with its rounds and their wall times so far."""
    rounds, walls = stored_rounds(record)
    done = abs(rounds[-1][1] - 1.0) <= tolerance
    return (float(record["volume"]) if done else next_volume(rounds, elasticity, max_step)), rounds, walls


def stored_rounds(record: dict) -> tuple[list[tuple[float, float]], list[float]]:
    """A stored hour's (volume, route median) per round and the rounds' wall times."""
    return [(float(v), float(m)) for v, m in record["history"]], [float(w) for w in record.get("round_wall_s", [])]


def next_volume(
    history: list[tuple[float, float]], elasticity: float = 1.0 / 3.0, max_step: tuple[float, float] = MAX_STEP
) -> float:
    """The volume whose route median should be 1, from the rounds so far, in log volume vs log
    median. Once rounds lie on both sides of 1: interpolated between the largest volume that
    was too fast and the smallest that was too slow (their geometric mean where the largest too
    fast is the larger: noise at the tipping point). Before that: the secant through the last
    two rounds when it rises, else (one round, or noise: a falling secant would step the wrong
    way) the slope ``elasticity``; at most x1.25 up and /2 down (``max_step``). The cap is lopsided because the
    median rises slowly below the tipping point and then jumps: a step past it costs a gridlocked
    round (13 min on Manhattan, against 3-4 below it), and so do slopes fitted below it (08:00
    went from 16k trips an hour at 0.86 to 29k at 2.01 with x2 allowed)."""
    fast = [(v, m) for v, m in history if m < 1.0]
    slow = [(v, m) for v, m in history if m > 1.0]
    if fast and slow:
        (v0, m0), (v1, m1) = max(fast), min(slow)
        if v0 >= v1:
            return float(np.sqrt(v0 * v1))
        return float(np.exp(np.log(v0) + np.log(m0) / (np.log(m0) - np.log(m1)) * (np.log(v1) - np.log(v0))))
    v, m = history[-1]
    slope = elasticity
    if len(history) >= 2:
        v0, m0 = history[-2]
        if v != v0 and (np.log(m) - np.log(m0)) / (np.log(v) - np.log(v0)) > 0:
            slope = (np.log(m) - np.log(m0)) / (np.log(v) - np.log(v0))
    up, down = max_step
    return float(v * np.exp(np.clip(-np.log(m) / slope, -np.log(down), np.log(up))))


def elasticity_of(history: list[tuple[float, float]]) -> float:
    """d log median / d log volume fitted over rounds (1/3 when they cannot tell), within [0.2, 2]."""
    v, m = np.log(np.array(history, dtype=float)).T if history else (np.zeros(0), np.zeros(0))
    if len(v) < 2 or np.ptp(v) < 1e-3:
        return 1.0 / 3.0
    return float(np.clip(np.polyfit(v, m, 1)[0], 0.2, 2.0))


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
        if sc.background.jam_relief == "stall":
            stalls, t = BackgroundStalls(), t_begin
            while t < t_end:
                t = min(t + STEP_S, t_end)
                libsumo.simulationStep(t)
                stalls.relieve(libsumo, TAXI_SPACE_M)
        else:
            libsumo.simulationStep(t_end)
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
    realised, entered = measured.get(hour, (np.full(n, np.nan), np.zeros(n)))  # no car in the hour: nothing measured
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
        with concurrent.futures.ProcessPoolExecutor(
            min(workers, len(jobs)),
            mp_context=multiprocessing.get_context("fork"),
            initializer=_set_world,
            initargs=(world,),
        ) as pool:
            futures = {pool.submit(_proxy_hour, job): h for h, job in jobs.items()}
            for f in concurrent.futures.as_completed(futures):
                on_hour(futures[f], f.result())

    return measure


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
                for begin, (realised, entered) in sorted(read_edgedata(edgedata, scenario.sumo_edge_ids).items()):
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


ResultOf = Callable[[int, list[tuple[float, float]], Match, list[float], list[list[float]] | None], HourResult]
"""An hour's result from its (volume, route median) per round, its last match, the rounds' wall
times and (a window) their contexts."""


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
    pending = unsettled(volumes, history, contexts, hours, settings.tolerance) if window else list(hours)
    results: dict[int, HourResult] = {}
    bar = tqdm(
        range(settings.rounds),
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
        if window:
            pending = unsettled(volumes, history, contexts, hours, settings.tolerance)
            step_window(volumes, history, contexts, hours, pending, elasticity, max_step)
        else:
            pending = [h for h in hours if abs(matches[h].routes[1] - 1.0) > settings.tolerance]
            for h in pending:
                volumes[h] = next_volume(history[h], elasticity[h], max_step)
        bar.set_postfix(hours_left=len(pending))
    return results


def context_of(volumes: np.ndarray, hours: range, hour: int) -> list[float]:
    """The volumes the window's hours before ``hour`` drive (what ``hour``'s median depends on besides its own)."""
    return [float(volumes[k]) for k in hours if k < hour]


def in_context(
    volumes: np.ndarray, history: list[tuple[float, float]], contexts: list[list[float]], hours: range, hour: int
) -> list[tuple[float, float]]:
    """``hour``'s rounds of a window run after the volumes the hours before it drive now: a round
    run after other volumes there measured another hour (at 17:00 on Manhattan, 0.95 and 1.12
    at one volume, 16:00 raised 10 % in between)."""
    present = context_of(volumes, hours, hour)
    return [r for r, c in zip(history, contexts) if c == present]


def unsettled(
    volumes: np.ndarray,
    history: dict[int, list[tuple[float, float]]],
    contexts: dict[int, list[list[float]]],
    hours: range,
    tolerance: float,
) -> list[int]:
    """A window's hours not settled, in order: an hour is settled when its last round ran at its
    present volume after the present volumes of the hours before it, within ``tolerance`` of 1."""

    def settled(h: int) -> bool:
        last = in_context(volumes, history[h][-1:], contexts[h][-1:], hours, h)
        return bool(last) and last[0][0] == volumes[h] and abs(last[0][1] - 1.0) <= tolerance

    return [h for h in hours if not settled(h)]


def step_window(
    volumes: np.ndarray,
    history: dict[int, list[tuple[float, float]]],
    contexts: dict[int, list[list[float]]],
    hours: range,
    pending: list[int],
    elasticity: dict[int, float],
    max_step: tuple[float, float],
) -> None:
    """Step (in place) the earliest pending hour of a window by :func:`next_volume` over its rounds
    in the present context, once it has one at its present volume (else the next round measures it first)."""
    if not pending:
        return
    h = pending[0]
    rounds = in_context(volumes, history[h], contexts[h], hours, h)
    if rounds and rounds[-1][0] == volumes[h]:
        volumes[h] = next_volume(rounds, elasticity[h], max_step)


def repeat_check(
    hour: int,
    volumes: np.ndarray,
    history: list[tuple[float, float]],
    contexts: list[list[float]],
    median: float,
    hours: range,
) -> None:
    """Log a window hour measured again at the same volumes (its earlier medians beside the new
    one): its trips and the controller's decisions repeat, so a difference is SUMO's own (e.g.
    random numbers shared with the later vehicles that a longer run loads)."""
    again = [m for v, m in in_context(volumes, history, contexts, hours, hour) if v == volumes[hour]]
    if again:
        log.info(
            "clock hour %02d measured again at the same volumes: route median %.3f (before: %s)",
            hour,
            median,
            ", ".join(f"{m:.3f}" for m in again),
        )


def controller_fleet_run(scenario: SumoScenario, seed: int = 0, data_dir: Path | str | None = None) -> FleetRun:
    """A :data:`FleetRun` of the scenario's calibration fleet: the controller as ``run --backend
    sumo`` runs it over the hours of the fleet's day, up to the window's end (the hours' traffic
    does not depend on the drain after it, which at gridlock volumes can last for hours)."""
    from ridepool_sumo.sim.simulation import RunConfig, fleet_traffic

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
        "scenario": scenario.name,
        "settings": asdict(settings),
        "fleet_proxy_trips_per_hour": proxy_volume,
        "hours": {str(h): hours[h] for h in sorted(hours)},
    }
    with atomic_folder(folder) as staging:
        (staging / "volumes.json").write_text(json.dumps(doc, indent=2) + "\n")
        write_report(doc, staging)
    return folder


def _floor_text(record: dict) -> str:
    floor = record.get("free_flow_route_median")  # absent in an hour stored before it was recorded
    return "–" if floor is None else f"{floor:.2f}"


def write_report(doc: dict, folder: Path) -> None:
    """``report.md`` (the hourly match table) and ``hourly_match.png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    hours = {int(h): v for h, v in doc["hours"].items()}
    s = doc["settings"]
    lines = [
        f"# Background traffic calibration: {doc['scenario']}",
        "",
        f"Volumes of background trips per clock hour, calibrated so that the median realised / data time over {s['od_routes']} random routes "
        f"is 1 (goal: within ±10 %; stop at ±{100 * s['tolerance']:.0f} % or when a call's rounds are used up, {s['rounds']} in the last call), with a fleet on the road: "
        f"*proxy*: {doc['fleet_proxy_trips_per_hour']:.0f} trips per hour of the OD model on top; *fleet*: the controller's own runs "
        "with the calibration fleet (size, policy, day), starting from the proxy's volume. Realised / data (p10 / median / p90):",
        "",
        "| hour | with | trips / h | routes | edges (flow-weighted) | edges seen | rounds | proxy: trips / h, route median | free flow alone: route median |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for h, v in sorted(hours.items()):
        r, e = v["routes_p10_median_p90"], v["edges_p10_median_p90"]
        f, p = v.get("fleet"), proxy_result(v)
        with_ = (
            (
                f"fleet {f['size']:,} {f['policy']} {f['date']}"
                + (f" over {f['window'][0]:02d}-{f['window'][1]:02d} h" if "window" in f else "")
            )
            if f
            else "proxy"
        )
        with_ += " (adopted)" if "adopted" in v else ""
        lines.append(
            f"| {h:02d} | {with_} | {v['volume']:,.0f} | {r[0]:.2f} / **{r[1]:.2f}** / {r[2]:.2f} | {e[0]:.2f} / **{e[1]:.2f}** / {e[2]:.2f} "
            f"| {v['edges_seen']} | {len(v['history'])} | {p['volume']:,.0f}, {p['routes_p10_median_p90'][1]:.2f} | {_floor_text(v)} |"
        )
    within = [h for h, v in hours.items() if abs(v["routes_p10_median_p90"][1] - 1.0) <= 0.10]
    floors = [h for h, v in hours.items() if v.get("free_flow_route_median", 0.0) > 1.10]
    adopted = sorted({(v["adopted"]["from"], v["adopted"]["on"]) for v in hours.values() if "adopted" in v})
    lines += [
        "",
        f"Route median within ±10 %: {len(within)} of {len(hours)} calibrated hours. Hours not listed are not calibrated.",
        "*Free flow alone*: the route median of an empty network, the floor no background volume goes below"
        + (
            f"; above 1.10 at {', '.join(f'{h:02d}' for h in sorted(floors))} h, whose shortest routes in the data are faster than free flow."
            if floors
            else "."
        ),
        "",
        *(
            f"*Adopted*: stored from `{src}` on {on} (same key: found on the same inputs elsewhere), not measured on this machine; "
            "a run's edgeData tells whether SUMO repeats it here."
            for src, on in adopted
        ),
        *([""] if adopted else []),
        "![hourly match](hourly_match.png)",
        "",
    ]
    (folder / "report.md").write_text("\n".join(lines))
    fig, ax = plt.subplots(figsize=(8, 4))
    hs = sorted(hours)
    for key, label, color, dx in (
        ("routes_p10_median_p90", "routes", "tab:blue", -0.1),
        ("edges_p10_median_p90", "edges (flow-weighted)", "tab:orange", 0.1),
    ):
        q = np.full((24, 3), np.nan)  # NaN at the hours not calibrated, so the line breaks there
        q[hs] = [hours[h][key] for h in hs]
        x = np.arange(24) + dx
        ax.errorbar(
            x,
            q[:, 1],
            yerr=[q[:, 1] - q[:, 0], q[:, 2] - q[:, 1]],
            fmt="o-",
            color=color,
            capsize=3,
            label=f"{label}: median, p10-p90",
        )
    refined = [h for h in hs if hours[h].get("fleet")]
    if refined:  # what the proxy alone gave at the hours the fleet refined
        ax.plot(
            refined,
            [proxy_result(hours[h])["routes_p10_median_p90"][1] for h in refined],
            "x",
            color="tab:blue",
            label="routes: median with the proxy",
        )
    floored = [h for h in hs if "free_flow_route_median" in hours[h]]
    ax.plot(
        floored,
        [hours[h]["free_flow_route_median"] for h in floored],
        "v",
        color="grey",
        label="routes: free flow alone (the floor)",
    )
    ax.axhspan(0.9, 1.1, color="grey", alpha=0.15, label="goal ±10 %")
    ax.set_xlim(-0.5, 23.5)  # the whole day, so that the hours not calibrated show
    ax.set_xticks(range(0, 24, 2))
    ax.set_xlabel("clock hour (not shown: not calibrated)")
    ax.set_ylabel("realised / data link time")
    ax.set_title(f"{doc['scenario']}: SUMO with background traffic vs the data's hourly times")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(folder / "hourly_match.png", dpi=120)
    plt.close(fig)
