"""The code digest covers exactly the code a run of a backend executes, as code (not text)."""

from __future__ import annotations

import shutil

import pytest

from ridepool_sumo.code_digest import engine_digest, run_modules
from ridepool_sumo.paths import PROJECT_ROOT


@pytest.fixture
def package_copy(tmp_path):
    """A copy of the package to edit, and its digests before any edit."""
    shutil.copytree(
        PROJECT_ROOT / "ridepool_sumo",
        tmp_path / "ridepool_sumo",
        ignore=shutil.ignore_patterns("__pycache__", "*.nb*"),
    )
    return tmp_path, {b: engine_digest(b, tmp_path) for b in ("static", "sumo")}


def edit(root, relative: str, old: str, new: str) -> None:
    path = root / "ridepool_sumo" / relative
    text = path.read_text()
    assert old in text, (relative, old)
    path.write_text(text.replace(old, new, 1))


def digests(root) -> dict[str, str]:
    return {b: engine_digest(b, root) for b in ("static", "sumo")}


def test_the_copy_has_the_checkout_s_digests(package_copy):
    root, before = package_copy
    assert before == digests(PROJECT_ROOT)
    assert before["static"] != before["sumo"]


def test_docstrings_comments_and_layout_do_not_count(package_copy):
    root, before = package_copy
    edit(
        root,
        "core/insertion.py",
        '"""',
        '"""A different module docstring.\n\n',
    )
    edit(root, "sim/controller.py", "\n    def ", "\n    # a comment a reviewer asked for\n\n    def ")
    edit(root, "core/params.py", '"""w_max:', '"""The longest wait, w_max:')
    assert digests(root) == before


def test_a_code_change_on_the_shared_path_changes_both(package_copy):
    root, before = package_copy
    edit(root, "core/params.py", "600", "601")
    after = digests(root)
    assert after["static"] != before["static"] and after["sumo"] != before["sumo"]


def test_the_sumo_backend_is_not_part_of_a_static_run(package_copy):
    root, before = package_copy
    edit(root, "sim/sumo/books.py", "return sorted(", "return list(sorted(")
    edit(
        root,
        "sim/sumo/books.py",
        "kind[i] == PICKUP or request[i] in picked, i))",
        "kind[i] == PICKUP or request[i] in picked, i)))",
    )
    after = digests(root)
    assert after["static"] == before["static"] and after["sumo"] != before["sumo"]


def test_applications_are_not_part_of_any_run(package_copy):
    root, before = package_copy
    edit(root, "apps/study/report.py", "def ", "def _unused_helper():\n    return 1\n\n\ndef ")
    assert digests(root) == before
    for backend in ("static", "sumo"):
        assert not [m for m in run_modules(backend, PROJECT_ROOT) if m.startswith("ridepool_sumo.apps")]


def test_a_module_imported_inside_a_function_counts(package_copy):
    root, before = package_copy
    (root / "ridepool_sumo" / "core" / "lazy_helper.py").write_text("X = 1\n")
    edit(
        root,
        "core/params.py",
        "\n\n\n",
        "\n\n\ndef _lazy():\n    from ridepool_sumo.core import lazy_helper\n\n    return lazy_helper.X\n\n\n",
    )
    changed = digests(root)
    assert "ridepool_sumo.core.lazy_helper" in run_modules("static", root)
    edit(root, "core/lazy_helper.py", "X = 1", "X = 2")
    assert digests(root)["static"] not in (changed["static"], before["static"])


def test_the_digest_s_own_code_is_not_part_of_it(package_copy):
    root, before = package_copy
    edit(root, "code_digest.py", "def module_file(", "def _spare():\n    return 0\n\n\ndef module_file(")
    assert digests(root) == before and "ridepool_sumo.code_digest" not in run_modules("static", root)
