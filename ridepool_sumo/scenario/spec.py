"""The scenario file (``sumo_scenarios/<name>/scenario.toml``): read, derived, checked.

Tables and fields (every field is checked; a bad one is one line naming the file and the field):

- ``[scenario]`` ``description``, ``rationale`` (why a what-if looks as it does) and ``extends``:
  the name of a scenario this one derives from. A derived file lists only what it changes: each
  table's fields replace the parent's field by field (``[closures]`` and ``[scenario]`` are never
  inherited: a closure is the what-if of the file that states it).
- ``[network]`` ``source`` (``data:manhattan``), ``day_type`` (week / sat / sun);
  ``[netconvert]`` ``options``; ``[sumo]`` ``vtypes`` (a file beside the scenario file),
  ``step_length`` (s), ``mesosim`` (SUMO's mesoscopic model instead of the microscopic one).
- ``[traffic]`` ``mode``: ``imposed`` (link speeds reproduce the data's link times, the fleet is
  the only traffic) or ``background`` (free-flow speeds plus background vehicles).
- ``[background]`` (mode ``background``): ``vtypes`` (a file with the vType ``background``),
  ``tau_s`` and ``portal_share`` of the OD model (:mod:`ridepool_sumo.traffic.od`),
  ``fleet_proxy`` (vehicles standing in for a typical fleet while the volume is calibrated),
  ``calibration_fleet`` (``{ size, policy, date }``: the real fleet that ``calibrate --with-fleet``
  puts on the road instead of the proxy; with ``window = [16, 20]`` its rounds run those clock
  hours in one run, so that each hour starts from the queues the hour before left),
  ``factor`` (x every hour's calibrated volume) and ``factor_by_hour`` (``{"17" = 1.3}``, x that
  clock hour on top), ``jam_relief`` (how a background jam ends: ``teleport``, SUMO's own rule, or
  ``stall``, the taxis' rule for background cars too: :class:`~ridepool_sumo.traffic.gridlock.BackgroundStalls`).
- ``[closures]`` closed links: ``edges`` (network edge ids), ``zones`` (TLC LocationIDs: every link
  with both ends in one of them), ``polygon`` (``[[lon, lat], ...]``: every link with both ends
  inside), ``rationale``.

A scenario whose network build (``[network]``, ``[netconvert]``, ``[sumo] vtypes``) equals its
parent's shares the parent's build folder, so its SUMO net and speed calibration are computed once.
"""

from __future__ import annotations

import datetime as dt
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from ridepool_sumo.data.roads import DAY_TYPES
from ridepool_sumo.errors import UsageError

TRAFFIC_MODES = ("imposed", "background")
_INHERITED = ("network", "netconvert", "sumo", "traffic", "background")
_FIELDS = {
    "scenario": {"name", "description", "rationale", "extends"},
    "network": {"source", "day_type"},
    "netconvert": {"options"},
    "sumo": {"vtypes", "step_length", "mesosim"},
    "traffic": {"mode"},
    "background": {
        "vtypes",
        "tau_s",
        "portal_share",
        "fleet_proxy",
        "calibration_fleet",
        "factor",
        "factor_by_hour",
        "jam_relief",
    },
    "closures": {"edges", "zones", "polygon", "rationale"},
}
_FILE_FIELDS = {("sumo", "vtypes"), ("background", "vtypes")}
JAM_RELIEFS = ("teleport", "stall")


@dataclass(frozen=True)
class CalibrationFleet:
    """The fleet on the road while ``calibrate --with-fleet`` refines the background volumes: the
    controller itself, this many taxis of this policy serving this day's demand."""

    size: int
    policy: str
    date: str
    window: tuple[int, int] | None = (
        None  # clock hours [start, end) run as one: each hour carries the last one's queues
    )

    def as_dict(self) -> dict:
        """What a stored hour records of its fleet (no ``window`` key without one, as hours stored before it existed)."""
        doc = {"size": self.size, "policy": self.policy, "date": self.date}
        return doc if self.window is None else {**doc, "window": list(self.window)}

    def window_hours(self) -> range | None:
        return None if self.window is None else range(*self.window)


@dataclass(frozen=True)
class BackgroundSpec:
    vtype_file: Path
    tau_s: float = 900.0
    portal_share: float = 0.25
    fleet_proxy: int = 2000
    factor: float = 1.0
    factor_by_hour: dict[int, float] = field(default_factory=dict)
    calibration_fleet: CalibrationFleet | None = None
    jam_relief: str = "teleport"

    def hour_factors(self) -> list[float]:
        """The volume factor of each clock hour 0..23."""
        return [self.factor * self.factor_by_hour.get(h, 1.0) for h in range(24)]

    def calibration_identity(self) -> dict:
        """What the calibrated volumes depend on (the factors do not: they scale the result); the
        jam rule only when it is not SUMO's own, so that volumes calibrated before it existed stay valid."""
        stall = {"jam_relief": self.jam_relief} if self.jam_relief != "teleport" else {}
        return {
            "vtypes": self.vtype_file.read_text(),
            "tau_s": self.tau_s,
            "portal_share": self.portal_share,
            "fleet_proxy": self.fleet_proxy,
            **stall,
        }


