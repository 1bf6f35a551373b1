"""The scenario file (``sumo_scenarios/<name>/scenario.toml``): read, derived, checked.

A scenario may ``extend`` another: each table's fields replace the parent's field by field
(``[closures]`` and ``[scenario]`` are never inherited: a closure is the what-if of the file that
states it). The merged tables are checked by their declarations (:mod:`.tables`; every field is
described in ``docs/scenarios.md``). A scenario whose network build (``[network]``,
``[netconvert]``, ``[sumo]``) equals its parent's shares the parent's build folder, so its
SUMO net and speed calibration are computed once.
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from ridepool_sumo.errors import UsageError
from ridepool_sumo.paths import own_scenarios_dir, scenario_folder
from ridepool_sumo.scenario.tables import FIELDS, FILE_FIELDS, SUMO_HOME_PREFIX, TABLES, BackgroundTable, checked

_INHERITED = ("network", "netconvert", "sumo", "traffic", "background", "zones", "demand")


@dataclass(frozen=True)
class BackgroundSpec:
    vtype_file: Path
    tau_s: float = 900.0
    portal_share: float = 0.25
    peak_trips_per_km: float = 9.0
    factor: float = 1.0
    factor_by_hour: dict[int, float] = field(default_factory=dict)

    def hour_factors(self) -> list[float]:
        """The volume factor of each clock hour 0..23."""
        return [self.factor * self.factor_by_hour.get(h, 1.0) for h in range(24)]


@dataclass(frozen=True)
class ClosureSpec:
    edge_ids: tuple[int, ...] = ()
    zone_ids: tuple[int, ...] = ()
    polygon: tuple[tuple[float, float], ...] = ()
    rationale: str = ""

    def __bool__(self) -> bool:
        return bool(self.edge_ids or self.zone_ids or self.polygon)


@dataclass(frozen=True)
class CitySpec:
    """A city's three input files (and clock-hour link times where the user has them)."""

    net_file: Path
    zones_file: Path
    zone_id_field: str
    trips_file: Path
    link_times: Path | None = None

    def files(self) -> list[Path]:
        return [self.net_file, self.zones_file, self.trips_file, *([self.link_times] if self.link_times else [])]


@dataclass(frozen=True)
class ScenarioSpec:
    name: str
    file: Path
    description: str
    source: str
    day_type: str
    netconvert_options: tuple[str, ...]
    vtype_file: Path
    step_length: float
    mesosim: bool
    sumo_options: tuple[str, ...]
    traffic: str
    background: BackgroundSpec | None
    closures: ClosureSpec
    build_owner: str  # the scenario whose build folder (net, calibrations) this one uses
    rationale: str = ""
    city: CitySpec | None = None  # a city brought as a SUMO net, zones and trips (None: Manhattan's data)
    values_home: Path | None = None  # the values/ folder of the nearest scenario in its chain that has one
    home: Path | None = None  # the build owner's folder (its build/ and calibration/)


def read_spec(name: str, scenarios_dir: Path) -> ScenarioSpec:
    """The scenario ``name`` with everything it inherits, checked."""
    chain = _chain(name, scenarios_dir)  # [name, parent, grandparent, ...]
    merged = _merge(chain)
    own_name, own_file, own = chain[0]
    where = str(own_file)
    net = _net_identity(merged)
    owner = own_name
    for parent_name, _, _ in chain[1:]:
        if _net_identity(_merge(_chain(parent_name, scenarios_dir))) != net:
            break
        owner = parent_name
    spec = _checked(own_name, own_file, where, merged, own, owner)
    homes = [f.parent / "values" for _, f, _ in chain if (f.parent / "values").is_dir()]
    home = next(f.parent for n, f, _ in chain if n == owner)
    return dataclasses.replace(spec, values_home=homes[0] if homes else None, home=home)


def read_closures(file: Path, option: str) -> ClosureSpec:
    """A what-if closure file (``--closures``): a TOML file with one ``[closures]`` table, checked
    as a scenario's own (:class:`~.tables.ClosuresTable`)."""
    where = f"{option} {file}"
    raw = _load(Path(file), where)
    extra = sorted(set(raw) - {"closures"})
    if extra or "closures" not in raw:
        raise UsageError(
            f"{where}: expected one [closures] table (edges, zones, polygon, rationale), got {sorted(raw)}"
        )
    table = checked(where, "closures", raw["closures"])
    return ClosureSpec(tuple(table.edges), tuple(table.zones), tuple(table.polygon), table.rationale)


def scenario_files(name: str, scenarios_dir: Path) -> list[Path]:
    """The files a scenario is made of: its folder's and its ancestors' (builds aside: they are
    generated and keyed on their inputs) and any file they name outside those folders. A run
    depends on these and on no other scenario, so adding a what-if does not touch other runs."""
    files: set[Path] = set()
    for _, file, raw in _chain(name, scenarios_dir):
        folder = file.parent
        files.update(p for p in folder.rglob("*") if p.is_file() and "build" not in p.relative_to(folder).parts)
        files.update(
            Path(raw[table][key])
            for table, key in FILE_FIELDS
            if key in raw.get(table, {}) and Path(raw[table][key]).is_file()
        )
    return sorted(files)


