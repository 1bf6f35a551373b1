"""A study's grid: ``study.toml`` read into the run configs it asks for.

``[defaults]`` holds settings of every run (any :class:`~ridepool_sumo.run_config.RunConfig` field);
each ``[[runs]]`` block is named and spans the product of its list-valued fields (scalars apply to
the whole block). ``policy = "nm-rl+rl"`` names a matching policy with its rebalancer. A run asked
for by several blocks is run once and carries every block's name (the report selects by block).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from ridepool_sumo.errors import UsageError
from ridepool_sumo.run_config import DEFAULT_SCENARIO, RunConfig, make_run_config

STUDY_FILE = "study.toml"
EXECUTORS = ("local", "ray")
# where the run's data come from is the machine's business, not the run's identity
_NOT_IDENTITY = ("data_dir",)


class StudyError(UsageError):
    """A study file that cannot be run; the message names the file and the field."""


@dataclass(frozen=True)
class FleetFor:
    """Bisection over fleet size: the fleet ``policy`` needs to reach ``reference``'s service."""

    policy: str
    reference: str
    reference_fleet: int
    dates: tuple[str, ...]
    low: int
    high: int
    step: int = 50


@dataclass
class Study:
    folder: Path
    description: str
    runs: dict[str, RunConfig]  # run name -> config
    blocks: dict[str, list[str]]  # run name -> the blocks asking for it
    defaults: dict = field(default_factory=dict)
    executor: str = "local"
    workers: int | None = None
    fleet_for: FleetFor | None = None

    @property
    def runs_dir(self) -> Path:
        return self.folder / "runs"


def split_variant(variant: str) -> tuple[str, str]:
    """``"nm-rl+rl"`` -> ("nm-rl", "rl"); a bare policy has no rebalancing."""
    policy, _, rebalancing = variant.partition("+")
    return policy, rebalancing or "none"


def variant_of(config: RunConfig) -> str:
    return config.variant


def config_identity(config: RunConfig) -> dict:
    """The config as JSON values, without machine-specific fields: equal for equal runs."""
    d = {k: v for k, v in config.model_dump().items() if k not in _NOT_IDENTITY}
    return json.loads(json.dumps(d, sort_keys=True))


def run_name(config: RunConfig) -> str:
    """Readable folder name; a short hash is added when fields beyond the readable ones differ
    from their defaults, so that two different runs never share a folder."""
    base = config.folder_name()
    scenario = config.scenario != DEFAULT_SCENARIO
    shown = {
        "date",
        "start",
        "end",
        "backend",
        "policy",
        "rebalancing",
        "fleet",
        "seed",
        "plan_times",
        "margin",
        *(["scenario", "traffic_factor", "traffic_factor_by_hour", "closures"] if scenario else []),
    }
    default = config_identity(RunConfig(date=config.date))
    extra = {k: v for k, v in config_identity(config).items() if k not in shown and v != default[k]}
    if not extra:
        return base
    return base + "_" + hashlib.sha256(json.dumps(extra, sort_keys=True).encode()).hexdigest()[:8]


def make_config(settings: dict, where: str) -> RunConfig:
    """A RunConfig from TOML values, checked by its declared fields (one line naming the field)."""
    values = dict(settings)
    if "policy" in values:
        values["policy"], rebalancing = split_variant(str(values["policy"]))
        if rebalancing != "none":
            values["rebalancing"] = rebalancing
    try:
        return make_run_config(values, where)
    except UsageError as exc:
        raise StudyError(str(exc)) from None


def expand_block(defaults: dict, block: dict, where: str) -> list[RunConfig]:
    """The product of a block's list-valued fields, in the order they are written."""
    settings = {**defaults, **{k: v for k, v in block.items() if k != "name"}}
    axes = {k: v for k, v in settings.items() if isinstance(v, list)}
    for k, v in axes.items():
        if not v:
            raise StudyError(f"{where}: field {k!r} is an empty list")
    fixed = {k: v for k, v in settings.items() if k not in axes}
    return [make_config({**fixed, **dict(zip(axes, combo))}, where) for combo in itertools.product(*axes.values())]


def load_study(folder: Path) -> Study:
    """Read ``<folder>/study.toml``; every problem is one :class:`StudyError` line."""
    folder = Path(folder)
    path = folder / STUDY_FILE
    if not path.is_file():
        raise StudyError(f"{path}: no study file (a study folder holds {STUDY_FILE})")
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(f"{path}: not valid TOML: {exc}") from None
    head = doc.get("study", {})
    executor = head.get("executor", "local")
    if executor not in EXECUTORS:
        raise StudyError(f"{path}: [study] executor must be one of {', '.join(EXECUTORS)}, got {executor!r}")
    defaults = doc.get("defaults", {})
    blocks = doc.get("runs", [])
    if not blocks:
        raise StudyError(f"{path}: no [[runs]] block")
    runs: dict[str, RunConfig] = {}
    tags: dict[str, list[str]] = {}
    for i, block in enumerate(blocks):
        name = block.get("name") or f"block{i + 1}"
        for config in expand_block(defaults, block, f"{path}: [[runs]] {name!r}"):
            key = run_name(config)
            runs.setdefault(key, config)
            tags.setdefault(key, [])
            if name not in tags[key]:
                tags[key].append(name)
    fleet_for = _fleet_for(doc.get("fleet_for"), path)
    return Study(folder, head.get("description", ""), runs, tags, defaults, executor, head.get("workers"), fleet_for)


def _fleet_for(section: dict | None, path: Path) -> FleetFor | None:
    if section is None:
        return None
    try:
        return FleetFor(
            policy=section["policy"],
            reference=section["reference"],
            reference_fleet=int(section["reference_fleet"]),
            dates=tuple(section["dates"]),
            low=int(section["low"]),
            high=int(section["high"]),
            step=int(section.get("step", 50)),
        )
    except KeyError as exc:
        raise StudyError(f"{path}: [fleet_for] needs field {exc.args[0]!r}") from None
