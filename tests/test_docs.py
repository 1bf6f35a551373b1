"""The docs say what the code does: every scenario field is documented, the README is a guide."""

from __future__ import annotations

import re

from ridepool_sumo.paths import PROJECT_ROOT
from ridepool_sumo.scenario.tables import FIELDS


def test_every_scenario_field_is_documented_and_nothing_else():
    text = (PROJECT_ROOT / "docs" / "scenarios.md").read_text()
    documented = set(re.findall(r"^\| `(\w+)\.(\w+)` \|", text, re.M))
    declared = {(table, name) for table, names in FIELDS.items() for name in names}
    assert documented == declared, (sorted(declared - documented), sorted(documented - declared))


def test_the_readme_is_a_guide_and_cites_only_files_in_the_repository():
    readme = (PROJECT_ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 200
    for link in re.findall(r"\]\(([^)#:]+)\)", readme):
        assert (PROJECT_ROOT / link).exists(), link
