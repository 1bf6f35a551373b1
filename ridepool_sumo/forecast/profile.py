"""A travel-time profile: each link's time per slot of the day, learned offline from earlier SUMO
runs of a scenario (their edgeData per slot, of every vehicle: background cars and taxis).

A slot's time is the mean realised time per traversal over the runs, with
:data:`PRIOR_TRAVERSALS` traversals at the prior (the data's time of the slot's clock hour):

    profile = (sum_runs traversals * time + PRIOR_TRAVERSALS * prior) / (sum_runs traversals + PRIOR_TRAVERSALS)

where a run's traversals of a link are SUMO's ``sampledSeconds / traveltime`` (a car that stood in a
queue all slot long counts, though it entered nothing). A link nobody drove, and a slot no run
covered, is the prior. The profile is stored with its scenario (``profile/``) like a value table,
keyed on the network it was learned on (:func:`network_key`).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ridepool_sumo.data.roads import RoadNetwork
from ridepool_sumo.errors import UsageError
from ridepool_sumo.paths import SCENARIOS_DIR, sha256_of
from ridepool_sumo.sumo_io.outputs import EdgeInterval

PROFILE_SLOT_S = 900.0
"""The profile's slot: SUMO's edgeData interval in a background run, and the planner's layer."""
PROFILE_EDGEDATA_FILE = "edgedata-profile.xml"
"""SUMO's edgeData per profile slot in a run's SUMO folder."""
PRIOR_TRAVERSALS = 1.0
"""Traversals' worth of weight of the prior in each slot (as the live measurement's one prior traversal)."""
DAY_S = 86400.0
PROFILE_FILE, MANIFEST_FILE = "profile.npz", "profile.json"


def profile_folder(scenario: str) -> Path:
    """Where a scenario's profile is stored (committed for a shipped scenario)."""
    return SCENARIOS_DIR / scenario / "profile"


def has_profile(folder: Path) -> bool:
    return (folder / PROFILE_FILE).is_file()


def learn_command(scenario: str) -> str:
    return f"python -m ridepool_sumo.learn_times --scenario {scenario} --from-runs RUN_DIR [RUN_DIR ...]"


def network_key(network: RoadNetwork) -> str:
    """What a profile is valid for: the links (ends and lengths) and the data's hourly times."""
    h = hashlib.sha256(b"profile-v1")
    for arr in (network.edge_from, network.edge_to, network.length_m, network.hourly_by_column_s):
        h.update(np.ascontiguousarray(arr).tobytes())
    return h.hexdigest()[:16]


@dataclass(frozen=True, eq=False)
class TravelTimeProfile:
    """Learned link times of some slots of the day; the prior (the data's hourly times) elsewhere."""

    network: RoadNetwork
    slot_s: float
    slots: np.ndarray  # int64 (S,): slot of the day (t // slot_s)
    time_s: np.ndarray  # float64 (S, E)
    traversals: np.ndarray  # float64 (S, E): what each slot's time was learned from
    sources: tuple[str, ...] = ()
    sha256: str | None = None  # of the stored file it was read from

    def edge_times(self, t: float) -> np.ndarray:
        """The links' times of the slot of time ``t`` (s past the service day's midnight)."""
        slot = slot_of_day(t, self.slot_s)
        hit = np.flatnonzero(self.slots == slot)
        return self.time_s[hit[0]] if len(hit) else prior_times(self.network, slot * self.slot_s)


