"""Mutation testing with cosmic-ray: plant one small error at a time, run the fast tests, list the
errors no test noticed (the survivors).

    python tools/mutation.py                       # every group below (hours on 2 cores)
    python tools/mutation.py --groups metrics,td   # some groups
    python tools/mutation.py --report              # the last sessions' scores and survivors again
    python tools/mutation.py --groups metrics --ref 5742fd6   # an older revision with its own tests
    python tools/mutation.py --groups kernel --sample 60      # a seeded random sample of the mutants
    python tools/mutation.py --groups kernel --survivors      # only the stored session's survivors, with today's tests

Each group mutates its modules with the operators a tired developer's one-line slip resembles
(+/-, *//, comparison swaps, numbers, booleans, and/or, not, loops run zero times) and runs the
tests that guard them. The checkout is copied first (git's files, as they are in the working tree),
so the working tree is never touched; sessions are kept in ``.cache/mutation/`` for ``--report``.
Numba kernels get a fresh compile cache per mutant in the ``kernel`` group (a function inlined
from another module is not seen by numba's own cache check), compiled with bounds checks: a
buffer one element short is otherwise a silent write past its end, not a failing test.
"""

from __future__ import annotations

import argparse
import os
import shlex
import shutil
import sqlite3
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from ridepool_sumo.paths import DATA_ENV, resolve_data_dir  # noqa: E402

STORE = ROOT / ".cache" / "mutation"
# group -> (modules mutated, tests run, fresh numba cache per mutant)
GROUPS: dict[str, tuple[list[str], list[str], bool]] = {
    "kernel": (
        ["ridepool_sumo/core/insertion_kernel.py", "ridepool_sumo/core/insertion.py", "ridepool_sumo/core/stops.py"],
        ["tests/test_insertion.py", "tests/test_stops.py", "tests/test_controller.py"],
        True,
    ),
    "core": (
        ["ridepool_sumo/core/params.py", "ridepool_sumo/core/state.py"],
        ["tests/test_hand_values.py", "tests/test_controller.py", "tests/test_insertion.py"],
        False,
    ),
    "metrics": (
        ["ridepool_sumo/metrics.py"],
        [
            "tests/test_hand_values.py",
            "tests/test_metrics_rules.py",
            "tests/test_metrics_by_hour.py",
            "tests/test_plot.py",
        ],
        False,
    ),
    "policies": (
        [
            "ridepool_sumo/policies/base.py",
            "ridepool_sumo/policies/cost_based.py",
            "ridepool_sumo/policies/nm_rl.py",
            "ridepool_sumo/policies/rebalancing.py",
        ],
        ["tests/test_hand_values.py", "tests/test_rebalancing.py", "tests/test_learning.py", "tests/test_insertion.py"],
        False,
    ),
    "td": (["ridepool_sumo/learning/td.py"], ["tests/test_learning.py"], False),
    "calibrated": (["ridepool_sumo/data/calibrated.py"], ["tests/test_demand.py", "tests/test_hand_values.py"], False),
}
# every operator but the slips named above
EXCLUDED_OPERATORS = [
    r"core/ReplaceBinaryOperator_(?!Add_Sub|Sub_Add|Mul_Div|Div_Mul)",
    r"core/ReplaceUnaryOperator_(?!USub_UAdd|Not_Nothing)",
    r"core/(VariableReplacer|VariableInserter|ExceptionReplacer|RemoveDecorator|ReplaceBreakWithContinue|ReplaceContinueWithBreak)",
    r"core/ReplaceComparisonOperator_(Is|IsNot|In|NotIn)_",
    r"core/ReplaceComparisonOperator_.*_(Is|IsNot|In|NotIn)$",
]


def copy_checkout(dest: Path, ref: str | None = None) -> None:
    """The working tree's files (or, with ``ref``, that revision's tree) into ``dest``."""
    if ref is not None:
        archive = subprocess.run(["git", "archive", ref], cwd=ROOT, capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
        return
    files = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    for rel in files:
        src = ROOT / rel
        if src.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)


