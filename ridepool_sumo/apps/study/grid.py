"""A study's grid: ``study.toml`` read into the run configs it asks for.

``[defaults]`` holds settings of every run (any :class:`~ridepool_sumo.sim.simulation.RunConfig` field);
each ``[[runs]]`` block is named and spans the product of its list-valued fields (scalars apply to
the whole block). ``policy = "nm-rl+rl"`` names a matching policy with its rebalancer. A run asked
for by several blocks is run once and carries every block's name (the report selects by block).
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path

from ridepool_sumo.errors import UsageError
from ridepool_sumo.sim.simulation import RunConfig

STUDY_FILE = "study.toml"
EXECUTORS = ("local", "ray")
_FIELDS = {f.name: f for f in dataclasses.fields(RunConfig)}
_TYPES = typing.get_type_hints(RunConfig)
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
    return config.policy if config.rebalancing == "none" else f"{config.policy}+{config.rebalancing}"


def config_identity(config: RunConfig) -> dict:
    """The config as JSON values, without machine-specific fields: equal for equal runs."""
    d = {k: v for k, v in dataclasses.asdict(config).items() if k not in _NOT_IDENTITY}
    return json.loads(json.dumps(d, sort_keys=True))


def run_name(config: RunConfig) -> str:
    """Readable folder name; a short hash is added when fields beyond the readable ones differ
    from their defaults, so that two different runs never share a folder."""
    window = f"{config.start.replace(':', '')}-{config.end.replace(':', '')}"
    scenario = f"_{config.scenario}" if config.backend == "sumo" and config.scenario != RunConfig.scenario else ""
    base = f"{config.date}_{window}_{config.backend}{scenario}_{variant_of(config)}_f{config.fleet}_s{config.seed}"
    shown = {
        "date",
        "start",
        "end",
        "backend",
        "policy",
        "rebalancing",
        "fleet",
        "seed",
        *(["scenario"] if scenario else []),
    }
    default = config_identity(RunConfig(date=config.date))
    extra = {k: v for k, v in config_identity(config).items() if k not in shown and v != default[k]}
    if not extra:
        return base
    return base + "_" + hashlib.sha256(json.dumps(extra, sort_keys=True).encode()).hexdigest()[:8]


def make_config(settings: dict, where: str) -> RunConfig:
    """A RunConfig from TOML values, each checked against the field's type."""
    values = {}
    for key, value in settings.items():
        if key == "policy":
            values["policy"], reb = split_variant(str(value))
            if reb != "none":
                values["rebalancing"] = reb
            continue
        if key not in _FIELDS:
            raise StudyError(f"{where}: unknown field {key!r}; known: {', '.join(sorted(_FIELDS))}")
        values[key] = _coerce(value, _TYPES[key], f"{where}: field {key!r}")
    try:
        config = RunConfig(**values)
        config.window_s()
    except (TypeError, ValueError) as exc:
        raise StudyError(f"{where}: {exc}") from None
    return config


def _coerce(value, hint, where: str):
    """TOML gives ints where a float is meant (``rebalance_every_s = 120``); anything else must match."""
    allowed = typing.get_args(hint) or (hint,)
    if value is None and type(None) in allowed:
        return None
    if float in allowed and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if not isinstance(value, tuple(a for a in allowed if a is not type(None))):
        raise StudyError(f"{where} must be {' or '.join(a.__name__ for a in allowed)}, got {value!r}")
    return value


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
