"""Scenario files: inheritance field by field, what a run depends on, the one-line errors, and the
shipped four."""

from __future__ import annotations

import pytest
from helpers import BACKGROUND_VTYPES

from ridepool_sumo.errors import UsageError
from ridepool_sumo.results import code_digest
from ridepool_sumo.scenario import SCENARIOS_DIR
from ridepool_sumo.scenario.spec import read_spec, scenario_files


def write_scenario(root, name: str, text: str) -> None:
    (root / name).mkdir()
    (root / name / "scenario.toml").write_text(text)


BASE = '[network]\nsource = "data:manhattan"\n[sumo]\nvtypes = "%s"\n' % (
    SCENARIOS_DIR / "manhattan" / "vtypes.add.xml"
)


def test_a_derived_scenario_inherits_field_by_field_and_shares_the_build(tmp_path):
    write_scenario(
        tmp_path,
        "base",
        BASE + '[traffic]\nmode = "background"\n[background]\nvtypes = "%s"\ntau_s = 600.0\n' % BACKGROUND_VTYPES,
    )
    write_scenario(
        tmp_path,
        "more",
        '[scenario]\nextends = "base"\n[background]\nfactor = 1.2\nfactor_by_hour = {"17" = 1.5}\n[closures]\nedges = [1]\n',
    )
    write_scenario(
        tmp_path, "meso", '[scenario]\nextends = "more"\n[sumo]\nmesosim = true\nvtypes = "%s"\n' % BACKGROUND_VTYPES
    )
    spec = read_spec("more", tmp_path)
    assert (spec.background.tau_s, spec.background.factor, spec.build_owner) == (600.0, 1.2, "base")
    assert spec.background.hour_factors()[17] == pytest.approx(1.8) and spec.background.hour_factors()[16] == 1.2
    assert spec.closures.edge_ids == (1,)
    meso = read_spec("meso", tmp_path)
    assert meso.mesosim and meso.build_owner == "meso"  # another vType file: its own build
    assert not meso.closures and meso.background.factor == 1.2  # closures are not inherited, the rest is


def test_a_run_depends_on_its_own_scenario_files_only(tmp_path):
    """What a run's code digest hashes of the scenarios: its chain's folders (builds aside) and the
    files they name elsewhere, so that adding or editing another scenario keeps a study's runs."""
    write_scenario(
        tmp_path, "base", BASE + '[traffic]\nmode = "background"\n[background]\nvtypes = "%s"\n' % BACKGROUND_VTYPES
    )
    (tmp_path / "base" / "build").mkdir()
    (tmp_path / "base" / "build" / "net.xml").write_text("generated")
    (tmp_path / "base" / "notes.txt").write_text("rationale")
    write_scenario(tmp_path, "more", '[scenario]\nextends = "base"\n[background]\nfactor = 1.2\n')
    write_scenario(tmp_path, "other", '[scenario]\nextends = "base"\n[background]\nfactor = 0.8\n')
    vtypes = SCENARIOS_DIR / "manhattan" / "vtypes.add.xml"
    expected = sorted(
        [
            tmp_path / "base" / "scenario.toml",
            tmp_path / "base" / "notes.txt",
            tmp_path / "more" / "scenario.toml",
            vtypes,
            BACKGROUND_VTYPES,
        ]
    )
    assert scenario_files("more", tmp_path) == expected
    assert tmp_path / "more" / "scenario.toml" not in scenario_files("other", tmp_path)
    whatif, base = "manhattan-fifth-avenue-holiday", "manhattan-background"
    assert SCENARIOS_DIR / whatif / "scenario.toml" not in scenario_files(base, SCENARIOS_DIR)
    assert set(scenario_files(base, SCENARIOS_DIR)) < set(scenario_files(whatif, SCENARIOS_DIR))
    assert code_digest(base, "sumo") != code_digest(whatif, "sumo")


@pytest.mark.parametrize(
    "text, message",
    [
        ('[scenario]\nextends = "loop"\n', "cycle"),
        ('[scenario]\nextends = "nowhere"\n', "no scenario 'nowhere'"),
        (BASE + "[background]\nfactr = 2\n", "unknown field 'factr'"),
        (BASE + '[traffic]\nmode = "heavy"\n', "[traffic] mode"),
        (
            BASE + '[traffic]\nmode = "background"\n[background]\nvtypes = "%s"\nfactor = -1\n' % BACKGROUND_VTYPES,
            "[background] factor",
        ),
        (
            BASE
            + '[traffic]\nmode = "background"\n[background]\nvtypes = "%s"\nfactor_by_hour = {"25" = 1.1}\n'
            % BACKGROUND_VTYPES,
            "factor_by_hour.25: Input should be less than or equal to 23",
        ),
        (
            BASE
            + '[traffic]\nmode = "background"\n[background]\nvtypes = "%s"\njam_relief = "stall"\n' % BACKGROUND_VTYPES,
            "[background] unknown field 'jam_relief'",
        ),
        (
            BASE
            + '[traffic]\nmode = "background"\n[background]\nvtypes = "%s"\n'
            % (SCENARIOS_DIR / "manhattan" / "vtypes.add.xml"),
            'no vType id="background"',
        ),
        (BASE + "[closures]\npolygon = [[1.0, 2.0]]\n", "polygon"),
        (
            BASE
            + '[traffic]\nmode = "background"\n[background]\nvtypes = "%s"\npeak_trips_per_km = 0\n'
            % BACKGROUND_VTYPES,
            "[background] peak_trips_per_km",
        ),
        (
            BASE
            + '[traffic]\nmode = "background"\n[background]\nvtypes = "%s"\nfleet_proxy = 700\n' % BACKGROUND_VTYPES,
            "[background] unknown field 'fleet_proxy'",
        ),
    ],
)
def test_bad_scenario_files_are_one_line_naming_file_and_field(tmp_path, text, message):
    write_scenario(tmp_path, "loop", text)
    with pytest.raises(UsageError, match=message.replace("[", r"\[").replace("]", r"\]")) as err:
        read_spec("loop", tmp_path)
    assert "\n" not in str(err.value)


def test_the_shipped_scenarios_resolve():
    names = sorted(p.parent.name for p in SCENARIOS_DIR.glob("*/scenario.toml"))
    assert names == [
        "adlershof",
        "manhattan",
        "manhattan-background",
        "manhattan-fifth-avenue-holiday",
    ], "at most four, by design"
    specs = {name: read_spec(name, SCENARIOS_DIR) for name in names}
    assert specs["manhattan"].traffic == "imposed" and specs["manhattan-background"].traffic == "background"
    bg, closed = (specs[n].background for n in ("manhattan-background", "manhattan-fifth-avenue-holiday"))
    assert bg == closed, "the closure is a what-if on the same traffic"
    assert all(s.build_owner == "manhattan" for n, s in specs.items() if n.startswith("manhattan"))
    assert specs["adlershof"].build_owner == "adlershof" and specs["adlershof"].city is not None
    assert (
        specs["manhattan-fifth-avenue-holiday"].closures.rationale and specs["manhattan-fifth-avenue-holiday"].rationale
    )
