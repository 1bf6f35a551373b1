"""Every declared field of the run configuration refuses every value outside its domain, by rule:
one line naming the option, exit 2, no traceback, nothing written (hypothesis draws the values
from each field's declaration, so a field added later is covered without a new case)."""

from __future__ import annotations

import contextlib
import io
import typing

import annotated_types
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ridepool_sumo.apps.run import main
from ridepool_sumo.run_config import RunConfig, option_of

SCOPE = {"beta": ["--policy", "nm-beta"], "lam": ["--policy", "nm-rl"], "tt_refresh_min": ["--backend", "sumo"]}
"""Options that apply only with another option: given with it, so that the domain is what is tested."""


def outside(name: str):
    """A strategy of command-line texts outside field ``name``'s declared domain (None: no domain to leave)."""
    info = RunConfig.model_fields[name]
    annotation = info.annotation
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    base = args[0] if args and typing.get_origin(annotation) is not typing.Literal else annotation  # X | None -> X
    if typing.get_origin(annotation) is typing.Literal:
        return st.text(min_size=1, max_size=8).filter(
            lambda s: s not in typing.get_args(annotation) and not s.startswith("-")
        )
    if name in ("start", "end"):
        return st.one_of(
            st.integers(25, 99).map(lambda h: f"{h}:00"), st.integers(60, 99).map(lambda m: f"10:{m}"), st.just("noon")
        )
    if name == "date":
        return st.one_of(st.integers(13, 99).map(lambda m: f"2024-{m}-01"), st.just("2024-02-30"), st.just("tomorrow"))
    bounds = [m for m in info.metadata if isinstance(m, (annotated_types.Ge, annotated_types.Gt))]
    if base in (int, float) or bounds:
        low = bounds[0].ge if bounds and isinstance(bounds[0], annotated_types.Ge) else bounds[0].gt if bounds else None
        below = (
            []
            if low is None
            else [st.floats(-1e6, low, exclude_max=isinstance(bounds[0], annotated_types.Ge)).map(repr)]
        )
        odd = [st.sampled_from(["nan", "inf", "-inf", "many"])]
        if base is int:
            odd.append(st.floats(0.1, 1e4).filter(lambda x: not x.is_integer()).map(repr))
        return st.one_of(*below, *odd)
    return None


DOMAINS = {name: s for name in RunConfig.model_fields if (s := outside(name)) is not None}


def test_the_domains_cover_the_numbers_choices_clocks_and_dates():
    assert {"date", "start", "end", "fleet", "seed", "beta", "lam", "policy", "backend", "tt_refresh_min"} <= set(
        DOMAINS
    )


@pytest.mark.parametrize("name", sorted(DOMAINS))
def test_a_value_outside_a_field_s_domain_is_one_line_exit_2(name, tmp_path_factory):
    @settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
    @given(value=DOMAINS[name])
    def check(value):
        out = tmp_path_factory.mktemp("run") / "out"
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            code = main([*SCOPE.get(name, []), f"{option_of(name)}={value}", "--out", str(out)])
        lines = err.getvalue().strip().splitlines()
        assert code == 2 and len(lines) == 1 and "Traceback" not in err.getvalue(), (value, err.getvalue())
        assert not out.exists()

    check()


def test_a_sumo_run_plans_with_the_sumo_margin_unless_given_one():
    """SUMO's times are forecasts, the static simulator's are driven exactly: a SUMO run not given a
    margin plans with ``SUMO_MARGIN``, a static one with none, and a folder name shows a margin
    only where it is not its backend's default."""
    from pydantic import ValidationError

    from ridepool_sumo.run_config import SUMO_MARGIN

    sumo = RunConfig(date="2024-02-22", backend="sumo")
    assert sumo.margin == SUMO_MARGIN > 0 and "_margin" not in sumo.folder_name()
    none = RunConfig(date="2024-02-22", backend="sumo", margin=0.0)
    assert none.margin == 0.0 and "_margin0_" in none.folder_name()
    assert RunConfig(date="2024-02-22").margin == 0.0
    with pytest.raises(ValidationError, match="--margin applies to --backend sumo only"):
        RunConfig(date="2024-02-22", margin=SUMO_MARGIN)
    assert RunConfig.model_validate(none.model_dump()).margin == 0.0, "a manifest's margin stays what it was"