@dataclass(frozen=True)
class ClosureSpec:
    edge_ids: tuple[int, ...] = ()
    zone_ids: tuple[int, ...] = ()
    polygon: tuple[tuple[float, float], ...] = ()
    rationale: str = ""

    def __bool__(self) -> bool:
        return bool(self.edge_ids or self.zone_ids or self.polygon)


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
    traffic: str
    background: BackgroundSpec | None
    closures: ClosureSpec
    build_owner: str  # the scenario whose build folder (net, calibrations) this one uses
    rationale: str = ""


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
    return _checked(own_name, own_file, where, merged, own, owner)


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
            for table, key in _FILE_FIELDS
            if key in raw.get(table, {}) and Path(raw[table][key]).is_file()
        )
    return sorted(files)


def _chain(name: str, scenarios_dir: Path) -> list[tuple[str, Path, dict]]:
    chain: list[tuple[str, Path, dict]] = []
    while True:
        file = scenarios_dir / name / "scenario.toml"
        if not file.is_file():
            known = sorted(p.name for p in scenarios_dir.iterdir() if (p / "scenario.toml").is_file())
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


def _load(file: Path) -> dict:
    try:
        with open(file, "rb") as fh:
            raw = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"{file}: not valid TOML: {exc}") from None
    for table, values in raw.items():
        if table not in _FIELDS or not isinstance(values, dict):
            raise UsageError(f"{file}: unknown table [{table}]; known: {', '.join(_FIELDS)}")
        for key in values:
            if key not in _FIELDS[table]:
                raise UsageError(f"{file}: [{table}] unknown field {key!r}; known: {', '.join(sorted(_FIELDS[table]))}")
        for t, key in _FILE_FIELDS:  # files are relative to the scenario file that names them
            if t == table and key in values:
                values[key] = str((file.parent / str(values[key])).resolve())
    return raw


def _merge(chain: list[tuple[str, Path, dict]]) -> dict[str, dict]:
    merged: dict[str, dict] = {}
    for _, _, raw in reversed(chain):
        for table in _INHERITED:
            merged.setdefault(table, {}).update(raw.get(table, {}))
    return merged


def _net_identity(merged: dict[str, dict]) -> str:
    return json.dumps(
        [merged.get("network", {}), merged.get("netconvert", {}), merged.get("sumo", {}).get("vtypes")], sort_keys=True
    )


def _number(
    where: str, table: str, key: str, value, positive: bool = True, low: float | None = None, high: float | None = None
) -> float:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and (value > 0 if positive else True)
    ok = ok and (low is None or value >= low) and (high is None or value <= high)
    if not ok:
        bounds = f" within [{low}, {high}]" if low is not None else ""
        raise UsageError(
            f"{where}: [{table}] {key} must be a {'positive ' if positive else ''}number{bounds}, got {value!r}"
        )
    return float(value)


def _file(where: str, table: str, key: str, value) -> Path:
    path = Path(value)
    if not path.is_file():
        raise UsageError(f"{where}: [{table}] {key}: file {path} not found")
    return path


def _checked(name: str, file: Path, where: str, merged: dict[str, dict], own: dict, owner: str) -> ScenarioSpec:
    network, sumo, traffic = merged.get("network", {}), merged.get("sumo", {}), merged.get("traffic", {})
    if network.get("source") != "data:manhattan":
        raise UsageError(f'{where}: [network] source must be "data:manhattan", got {network.get("source")!r}')
    day_type = network.get("day_type", "week")
    if day_type not in DAY_TYPES:
        raise UsageError(f"{where}: [network] day_type must be one of {', '.join(DAY_TYPES)}, got {day_type!r}")
    options = merged.get("netconvert", {}).get("options", [])
    if not isinstance(options, list) or not all(isinstance(o, str) for o in options):
        raise UsageError(f"{where}: [netconvert] options must be a list of strings")
    if "vtypes" not in sumo:
        raise UsageError(f"{where}: [sumo] vtypes is required")
    mesosim = sumo.get("mesosim", False)
    if not isinstance(mesosim, bool):
        raise UsageError(f"{where}: [sumo] mesosim must be true or false, got {mesosim!r}")
    mode = traffic.get("mode", "imposed")
    if mode not in TRAFFIC_MODES:
        raise UsageError(f"{where}: [traffic] mode must be one of {', '.join(TRAFFIC_MODES)}, got {mode!r}")
    return ScenarioSpec(
        name=name,
        file=file,
        description=str(own.get("scenario", {}).get("description", "")),
        source=network["source"],
        day_type=day_type,
        netconvert_options=tuple(options),
        vtype_file=_file(where, "sumo", "vtypes", sumo["vtypes"]),
        step_length=_number(where, "sumo", "step_length", sumo.get("step_length", 1.0)),
        mesosim=mesosim,
        traffic=mode,
        background=_background(where, merged.get("background", {})) if mode == "background" else None,
        closures=_closures(where, own.get("closures", {})),
        build_owner=owner,
        rationale=str(own.get("scenario", {}).get("rationale", "")),
    )


