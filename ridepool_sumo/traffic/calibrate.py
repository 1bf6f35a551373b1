"""Background volumes per clock hour, calibrated so that SUMO realises the data's hourly link times.

One round simulates the hours asked for back to back (after ``warmup_s`` at the first hour's
volume), the background trips plus the fleet proxy (``[background] fleet_proxy`` vehicles' worth
of OD-model trips, standing in for a typical fleet), and measures each hour with SUMO's edgeData:
the median of realised / data over the data's shortest routes between 1,000 random node pairs (the
quantity a dispatcher plans with). Between rounds each hour's volume moves by a secant step in
log volume vs log median (the first step: volume x median^-3), at most x2 or /2 a round, until
every median is within ``tolerance`` of 1 or the rounds are used up. The result of the last round
(its volumes and the match they gave) is what is stored, with every round's history.

Stored in the scenario's build: ``background-<key>/volumes.json`` (per calibrated hour: volume,
match, rounds), ``report.md`` and ``hourly_match.png``. The key covers the build, the speed
calibration, the OD model's settings, the fleet proxy, SUMO's model and step, and these settings;
the scenario's volume factors and closures are not in it: they are the what-ifs applied to it.
Calibrating more hours later adds them to the same store.
"""

from __future__ import annotations

import hashlib
import json
import logging
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ridepool_sumo.calibration.routes import random_od_routes
from ridepool_sumo.calibration.store import calibration_dir, ensure_calibration
from ridepool_sumo.data.errors import UsageError
from ridepool_sumo.network import TravelTimes
from ridepool_sumo.paths import atomic_folder
from ridepool_sumo.scenario import SumoScenario
from ridepool_sumo.sumo_binaries import sumo_binary
from ridepool_sumo.traffic.match import Match, match_of, read_edgedata
from ridepool_sumo.traffic.trips import with_warmup, write_trips
from ridepool_sumo.traffic.world import BackgroundWorld, free_flow_hour

log = logging.getLogger(__name__)
_FORMAT = "background-v1"
_KEYED = ("warmup_s", "od_routes", "seed")
"""The settings that change what a stored hour means (rounds, tolerance and the first guess only change how it is found)."""


@dataclass(frozen=True)
class VolumeSettings:
    rounds: int = 4
    warmup_s: float = 1800.0
    tolerance: float = 0.05
    od_routes: int = 1000
    peak_trips_per_km: float = 18.0  # first guess: trips per hour per km of link at the slowest hour (Manhattan: ~20,000 in all)
    seed: int = 0


@dataclass
class HourResult:
    volume: float
    match: Match
    history: list[tuple[float, float]]  # (volume, route median) of every round

    def as_dict(self) -> dict:
        return {"volume": self.volume, **self.match.as_dict(), "history": [list(h) for h in self.history]}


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


def background_key(scenario: SumoScenario, settings: VolumeSettings) -> str:
    if scenario.background is None:
        raise UsageError(f"scenario {scenario.name}: [traffic] mode is not \"background\"; nothing to calibrate")
    parts = [_FORMAT, scenario.build_key, calibration_dir(scenario).name, json.dumps(scenario.background.calibration_identity(), sort_keys=True),
             str(scenario.mesosim), str(scenario.step_length), json.dumps({k: v for k, v in asdict(settings).items() if k in _KEYED}, sort_keys=True)]  # fmt: skip
    h = hashlib.sha256(":".join(parts).encode())
    h.update(np.ascontiguousarray(scenario.network.hourly_by_column_s).tobytes())
    return h.hexdigest()[:16]


def background_dir(scenario: SumoScenario, settings: VolumeSettings = VolumeSettings()) -> Path:
    return scenario.build_dir / f"background-{background_key(scenario, settings)}"


def stored_hours(scenario: SumoScenario, settings: VolumeSettings = VolumeSettings()) -> dict[int, dict]:
    path = background_dir(scenario, settings) / "volumes.json"
    return {int(h): v for h, v in json.loads(path.read_text())["hours"].items()} if path.is_file() else {}


def calibrated_volumes(scenario: SumoScenario, hours: list[int], settings: VolumeSettings = VolumeSettings()) -> np.ndarray:
    """The 24 base volumes (trips per hour) for a run over ``hours``; every one must be calibrated."""
    stored = stored_hours(scenario, settings)
    missing = [h for h in hours if h not in stored]
    if missing:
        span = f"{min(missing)}-{max(missing) + 1}"
        raise UsageError(
            f"scenario {scenario.name}: no calibrated background volume for clock hour(s) {', '.join(map(str, missing))}; "
            f"run: python -m ridepool_sumo.scenario calibrate {scenario.name} --hours {span}"
        )
    return np.array([stored[h]["volume"] if h in stored else 0.0 for h in range(24)])


