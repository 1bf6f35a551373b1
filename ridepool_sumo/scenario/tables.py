"""The tables of a scenario file, each field declared once with its domain (pydantic,
``extra="forbid"``). :mod:`.spec` merges a scenario with the ones it extends, checks the merged
tables here and builds the scenario from them; a bad field is one line naming the file, the table
and the field."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, FilePath, ValidationError, field_validator, model_validator

from ridepool_sumo.data.roads import DAY_TYPES
from ridepool_sumo.errors import UsageError
from ridepool_sumo.run_config import WholeNumber

TRAFFIC_MODES = ("imposed", "background")
NETWORK_SOURCES = ("data:manhattan", "net")
"""``data:manhattan``: the Alonso-Mora CSVs of the data directory; ``net``: the SUMO net ``net`` names."""
SUMO_HOME_PREFIX = "sumo:"
"""A file named ``sumo:tools/...`` is inside the installed SUMO (``$SUMO_HOME``)."""
Positive = Annotated[float, Field(gt=0)]


class _Table(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class ScenarioTable(_Table):
    name: str | None = None
    description: str = ""
    rationale: str = ""
    extends: str | None = None


class NetworkTable(_Table):
    source: Literal[NETWORK_SOURCES]
    day_type: Literal[tuple(DAY_TYPES)] = "week"
    net: FilePath | None = None
    link_times: FilePath | None = None

    @model_validator(mode="after")
    def _net_with_its_source(self) -> NetworkTable:
        if (self.source == "net") != (self.net is not None):
            raise ValueError('source = "net" and a net file go together (net = "city.net.xml")')
        if self.link_times is not None and self.source != "net":
            raise ValueError(f"link_times: {self.source} brings its own link times")
        return self


class ZonesTable(_Table):
    file: FilePath
    id_field: str = "id"


class DemandTable(_Table):
    trips: FilePath


class NetconvertTable(_Table):
    options: list[str] = []


class SumoTable(_Table):
    vtypes: FilePath
    step_length: Positive = 1.0
    mesosim: bool = False
    options: list[str] = []


class TrafficTable(_Table):
    mode: Literal[TRAFFIC_MODES] = "imposed"


class BackgroundTable(_Table):
    vtypes: FilePath
    tau_s: Positive = 900.0
    portal_share: float = Field(0.25, ge=0.0, le=1.0)
    peak_trips_per_km: Positive = 9.0
    factor: Positive = 1.0
    factor_by_hour: dict[Annotated[int, Field(ge=0, le=23)], Positive] = {}

    @field_validator("vtypes")
    @classmethod
    def _background_vtype(cls, path: Path) -> Path:
        if 'id="background"' not in path.read_text():
            raise ValueError(f'{path} defines no vType id="background"')
        return path


class ClosuresTable(_Table):
    edges: list[WholeNumber] = []
    zones: list[WholeNumber] = []
    polygon: list[tuple[float, float]] = []
    rationale: str = ""

    @field_validator("polygon")
    @classmethod
    def _ring(cls, polygon: list[tuple[float, float]]) -> list[tuple[float, float]]:
        if polygon and len(polygon) < 3:
            raise ValueError("must be a list of at least 3 [lon, lat] points")
        return polygon


TABLES: dict[str, type[_Table]] = {
    "scenario": ScenarioTable,
    "network": NetworkTable,
    "netconvert": NetconvertTable,
    "sumo": SumoTable,
    "traffic": TrafficTable,
    "background": BackgroundTable,
    "closures": ClosuresTable,
    "zones": ZonesTable,
    "demand": DemandTable,
}
FIELDS = {table: set(model.model_fields) for table, model in TABLES.items()}
"""Every table's fields (the docs list them; ``tests/test_docs.py`` checks)."""
FILE_FIELDS = {
    ("sumo", "vtypes"),
    ("background", "vtypes"),
    ("network", "net"),
    ("network", "link_times"),
    ("zones", "file"),
    ("demand", "trips"),
}
"""Fields naming a file, relative to the scenario file that names it (or ``sumo:`` + a path in SUMO)."""


def checked(where: str, table: str, values: dict) -> _Table:
    """Table ``table`` of a scenario file, checked; a bad field is one :class:`UsageError` line."""
    try:
        return TABLES[table](**values)
    except ValidationError as exc:
        first = exc.errors()[0]
        field = ".".join(str(part) for part in first["loc"] if part != "[key]")
        message = str(first["msg"]).removeprefix("Value error, ")
        if first["type"] == "extra_forbidden":
            known = ", ".join(sorted(FIELDS[table]))
            raise UsageError(f"{where}: [{table}] unknown field {field!r}; known: {known}") from None
        shown = "" if first["type"] in ("value_error", "missing") else f", got {first['input']!r}"
        raise UsageError(f"{where}: [{table}] {field}: {message}{shown}") from None