def _background(where: str, bg: dict) -> BackgroundSpec:
    if "vtypes" not in bg:
        raise UsageError(f'{where}: [background] vtypes is required with [traffic] mode = "background"')
    by_hour = bg.get("factor_by_hour", {})
    if not isinstance(by_hour, dict):
        raise UsageError(f"{where}: [background] factor_by_hour must be a table of clock hour = factor")
    factors = {}
    for hour, value in by_hour.items():
        if not (hour.isdigit() and 0 <= int(hour) <= 23):
            raise UsageError(f"{where}: [background] factor_by_hour: {hour!r} is not a clock hour 0..23")
        factors[int(hour)] = _number(where, "background", f"factor_by_hour.{hour}", value)
    fleet_proxy = bg.get("fleet_proxy", 2000)
    if not isinstance(fleet_proxy, int) or isinstance(fleet_proxy, bool) or fleet_proxy < 0:
        raise UsageError(f"{where}: [background] fleet_proxy must be a whole number >= 0, got {fleet_proxy!r}")
    jam_relief = bg.get("jam_relief", "teleport")
    if jam_relief not in JAM_RELIEFS:
        raise UsageError(
            f"{where}: [background] jam_relief must be one of {', '.join(JAM_RELIEFS)}, got {jam_relief!r}"
        )
    vtype_file = _file(where, "background", "vtypes", bg["vtypes"])
    if 'id="background"' not in vtype_file.read_text():
        raise UsageError(f'{where}: [background] vtypes: {vtype_file} defines no vType id="background"')
    return BackgroundSpec(
        vtype_file=vtype_file,
        tau_s=_number(where, "background", "tau_s", bg.get("tau_s", 900.0)),
        portal_share=_number(
            where, "background", "portal_share", bg.get("portal_share", 0.25), positive=False, low=0.0, high=1.0
        ),
        fleet_proxy=fleet_proxy,
        factor=_number(where, "background", "factor", bg.get("factor", 1.0)),
        factor_by_hour=factors,
        calibration_fleet=_calibration_fleet(where, bg["calibration_fleet"]) if "calibration_fleet" in bg else None,
        jam_relief=jam_relief,
    )


def _calibration_fleet(where: str, fleet) -> CalibrationFleet:
    from ridepool_sumo.policies import POLICIES

    field_ = f"{where}: [background] calibration_fleet"
    if not isinstance(fleet, dict) or not {"size", "policy", "date"} <= set(fleet) <= {
        "size",
        "policy",
        "date",
        "window",
    }:
        raise UsageError(
            f'{field_} must be a table {{ size = 2000, policy = "myopic", date = "2024-02-22" }} (optionally window = [16, 20]), got {fleet!r}'
        )
    size, policy, date, window = fleet["size"], fleet["policy"], fleet["date"], fleet.get("window")
    if not isinstance(size, int) or isinstance(size, bool) or size < 1:
        raise UsageError(f"{field_}.size must be a whole number >= 1, got {size!r}")
    if policy not in POLICIES:
        raise UsageError(f"{field_}.policy must be one of {', '.join(sorted(POLICIES))}, got {policy!r}")
    try:
        dt.date.fromisoformat(str(date))
    except ValueError:
        raise UsageError(f"{field_}.date must be a date YYYY-MM-DD, got {date!r}") from None
    hours_ok = (
        isinstance(window, list)
        and len(window) == 2
        and all(isinstance(h, int) and not isinstance(h, bool) for h in window)
    )
    if window is not None and not (hours_ok and 0 <= window[0] < window[1] <= 24):
        raise UsageError(
            f"{field_}.window must be [START, END] clock hours with 0 <= START < END <= 24, got {window!r}"
        )
    return CalibrationFleet(size, policy, str(date), None if window is None else (window[0], window[1]))


def _closures(where: str, closures: dict) -> ClosureSpec:
    def ids(key: str) -> tuple[int, ...]:
        values = closures.get(key, [])
        if not isinstance(values, list) or not all(isinstance(v, int) and not isinstance(v, bool) for v in values):
            raise UsageError(f"{where}: [closures] {key} must be a list of whole numbers")
        return tuple(values)

    polygon = closures.get("polygon", [])
    ok = isinstance(polygon, list) and all(
        isinstance(p, list) and len(p) == 2 and all(isinstance(c, (int, float)) for c in p) for p in polygon
    )
    if not ok or (polygon and len(polygon) < 3):
        raise UsageError(f"{where}: [closures] polygon must be a list of at least 3 [lon, lat] points")
    return ClosureSpec(
        ids("edges"), ids("zones"), tuple((float(a), float(b)) for a, b in polygon), str(closures.get("rationale", ""))
    )
