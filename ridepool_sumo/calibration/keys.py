"""Calibrations keyed on their inputs, by name.

A calibration is stored with the inputs it was computed from (``inputs`` in its JSON: a flat
mapping of plain names, e.g. ``"netconvert"`` or ``"data file manhattan/edges.csv"``, to short
values or digests) and found by the key of those inputs. A run whose inputs have no stored
calibration compares them with the ones that are stored, so its one-line refusal names what
changed instead of a bare hash.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from ridepool_sumo.paths import is_staging


def key_of(inputs: dict[str, str]) -> str:
    return hashlib.sha256(json.dumps(inputs, sort_keys=True).encode()).hexdigest()[:16]


def digest_of(*arrays: np.ndarray) -> str:
    """A short digest of arrays' bytes (link times, stop links), as an input's value."""
    h = hashlib.sha256()
    for arr in arrays:
        h.update(np.ascontiguousarray(arr).tobytes())
    return h.hexdigest()[:16]


def stored_inputs(home: Path, prefix: str) -> list[tuple[Path, dict[str, str]]]:
    """The stored calibrations of one kind (``<prefix>-<key>/``) in ``home`` and their inputs."""
    found = []
    for folder in sorted(f for f in home.glob(f"{prefix}-*") if not is_staging(f)):
        for name in ("calibration.json", "volumes.json"):
            try:
                found.append((folder, json.loads((folder / name).read_text())["inputs"]))
                break
            except (OSError, ValueError, KeyError):
                continue
    return found


def what_changed(stored: dict[str, str], now: dict[str, str]) -> str:
    """The inputs that differ, each named with its stored and present value when they are short."""
    parts = []
    for name in sorted(set(stored) | set(now)):
        old, new = stored.get(name, "(none)"), now.get(name, "(none)")
        if old != new:
            short = len(str(old)) + len(str(new)) <= 80
            parts.append(f"{name} ({old} -> {new})" if short else name)
    return ", ".join(parts) or "nothing by name (the key's format changed)"


def closest_change(home: Path, prefix: str, now: dict[str, str]) -> str | None:
    """What changed since the stored calibration nearest to ``now`` (fewest differing inputs), or None if none is stored."""
    stored = stored_inputs(home, prefix)
    if not stored:
        return None
    folder, inputs = min(stored, key=lambda item: sum(item[1].get(k) != v for k, v in now.items()))
    return f"{folder.name} was made for other inputs: {what_changed(inputs, now)}"
