"""What the study tests share: a tiny study file, an executor that runs in the test process,
and readers of the report's tables and figures."""

from __future__ import annotations

from pathlib import Path

from ridepool_sumo.apps.study.executors import RunTask, execute_task

TINY = """
[study]
description = "tiny"

[defaults]
start = "17:00"
end = "17:10"
fleet = 60

[[runs]]
name = "main"
date = "2024-02-22"
policy = ["myopic", "nm-rl+rl"]
"""


def write_study(folder: Path, text: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "study.toml").write_text(text)
    return folder


class InThisProcess:
    """An executor that runs each task here, one after the other: for tests of what a study does
    with finished runs, not of where they run (the local executor's tests spawn processes)."""

    def run(self, tasks: list[RunTask]):
        for i, task in enumerate(tasks):
            yield i, execute_task(task)

    def close(self) -> None:
        """Nothing to end."""


def cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def sections_in(folder):
    """The traffic sections writing figures into ``folder``, recording lines and figure names."""
    from ridepool_sumo.apps.study.report_traffic import TrafficSections

    class Recording(TrafficSections):
        def __init__(self):
            self.lines, self.figures, self.drawn = [], folder, []

        def add(self, *lines):
            self.lines += lines

        def figure(self, path, caption):
            self.drawn.append(path.name)

    return Recording()
