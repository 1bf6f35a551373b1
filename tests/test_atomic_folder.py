"""Folders replaced whole (:func:`ridepool_sumo.paths.atomic_folder`): a reader sees the old folder
or the new one, and a writer killed at any point loses neither."""

from __future__ import annotations

import pytest

from ridepool_sumo.paths import atomic_folder, is_staging, restore_interrupted


def test_a_replacement_swaps_the_whole_folder_and_an_error_keeps_the_old(tmp_path):
    target = tmp_path / "store"
    with atomic_folder(target) as staging:
        (staging / "a.json").write_text("1")
    with pytest.raises(RuntimeError), atomic_folder(target) as staging:
        (staging / "a.json").write_text("2")
        raise RuntimeError("killed half-way")
    assert (target / "a.json").read_text() == "1" and [p.name for p in tmp_path.iterdir()] == ["store"]


def test_a_swap_killed_between_its_renames_is_restored_by_the_next_look(tmp_path):
    """The kill left the old folder moved aside and no target: the next writer (or a reader that
    calls :func:`restore_interrupted`) puts it back before anything else, so it writes on top of it."""
    target = tmp_path / "store"
    aside = tmp_path / "store.old-x1" / "old"
    aside.mkdir(parents=True)
    (aside / "a.json").write_text("old")
    (tmp_path / "store.tmp-x2").mkdir()  # the new folder the kill left unfinished
    assert is_staging(aside.parent) and is_staging(tmp_path / "store.tmp-x2") and not is_staging(target)
    restore_interrupted(target)
    assert (target / "a.json").read_text() == "old" and not aside.parent.exists()
    with atomic_folder(target) as staging:
        (staging / "b.json").write_text((target / "a.json").read_text() + "+new")
    assert (target / "b.json").read_text() == "old+new"
