"""A run's configuration, declared once: every field's type, domain, unit, command-line option and
the backend or policy it applies to. ``run`` builds its options from it, study files are checked by
it, and a value outside a field's domain is one line naming the option (or the study field).

pydantic does the checking (``extra="forbid"``: an unknown field is an error; floats must be finite;
whole numbers must be whole). What applies where is checked after the fields: an option set away
from its default for a backend or policy that does not use it is refused with the reason, instead
of being ignored.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, model_validator

from ridepool_sumo.errors import UsageError
from ridepool_sumo.policies import POLICIES
from ridepool_sumo.policies.rebalancing import REBALANCERS

BACKENDS = ("static", "sumo")
PLAN_TIMES = ("sumo", "static", "hourly", "profile", "forecast")
"""What SUMO runs plan with: the taxis' realised times of the last refresh period, the data's daily
times, or a stack of layers by departure time (docs/forecast.md): the data's hourly times, the
scenario's learned profile, the profile corrected by the last period's deviation."""
POLICY_NAMES = tuple(sorted(POLICIES))
DEFAULT_SCENARIO = "manhattan"
SUMO_MARGIN = 0.05
"""The planner's margin in SUMO runs unless one is given: SUMO's times are forecasts, and in a
saturated fleet's plans, packed up to their promises, their errors add up along the plan
(docs/forecast.md, "The margin"). The static simulator drives the planned times exactly: 0."""


def clock_to_seconds(text: str) -> float:
    """``HH:MM`` (00:00-24:00) as seconds after midnight."""
    try:
        hh, mm = str(text).split(":")
        h, m = int(hh), int(mm)
    except ValueError:
        raise UsageError(f"not a clock time HH:MM: {text!r}") from None
    if not (0 <= h <= 24 and 0 <= m < 60) or (h == 24 and m):
        raise UsageError(f"clock time out of range (00:00-24:00): {text!r}")
    return float(h * 3600 + m * 60)


def parse_date(text: str, option: str | None = None) -> dt.date:
    """A calendar date YYYY-MM-DD (a day that exists); the error names ``option`` if given."""
    try:
        return dt.date.fromisoformat(str(text))
    except ValueError:
        raise UsageError(f"{option + ': ' if option else ''}not a date (YYYY-MM-DD): {text!r}") from None


def _clock(value: Any) -> str:
    clock_to_seconds(value)
    return value


def _date(value: Any) -> str:
    if isinstance(value, dt.date):  # an unquoted TOML date
        value = value.isoformat()
    parse_date(value)
    return value


def _whole(value: Any) -> Any:
    """Whole numbers only: no booleans, no 12.5 (a string from the command line is parsed)."""
    if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
        raise ValueError(f"not a whole number: {value!r}")
    return value


def _hour_factors(value: Any) -> Any:
    """``17=1.3,18=1.2`` (the command line's form) as {17: 1.3, 18: 1.2}; a mapping as it is."""
    if not isinstance(value, str):
        return value
    try:
        pairs = [part.split("=") for part in value.split(",") if part.strip()]
        return {int(h): float(f) for h, f in pairs}
    except ValueError:
        raise ValueError(f"not HOUR=FACTOR[,HOUR=FACTOR...] (e.g. 17=1.3,18=1.2): {value!r}") from None


ClockTime = Annotated[str, BeforeValidator(_clock)]
ServiceDate = Annotated[str, BeforeValidator(_date)]
WholeNumber = Annotated[int, BeforeValidator(_whole)]
HourFactors = Annotated[
    dict[Annotated[int, Field(ge=0, le=23)], Annotated[float, Field(gt=0)]], BeforeValidator(_hour_factors)
]


def _field(
    default: Any, help: str, option: str | None = None, applies: str | None = None, shown: str | None = None, **domain
) -> Any:
    """A field with its help text, its option (default ``--field-name``), where it applies and, where
    the default depends on the backend, the default the help shows."""
    extra = {"option": option, "applies": applies, "shown": shown}
    return Field(default, description=help, json_schema_extra=extra, **domain)


class RunConfig(BaseModel):
    """One run; a pure function of these fields (and the data) to a run folder."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    date: ServiceDate = _field(..., "service date YYYY-MM-DD")
    start: ClockTime = _field("00:00", "window start HH:MM; earlier requests are not simulated")
    end: ClockTime = _field("24:00", "window end HH:MM; later requests are not simulated, the fleet drains")
    fleet: WholeNumber = _field(1000, "number of vehicles", ge=1)
    policy: Literal[POLICY_NAMES] = _field("myopic", "matching policy")
    backend: Literal[BACKENDS] = _field("static", "what moves the vehicles: static link times or SUMO")
    seed: WholeNumber = _field(0, "seed of demand synthesis and initial positions", ge=0)
    beta: float | None = _field(None, "the NM-beta lookahead weight β (default 0.005)", applies="nm-beta", ge=0)
    link_times: Literal["daily", "hourly"] = _field(
        "daily", "static link times: daily mean (paper) or by clock hour", applies="static"
    )
    scenario: str = _field(
        DEFAULT_SCENARIO, "scenario under sumo_scenarios/: the city (both backends) and SUMO's world"
    )
    plan_times: Literal[PLAN_TIMES] = _field(
        "sumo",
        "plan with: the last period's SUMO-measured link times, the data's daily or hourly times, the learned "
        "profile, or the profile corrected live",
        option="--tt",
        applies="sumo",
    )
    margin: float = _field(
        0.0,
        "plan insertions as if every time from now on took 1 + this as long (the promises stay): SUMO's "
        "times are forecasts",
        applies="sumo",
        shown=f"{SUMO_MARGIN:g} in SUMO runs",
        ge=0,
        le=1,
    )
    tt_refresh_min: float = _field(5.0, "minutes between travel-time refreshes from SUMO", applies="sumo", gt=0)
    sumo_hourly_speeds: bool = _field(False, "set link speeds from the data's hourly times every hour", applies="sumo")
    traffic_factor: float = _field(
        1.0,
        "what-if: background traffic x this at every hour (scenarios with background traffic)",
        applies="sumo",
        gt=0,
    )
    traffic_factor_by_hour: HourFactors = _field(
        {},
        "what-if: background traffic of these clock hours x these, e.g. 17=1.3,18=1.2 (times --traffic-factor)",
        applies="sumo",
    )
    closures: str | None = _field(
        None, "what-if: a TOML file whose [closures] table closes links (edges, zones, polygon)", applies="sumo"
    )
    rebalancing: Literal[REBALANCERS] = _field("none", "idle-vehicle rebalancing")
    rebalance_every_s: float = _field(
        30.0, "τ: seconds between rebalancing rounds", option="--rebalance-every", applies="rebalancing", gt=0
    )
    values: str | None = _field(None, "value table folder (default: the shipped table)", applies="values")
    lam: float | None = _field(None, "λ scaling NM-RL's immediate cost gain", option="--lambda", applies="nm-rl", ge=0)
    positions_period_s: float = _field(
        30.0, "seconds between recorded vehicle positions", option="--positions-period", gt=0
    )
    demand_file: str | None = _field(None, "requests parquet/CSV (default: calibrated generator)", option="--demand")
    tlc_file: str | None = _field(None, "real TLC trip-record file to take the day's requests from", option="--tlc")
    initial_positions: str | None = _field(None, "CSV vehicle,node_id of start positions (default: random)")
    data_dir: str | None = _field(
        None, "input data directory (default: $RIDEPOOL_DATA, else ../shared/data beside the checkout)"
    )

    @model_validator(mode="before")
    @classmethod
    def _backend_defaults(cls, data: Any) -> Any:
        """A SUMO run not given a margin plans with :data:`SUMO_MARGIN`."""
        if isinstance(data, dict) and data.get("backend") == "sumo" and data.get("margin") is None:
            return {**data, "margin": SUMO_MARGIN}
        return data

    @model_validator(mode="after")
    def _window_and_scope(self) -> RunConfig:
        self.window_s()
        for name, info in type(self).model_fields.items():
            applies = (info.json_schema_extra or {}).get("applies")
            if applies and getattr(self, name) != info.default and not APPLIES[applies][0](self):
                raise ValueError(f"{option_of(name)} applies to {APPLIES[applies][1]} only")
        return self

    def window_s(self) -> tuple[float, float]:
        start, end = clock_to_seconds(self.start), clock_to_seconds(self.end)
        if end <= start:
            raise UsageError(f"--end ({self.end}) must be after --start ({self.start})")
        return start, end

    @property
    def variant(self) -> str:
        """Matching and rebalancing as a study names them: ``nm-rl+rl``."""
        return self.policy if self.rebalancing == "none" else f"{self.policy}+{self.rebalancing}"

    def folder_name(self) -> str:
        """The readable run-folder name: date, window, backend (and scenario), variant, fleet, seed."""
        window = f"{self.start.replace(':', '')}-{self.end.replace(':', '')}"
        scenario = f"_{self.scenario}" if self.scenario != DEFAULT_SCENARIO else ""
        world = f"{scenario}{self.what_if_name()}{self.planning_name()}"
        return f"{self.date}_{window}_{self.backend}{world}_{self.variant}_f{self.fleet}_s{self.seed}"

    def planning_name(self) -> str:
        """A SUMO run's planning times and margin in a folder name, unless the defaults: ``_tt-forecast_margin0.2``."""
        sumo = self.backend == "sumo"
        times = f"_tt-{self.plan_times}" if sumo and self.plan_times != "sumo" else ""
        return times + (f"_margin{self.margin:g}" if self.margin != (SUMO_MARGIN if sumo else 0.0) else "")

    def what_if_name(self) -> str:
        """The what-ifs in a folder name: ``_traffic1.2``, ``_traffic17x1.3``, ``_closed-NAME``."""
        parts = [f"_traffic{self.traffic_factor:g}"] if self.traffic_factor != 1.0 else []
        parts += [f"_traffic{h}x{f:g}" for h, f in sorted(self.traffic_factor_by_hour.items())]
        if self.closures:
            parts.append(f"_closed-{Path(self.closures).stem}")
        return "".join(parts)

    def replace(self, **changes: Any) -> RunConfig:
        """The same config with ``changes``, checked again."""
        return make_run_config({**self.model_dump(), **changes})


APPLIES: dict[str, tuple[Callable[[RunConfig], bool], str]] = {
    "static": (lambda c: c.backend == "static", "--backend static"),
    "sumo": (lambda c: c.backend == "sumo", "--backend sumo"),
    "nm-beta": (lambda c: c.policy in ("myopic", "nm-beta"), "--policy myopic and nm-beta"),
    "nm-rl": (lambda c: c.policy == "nm-rl", "--policy nm-rl"),
    "values": (lambda c: c.policy == "nm-rl" or c.rebalancing == "rl", "--policy nm-rl or --rebalancing rl"),
    "rebalancing": (lambda c: c.rebalancing != "none", "--rebalancing rejection and rl"),
}
"""Where a field applies: the predicate on the config, and how the error says it."""


def option_of(field: str) -> str:
    """The command-line option of a field."""
    extra = RunConfig.model_fields[field].json_schema_extra or {}
    return extra.get("option") or "--" + field.replace("_", "-")


def make_run_config(values: dict[str, Any], where: str | None = None) -> RunConfig:
    """A checked RunConfig; a bad value is one :class:`UsageError` line naming the option, or
    ``where: field name`` for a study file."""
    try:
        return RunConfig(**values)
    except ValidationError as exc:
        first = exc.errors()[0]
        field = str(first["loc"][0]) if first["loc"] else None
        message = str(first["msg"]).removeprefix("Value error, ")
        if field is None:
            raise UsageError(f"{where}: {message}" if where else message) from None
        if first["type"] == "extra_forbidden":
            known = ", ".join(sorted(RunConfig.model_fields))
            raise UsageError(f"{where + ': ' if where else ''}unknown field {field!r}; known: {known}") from None
        name = f"{where}: field {field!r}" if where else option_of(field)
        shown = "" if first["type"] == "value_error" else f", got {first['input']!r}"  # our own messages show it
        raise UsageError(f"{name}: {message}{shown}") from None
    except UsageError as exc:
        raise UsageError(f"{where}: {exc}" if where else str(exc)) from None