def config_text(modules: list[str], tests: list[str], fresh_cache: bool, timeout_s: float) -> str:
    pytest = f"{sys.executable} -m pytest -x -q -p no:cacheprovider -k 'not sumo' {' '.join(tests)}"
    command = (
        f"{sys.executable} {ROOT / 'tools' / 'mutation.py'} --fresh-numba-cache -- {pytest}" if fresh_cache else pytest
    )
    excluded = ", ".join(repr(e) for e in EXCLUDED_OPERATORS)
    return (
        "[cosmic-ray]\n"
        f"module-path = {modules!r}\n"
        f"timeout = {timeout_s}\n"
        "excluded-modules = []\n"
        f"test-command = {command!r}\n\n"
        '[cosmic-ray.distributor]\nname = "local"\n\n'
        f"[cosmic-ray.filters.operators-filter]\nexclude-operators = [{excluded}]\n"
    )


def keep_sample(session: Path, n: int, seed: int = 0) -> int:
    """Skip all but a seeded random sample of ``n`` of the session's pending mutants (for groups
    too slow to run whole: the score of a sample estimates the group's); returns how many there were."""
    import random

    from cosmic_ray.work_db import WorkDB
    from cosmic_ray.work_item import WorkerOutcome, WorkResult

    db = WorkDB(str(session), WorkDB.Mode.open)
    try:
        pending = sorted(item.job_id for item in db.pending_work_items)
        kept = set(random.Random(seed).sample(pending, min(n, len(pending))))
        db.set_multiple_results(
            [job for job in pending if job not in kept], WorkResult(worker_outcome=WorkerOutcome.SKIPPED)
        )
    finally:
        db.close()
    return len(pending)


def mutant_specs(session: Path) -> set[tuple]:
    """Where and how each of a session's mutants changes the code."""
    with sqlite3.connect(session) as db:
        return set(
            db.execute(
                "SELECT module_path, operator_name, occurrence, start_pos_row, start_pos_col FROM mutation_specs"
            )
        )


def reopen_survivors(session: Path, fresh: Path) -> int:
    """Make the survivors of ``session`` pending again (the killed keep their results); ``fresh``
    is a new session of the same group, which must hold the same mutants (else the modules changed
    and the stored positions would plant other slips). Returns how many were reopened."""
    if mutant_specs(session) != mutant_specs(fresh):
        raise SystemExit(f"{session.name}: the mutated modules changed since this session; run the group anew")
    with sqlite3.connect(session) as db:
        return db.execute("DELETE FROM work_results WHERE test_outcome = 'SURVIVED'").rowcount


def run_group(
    name: str, timeout_s: float, ref: str | None = None, sample: int | None = None, survivors: bool = False
) -> Path:
    modules, tests, fresh = GROUPS[name]
    STORE.mkdir(parents=True, exist_ok=True)
    session = session_file(name, ref)
    if survivors and not session.is_file():
        raise SystemExit(f"[{name}] no stored session to re-test; run the group first")
    if not survivors:
        session.unlink(missing_ok=True)
    with tempfile.TemporaryDirectory(prefix="mutation-") as tmp:
        work = Path(tmp)
        copy_checkout(work, ref)
        tests = [t for t in tests if (work / t).is_file()]  # an older revision may lack some
        cfg = work / "cosmic-ray.toml"
        cfg.write_text(config_text(modules, tests, fresh, timeout_s))
        # the copy lives elsewhere: give it this checkout's data directory (its default is relative to the checkout)
        env = {
            **os.environ,
            "PYTHONPATH": str(work),
            "NUMBA_CACHE_DIR": str(work / ".numba-cache"),
            DATA_ENV: str(resolve_data_dir()),
        }
        baseline = subprocess.run(
            shlex.split(tomllib.loads(cfg.read_text())["cosmic-ray"]["test-command"]),
            cwd=work,
            env=env,
            capture_output=True,
            text=True,
        )
        if baseline.returncode != 0:  # else every mutant would count as killed
            raise SystemExit(
                f"[{name}] the unmutated tests fail in the copy; fix that first:\n{baseline.stdout[-2000:]}"
            )
        if survivors:
            new = work / "fresh.sqlite"
            for step in (["cosmic-ray", "init", str(cfg), str(new)], ["cr-filter-operators", str(new), str(cfg)]):
                subprocess.run(step, cwd=work, env=env, check=True, capture_output=True)
            print(
                f"[{name}] re-testing the {reopen_survivors(session, new)} survivors of the stored session", flush=True
            )
            subprocess.run(["cosmic-ray", "exec", str(cfg), str(session)], cwd=work, env=env, check=True)
            return session
        for step in (
            ["cosmic-ray", "init", str(cfg), str(session)],
            ["cr-filter-operators", str(session), str(cfg)],
            ["cosmic-ray", "exec", str(cfg), str(session)],
        ):
            if step[0] == "cosmic-ray" and step[1] == "exec" and sample is not None:
                pool = keep_sample(session, sample)
                print(f"[{name}] a random sample of {min(sample, pool)} of its {pool} mutants (seed 0)", flush=True)
            print(f"[{name}] {' '.join(step[:2])}", flush=True)
            subprocess.run(step, cwd=work, env=env, check=True)
    return session


