"""The pure volume search of the background calibration: where each hour starts, the secant step
between rounds, and (a window) which hours are settled. The method: ``docs/calibration.md``."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from ridepool_sumo.errors import UsageError
from ridepool_sumo.traffic.volumes import VolumeSettings, proxy_result
from ridepool_sumo.traffic.world import BackgroundWorld

log = logging.getLogger(__package__)
MAX_STEP = (1.25, 2.0)
"""How far one round may move an hour's volume (up, down) before rounds bracket its target (see :func:`next_volume`)."""


WINDOW_MAX_STEP = (1.10, 1.25)
"""The same in a window's rounds (up, down): an hour stepped up past the tipping point gridlocks
every hour after it for that round; a step down cannot, and costs at most a round that then
brackets the target. Past the tipping point the median falls slowly at first: Manhattan's 18:00
went 1.21 → 1.11 → 0.95 in two steps of −9 %, its 19:00 started at 1.35."""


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