def _chain(name: str, scenarios_dir: Path) -> list[tuple[str, Path, dict]]:
    chain: list[tuple[str, Path, dict]] = []
    while True:
        file = scenario_folder(name, scenarios_dir) / "scenario.toml"
        if not file.is_file():
            folders = {scenarios_dir, own_scenarios_dir()}
            known = sorted(
                p.name for d in folders if d.is_dir() for p in d.iterdir() if (p / "scenario.toml").is_file()
            )
            asked = f"{chain[-1][1]}: [scenario] extends" if chain else "--scenario"
            raise UsageError(f"{asked}: no scenario {name!r} ({file} missing); known: {', '.join(known)}")
        if any(n == name for n, _, _ in chain):
            raise UsageError(
                f"{file}: [scenario] extends forms a cycle: {' -> '.join([n for n, _, _ in chain] + [name])}"
            )
        raw = _load(file)
        declared = raw.get("scenario", {}).get("name", name)
        if declared != name:
            raise UsageError(f"{file}: [scenario] name is {declared!r}, its folder {name!r}; make them equal")
        chain.append((name, file, raw))
        parent = raw.get("scenario", {}).get("extends")
        if parent is None:
            return chain
        if not isinstance(parent, str):
            raise UsageError(f"{file}: [scenario] extends must be a scenario name, got {parent!r}")
        name = parent


def _load(file: Path, where: str | None = None) -> dict:
    where = where or str(file)
    try:
        with open(file, "rb") as fh:
            raw = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"{where}: not valid TOML: {exc}") from None
    except OSError as exc:
        raise UsageError(f"{where}: cannot read: {exc.strerror}") from None
    for table, values in raw.items():
        if table not in TABLES or not isinstance(values, dict):
            raise UsageError(f"{where}: unknown table [{table}]; known: {', '.join(TABLES)}")
        for key in values:  # named in the file that writes it, not in the one that extends it
            if key not in FIELDS[table]:
                raise UsageError(f"{where}: [{table}] unknown field {key!r}; known: {', '.join(sorted(FIELDS[table]))}")
        for t, key in FILE_FIELDS:  # files are relative to the scenario file that names them
            if t == table and key in values:
                values[key] = str(resolve_file(str(values[key]), file.parent))
    return raw


def resolve_file(name: str, folder: Path) -> Path:
    """A scenario file's file: ``sumo:PATH`` inside the installed SUMO, else relative to ``folder``."""
    if name.startswith(SUMO_HOME_PREFIX):
        from ridepool_sumo.sumo_io.binaries import sumo_file

        return sumo_file(name.removeprefix(SUMO_HOME_PREFIX))
    return (folder / name).resolve()


def _merge(chain: list[tuple[str, Path, dict]]) -> dict[str, dict]:
    merged: dict[str, dict] = {}
    for _, _, raw in reversed(chain):
        for table in _INHERITED:
            merged.setdefault(table, {}).update(raw.get(table, {}))
    return merged


def _net_identity(merged: dict[str, dict]) -> str:
    return json.dumps([merged.get("network", {}), merged.get("netconvert", {}), merged.get("sumo", {})], sort_keys=True)


def _checked(name: str, file: Path, where: str, merged: dict[str, dict], own: dict, owner: str) -> ScenarioSpec:
    head = checked(where, "scenario", own.get("scenario", {}))
    network = checked(where, "network", merged.get("network", {}))
    netconvert = checked(where, "netconvert", merged.get("netconvert", {}))
    sumo = checked(where, "sumo", merged.get("sumo", {}))
    traffic = checked(where, "traffic", merged.get("traffic", {}))
    background = checked(where, "background", merged.get("background", {})) if traffic.mode == "background" else None
    closures = checked(where, "closures", own.get("closures", {}))
    city = None
    if network.source == "net":
        for table in ("zones", "demand"):
            if table not in merged or not merged[table]:
                raise UsageError(f'{where}: a city (network source = "net") needs a [{table}] table')
        zones = checked(where, "zones", merged["zones"])
        demand = checked(where, "demand", merged["demand"])
        city = CitySpec(network.net, zones.file, zones.id_field, demand.trips, network.link_times)
    elif merged.get("zones") or merged.get("demand"):
        raise UsageError(
            f'{where}: [zones] and [demand] belong to a city (network source = "net"); {network.source} has its own'
        )
    return ScenarioSpec(
        name=name,
        file=file,
        description=head.description,
        source=network.source,
        day_type=network.day_type,
        netconvert_options=tuple(netconvert.options),
        vtype_file=Path(sumo.vtypes),
        step_length=float(sumo.step_length),
        sumo_options=tuple(sumo.options),
        mesosim=sumo.mesosim,
        traffic=traffic.mode,
        background=None if background is None else _background(background),
        closures=ClosureSpec(tuple(closures.edges), tuple(closures.zones), tuple(closures.polygon), closures.rationale),
        build_owner=owner,
        rationale=head.rationale,
        city=city,
    )


def _background(bg: BackgroundTable) -> BackgroundSpec:
    return BackgroundSpec(
        vtype_file=Path(bg.vtypes),
        tau_s=float(bg.tau_s),
        portal_share=float(bg.portal_share),
        peak_trips_per_km=float(bg.peak_trips_per_km),
        factor=float(bg.factor),
        factor_by_hour={int(h): float(f) for h, f in bg.factor_by_hour.items()},
    )