def session_file(name: str, ref: str | None) -> Path:
    return STORE / (f"{name}@{ref}.sqlite" if ref else f"{name}.sqlite")


def report(session: Path) -> tuple[int, int, list[str]]:
    """(killed, tested, survivor lines) of a session."""
    from cosmic_ray.work_db import WorkDB
    from cosmic_ray.work_item import TestOutcome, WorkerOutcome

    db = WorkDB(str(session), WorkDB.Mode.open)
    killed = tested = 0
    survivors = []
    try:
        for item, result in db.completed_work_items:
            if result.worker_outcome == WorkerOutcome.SKIPPED:
                continue
            tested += 1
            if result.test_outcome == TestOutcome.SURVIVED:
                m = item.mutations[0]
                changed = next(
                    (
                        line[1:].strip()
                        for line in (result.diff or "").splitlines()
                        if line.startswith("+") and not line.startswith("+++")
                    ),
                    "",
                )
                survivors.append(f"{m.module_path}:{m.start_pos[0]}  {m.operator_name.split('/')[-1]}  -> {changed}")
            else:
                killed += 1
    finally:
        db.close()
    return killed, tested, survivors


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--fresh-numba-cache":  # the kernel group's test command
        with tempfile.TemporaryDirectory(prefix="numba-") as cache:
            return subprocess.call(argv[2:], env={**os.environ, "NUMBA_CACHE_DIR": cache, "NUMBA_BOUNDSCHECK": "1"})
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--groups", default=",".join(GROUPS), help=f"comma-separated, of {', '.join(GROUPS)}")
    p.add_argument(
        "--timeout", type=float, default=600.0, help="seconds a mutant's tests may take (then it counts as killed)"
    )
    p.add_argument("--report", action="store_true", help="only print the stored sessions' results")
    p.add_argument("--ref", default=None, help="mutate this git revision's code with its own tests (a 'before' score)")
    p.add_argument(
        "--sample", type=int, default=None, help="test only a seeded random sample of this many mutants per group"
    )
    p.add_argument(
        "--survivors",
        action="store_true",
        help="re-test only the stored session's survivors with the current tests (after adding tests)",
    )
    args = p.parse_args(argv)
    groups = [g.strip() for g in args.groups.split(",") if g.strip()]
    unknown = [g for g in groups if g not in GROUPS]
    if unknown:
        p.error(f"unknown group(s) {unknown}; known: {', '.join(GROUPS)}")
    total_killed = total_tested = 0
    for name in groups:
        session = (
            session_file(name, args.ref)
            if args.report
            else run_group(name, args.timeout, args.ref, args.sample, args.survivors)
        )
        if not session.is_file():
            print(f"{name}: no session (run it first)")
            continue
        killed, tested, survivors = report(session)
        total_killed, total_tested = total_killed + killed, total_tested + tested
        print(f"\n{name}: {killed} of {tested} mutants killed ({killed / max(tested, 1):.0%}); survivors:")
        for line in survivors:
            print(f"  {line}")
    print(f"\nall: {total_killed} of {total_tested} killed ({total_killed / max(total_tested, 1):.0%})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