def slot_of_day(t: float, slot_s: float) -> int:
    """The slot of the day that time ``t`` (s past a midnight) falls in."""
    return int(t // slot_s) % int(round(DAY_S / slot_s))


def shrunk_times(seconds_s: np.ndarray, traversals: np.ndarray, prior_s: np.ndarray) -> np.ndarray:
    """Mean time per traversal, with :data:`PRIOR_TRAVERSALS` traversals at ``prior_s``:
    ``seconds_s`` is what the traversals took together (a link nobody drove: the prior)."""
    return (seconds_s + PRIOR_TRAVERSALS * prior_s) / (traversals + PRIOR_TRAVERSALS)


def prior_times(network: RoadNetwork, t: float) -> np.ndarray:
    """The data's link times of the clock hour of ``t``."""
    return network.hourly_time_s(int(t // 3600) % 24)


def no_profile(network: RoadNetwork, slot_s: float = PROFILE_SLOT_S) -> TravelTimeProfile:
    """The prior alone: the data's hourly times in every slot."""
    n = network.n_edges
    return TravelTimeProfile(network, slot_s, np.zeros(0, np.int64), np.zeros((0, n)), np.zeros((0, n)))


def learn_profile(
    network: RoadNetwork, runs: list[dict[float, EdgeInterval]], sources: tuple[str, ...] = ()
) -> TravelTimeProfile:
    """The profile of these runs' edgeData (each {interval begin: its :class:`EdgeInterval`}, all of
    one slot length) by the module docstring's formula."""
    lengths = {b2 - b1 for run in runs for b1, b2 in zip(sorted(run), sorted(run)[1:])}
    if len(lengths) > 1:
        raise UsageError(f"the runs' edgeData intervals differ in length ({sorted(lengths)} s); learn from one kind")
    slot_s = lengths.pop() if lengths else PROFILE_SLOT_S
    per_slot: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for run in runs:
        for begin, interval in run.items():
            slot = slot_of_day(begin, slot_s)
            total, count = per_slot.setdefault(slot, (np.zeros(network.n_edges), np.zeros(network.n_edges)))
            total += interval.traversal_seconds
            count += interval.traversals
    slots = np.array(sorted(per_slot), np.int64)
    time_s = np.empty((len(slots), network.n_edges))
    traversals = np.empty((len(slots), network.n_edges))
    for k, slot in enumerate(slots.tolist()):
        total, count = per_slot[slot]
        time_s[k] = shrunk_times(total, count, prior_times(network, slot * slot_s))
        traversals[k] = count
    return TravelTimeProfile(network, float(slot_s), slots, time_s, traversals, tuple(sources))


def save_profile(profile: TravelTimeProfile, folder: Path, provenance: dict) -> None:
    """``folder/profile.npz`` (float32 times of the learned slots) and its manifest."""
    folder.mkdir(parents=True, exist_ok=True)
    tmp = folder / f".{PROFILE_FILE}"
    with open(tmp, "wb") as f:
        np.savez_compressed(
            f,
            slots=profile.slots,
            time_s=profile.time_s.astype(np.float32),
            traversals=profile.traversals.astype(np.float32),
        )
    manifest = {
        "network_key": network_key(profile.network),
        "slot_s": profile.slot_s,
        "prior_traversals": PRIOR_TRAVERSALS,
        "sources": list(profile.sources),
        **provenance,
    }
    tmp_manifest = folder / f".{MANIFEST_FILE}"
    tmp_manifest.write_text(json.dumps(manifest, indent=2) + "\n")
    tmp.replace(folder / PROFILE_FILE)  # both written before either is replaced
    tmp_manifest.replace(folder / MANIFEST_FILE)


def load_profile(folder: Path, network: RoadNetwork, relearn: str) -> TravelTimeProfile:
    """The profile stored in ``folder``, if it was learned on ``network``; else one line naming
    what is wrong and the command ``relearn`` that makes it."""
    if not has_profile(folder):
        raise UsageError(f"--tt: no travel-time profile in {folder}; learn one: {relearn}")
    manifest = json.loads((folder / MANIFEST_FILE).read_text())
    if manifest["network_key"] != network_key(network):
        raise UsageError(
            f"--tt: the profile in {folder} was learned on another network or other data times "
            f"(key {manifest['network_key']}, now {network_key(network)}); learn it anew: {relearn}"
        )
    with np.load(folder / PROFILE_FILE) as z:
        slots, time_s, traversals = z["slots"], z["time_s"].astype(np.float64), z["traversals"].astype(np.float64)
    return TravelTimeProfile(
        network,
        float(manifest["slot_s"]),
        slots,
        time_s,
        traversals,
        tuple(manifest["sources"]),
        sha256_of(folder / PROFILE_FILE),
    )