def first_guess(world: BackgroundWorld, settings: VolumeSettings) -> np.ndarray:
    """Volumes proportional to each hour's slowdown over free flow, the slowest at ``peak_trips_per_km``."""
    net = world.scenario.network
    slowdown = np.array([net.hourly_time_s(h).sum() / world.free_flow_s.sum() - 1.0 for h in range(24)])
    slowdown = np.maximum(slowdown, 0.05)
    peak = settings.peak_trips_per_km * net.length_m.sum() / 1000.0
    return peak * slowdown / slowdown.max()


def next_volume(history: list[tuple[float, float]]) -> float:
    """The volume whose route median should be 1, from the rounds so far (secant in log-log)."""
    v, m = history[-1]
    step = -3.0 * np.log(m)
    if len(history) >= 2:
        (v0, m0) = history[-2]
        if abs(np.log(m) - np.log(m0)) > 1e-3 and v != v0:
            step = -np.log(m) * (np.log(v) - np.log(v0)) / (np.log(m) - np.log(m0))
    return float(v * np.exp(np.clip(step, -np.log(2.0), np.log(2.0))))


def simulate_hours(world: BackgroundWorld, volumes: np.ndarray, hours: range, speeds: np.ndarray, settings: VolumeSettings, proxy_volume: float, folder: Path) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """One SUMO run over ``hours`` (after the warm-up); per hour (realised link times, entries)."""
    import libsumo

    sc = world.scenario
    t_measure, t_end = hours.start * 3600.0, hours.stop * 3600.0
    t_begin = max(0.0, t_measure - settings.warmup_s)
    trips = world.trips(with_warmup(volumes + proxy_volume, t_begin, t_measure), t_begin, t_end, settings.seed)
    routes = write_trips(trips, sc.sumo_edge_ids, folder / "background.rou.xml")
    additional = folder / "edgedata.add.xml"
    additional.write_text(f'<additional>\n    <edgeData id="match" file="edgedata.xml" begin="{t_measure}" end="{t_end}" period="3600" excludeEmpty="true"/>\n</additional>\n')
    cmd = [
        sumo_binary("sumo"), "-n", str(sc.net_file), "-a", f"{sc.background.vtype_file},{additional}", "-r", str(routes),
        "--begin", str(t_begin), "--end", str(t_end), "--step-length", str(sc.step_length), "--seed", str(settings.seed),
        "--time-to-teleport", "-1", "--no-step-log", "true", "--no-warnings", "true",  # as in a run: the vType's rule
    ]  # fmt: skip
    if sc.mesosim:
        cmd.append("--mesosim")
    libsumo.start(cmd)
    try:
        for e, v in zip(sc.sumo_edge_ids, speeds.tolist()):
            libsumo.edge.setMaxSpeed(e, v)
        libsumo.simulationStep(t_end)
    finally:
        libsumo.close()
    data = read_edgedata(folder / "edgedata.xml", sc.sumo_edge_ids)
    return {int(begin // 3600) % 24: v for begin, v in data.items()}


def calibrate_volumes(scenario: SumoScenario, hours: range, settings: VolumeSettings = VolumeSettings(), data_dir: Path | str | None = None, progress: bool = True) -> dict[int, HourResult]:
    """Calibrate ``hours``, store them beside any stored before, write the report; returns them."""
    world = BackgroundWorld.of(scenario, data_dir)
    hour = free_flow_hour(scenario)
    speeds = ensure_calibration(scenario, hourly=hour is not None).speeds_for(hour)
    proxy = world.fleet_proxy_volume(scenario.background.fleet_proxy)
    net = scenario.network
    volumes = first_guess(world, settings)
    stored = stored_hours(scenario, settings)
    for h in hours:
        if h in stored:
            volumes[h] = stored[h]["volume"]  # start from what an earlier calibration found
    route_sets = {h: random_od_routes(TravelTimes(net, net.hourly_time_s(h)), settings.od_routes, np.random.default_rng([settings.seed, h]), scenario.turns()) for h in hours}
    history: dict[int, list[tuple[float, float]]] = {h: [] for h in hours}
    matches: dict[int, Match] = {}
    bar = tqdm(range(settings.rounds), desc=f"calibrating background volumes {hours.start:02d}-{hours.stop:02d} h", unit="round", disable=not progress)
    for round_no in bar:
        with tempfile.TemporaryDirectory(prefix="background-") as tmp:
            measured = simulate_hours(world, volumes, hours, speeds, settings, proxy, Path(tmp))
        for h in hours:
            realised, entered = measured.get(h, (np.full(net.n_edges, np.nan), np.zeros(net.n_edges)))
            matches[h] = match_of(realised, entered, net.hourly_time_s(h), world.free_flow_s, route_sets[h])
            history[h].append((float(volumes[h]), matches[h].routes[1]))
        worst = max(abs(matches[h].routes[1] - 1.0) for h in hours)
        log.info("round %d: route medians %s", round_no + 1, " ".join(f"{h:02d}h {matches[h].routes[1]:.2f}" for h in hours))
        bar.set_postfix(worst=f"{worst:.2f}")
        if worst <= settings.tolerance or round_no == settings.rounds - 1:
            break
        for h in hours:
            volumes[h] = next_volume(history[h])
    results = {h: HourResult(float(history[h][-1][0]), matches[h], history[h]) for h in hours}
    store(scenario, settings, results, proxy)
    return results


def store(scenario: SumoScenario, settings: VolumeSettings, results: dict[int, HourResult], proxy_volume: float) -> Path:
    """Merge ``results`` into the stored calibration and rewrite its report (atomically)."""
    folder = background_dir(scenario, settings)
    hours = {**stored_hours(scenario, settings), **{h: r.as_dict() for h, r in results.items()}}
    doc = {"key": background_key(scenario, settings), "scenario": scenario.name, "settings": asdict(settings),
           "fleet_proxy_trips_per_hour": proxy_volume, "hours": {str(h): hours[h] for h in sorted(hours)}}  # fmt: skip
    with atomic_folder(folder) as staging:
        (staging / "volumes.json").write_text(json.dumps(doc, indent=2) + "\n")
        write_report(doc, staging)
    return folder


def write_report(doc: dict, folder: Path) -> None:
    """``report.md`` (the hourly match table) and ``hourly_match.png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    hours = {int(h): v for h, v in doc["hours"].items()}
    s = doc["settings"]
    lines = [
        f"# Background traffic calibration: {doc['scenario']}", "",
        f"Volumes of background trips per clock hour, with {doc['fleet_proxy_trips_per_hour']:.0f} fleet-proxy trips per hour on top, "
        f"calibrated so that the median realised / data time over {s['od_routes']} random routes is 1 (goal: within ±10 %; "
        f"stop at ±{100 * s['tolerance']:.0f} % or after {s['rounds']} rounds). Realised / data (p10 / median / p90):", "",
        "| hour | trips / h | routes | edges (flow-weighted) | edges seen | rounds |", "|---|---|---|---|---|---|",
    ]  # fmt: skip
    for h, v in sorted(hours.items()):
        r, e = v["routes_p10_median_p90"], v["edges_p10_median_p90"]
        lines.append(f"| {h:02d} | {v['volume']:,.0f} | {r[0]:.2f} / **{r[1]:.2f}** / {r[2]:.2f} | {e[0]:.2f} / **{e[1]:.2f}** / {e[2]:.2f} | {v['edges_seen']} | {len(v['history'])} |")
    within = [h for h, v in hours.items() if abs(v["routes_p10_median_p90"][1] - 1.0) <= 0.10]
    lines += ["", f"Route median within ±10 %: {len(within)} of {len(hours)} calibrated hours. Hours not listed are not calibrated.", "",
              "![hourly match](hourly_match.png)", ""]  # fmt: skip
    (folder / "report.md").write_text("\n".join(lines))
    fig, ax = plt.subplots(figsize=(8, 4))
    hs = sorted(hours)
    for key, label, color in (("routes_p10_median_p90", "routes", "tab:blue"), ("edges_p10_median_p90", "edges (flow-weighted)", "tab:orange")):
        q = np.array([hours[h][key] for h in hs])
        ax.plot(hs, q[:, 1], "o-", color=color, label=f"{label}: median")
        ax.fill_between(hs, q[:, 0], q[:, 2], color=color, alpha=0.2, label=f"{label}: p10-p90")
    ax.axhspan(0.9, 1.1, color="grey", alpha=0.15, label="goal ±10 %")
    ax.set_xlabel("clock hour")
    ax.set_ylabel("realised / data link time")
    ax.set_title(f"{doc['scenario']}: SUMO with background traffic vs the data's hourly times")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(folder / "hourly_match.png", dpi=120)
    plt.close(fig)

