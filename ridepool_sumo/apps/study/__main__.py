"""``python -m ridepool_sumo.study``: run a study, rebuild its report, find a fleet, or a quick grid.

run STUDY        run what is missing (reused: same config and code, or a current row of the
                 committed comparison.csv where the run folder is absent), then write the report
report STUDY     rebuild comparison.csv, figures/ and report.md from runs/ (and the current
                 committed rows of runs whose folders are absent)
fleet-for        the fleet a policy needs for a service rate (bisection; a study's [fleet_for]
                 or options)
quick OUT        write a study.toml from comma-separated lists, then run it
"""

from __future__ import annotations

import argparse
import logging
import sys
import tempfile
import time
from pathlib import Path

from ridepool_sumo.apps.cli import add_data_dir_option, add_debug_option, guarded, positive_int, setup_logging
from ridepool_sumo.apps.study.collect import collect, current_committed_rows
from ridepool_sumo.apps.study.executors import make_executor
from ridepool_sumo.apps.study.fleet_for import find_fleet, fleet_configs, mean_service
from ridepool_sumo.apps.study.grid import EXECUTORS, STUDY_FILE, Study, load_study
from ridepool_sumo.apps.study.report import write_report
from ridepool_sumo.apps.study.runner import run_configs
from ridepool_sumo.errors import UsageError
from ridepool_sumo.paths import check_output

log = logging.getLogger("ridepool_sumo.study")


def run_study(study: Study, executor, progress: bool = True, only: list[str] | None = None) -> int:
    """Grid, then the fleet bisection, then the report; returns the number of failed runs. With
    ``only``, the runs of these blocks, and no bisection."""
    t0 = time.perf_counter()
    runs = study.runs
    if only:
        unknown = sorted(set(only) - {b for names in study.blocks.values() for b in names})
        if unknown:
            raise UsageError(f"--only: {study.folder / STUDY_FILE} has no block {', '.join(unknown)}")
        runs = {name: c for name, c in runs.items() if set(study.blocks[name]) & set(only)}
    done = run_configs(
        runs,
        study.runs_dir,
        executor,
        desc=study.folder.name,
        progress=progress,
        committed=set(current_committed_rows(study)),
    )
    failed = len(done.failed)
    spec = study.fleet_for
    if spec is not None and not only:
        refs = fleet_configs(study.defaults, spec.reference, list(spec.dates), spec.reference_fleet)
        ref_done = run_configs(
            refs,
            study.runs_dir,
            executor,
            desc=f"fleet-for reference {spec.reference} @ {spec.reference_fleet}",
            progress=progress,
        )
        if ref_done.failed:
            log.error("fleet-for skipped: reference runs failed: %s", ", ".join(ref_done.failed))
        else:
            target = mean_service(study.runs_dir, list(refs))
            try:
                answer = find_fleet(
                    study.defaults,
                    spec.policy,
                    list(spec.dates),
                    target,
                    spec.low,
                    spec.high,
                    spec.step,
                    study.runs_dir,
                    executor,
                    progress,
                )
                log.info("fleet-for: %s", answer.line())
            except RuntimeError as exc:  # a probe run failed: its record is in runs/, the report says what is missing
                log.error("fleet-for stopped: %s", exc)
                failed += 1
    path = write_report(study, collect(study))
    log.info("study %s: %s; %.0f s; report %s", study.folder.name, done.line(), time.perf_counter() - t0, path)
    return failed


def quick_study_text(args: argparse.Namespace) -> str:
    """A study.toml for a grid given on the command line."""

    def toml_list(text: str, number: bool = False) -> str:
        items = [x.strip() for x in text.split(",") if x.strip()]
        return "[" + ", ".join(x if number else f'"{x}"' for x in items) + "]"

    lines = [
        "[study]",
        'description = "Quick grid from the command line."',
        "",
        "[defaults]",
        f'start = "{args.start}"',
        f'end = "{args.end}"',
        f"seed = {args.seed}",
        "",
        "[[runs]]",
        'name = "main"',
        f"date = {toml_list(args.dates)}",
        f"fleet = {toml_list(args.fleets, True)}",
        f"policy = {toml_list(args.policies)}",
        f"backend = {toml_list(args.backends)}",
    ]
    return "\n".join(lines) + "\n"


def add_executor_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--executor", choices=EXECUTORS, default=None, help="where runs execute (default: the study's, else local)"
    )
    p.add_argument(
        "--address", default=None, help="ray: an existing cluster, 'auto' or HOST:PORT (default: start a local Ray)"
    )
    p.add_argument(
        "--workers", type=positive_int, default=None, help="parallel runs (default: the study's, else all cores)"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar (logs only)")


class DefaultsWhereUnsaid(argparse.ArgumentDefaultsHelpFormatter):
    """Shows an option's default unless its help says it, or it has none to show (None, a flag)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if "default" in text or any(action.default is nothing for nothing in (None, False, argparse.SUPPRESS)):
            return text
        return super()._get_help_string(action)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m ridepool_sumo.study",
        description=__doc__.split("\n\n")[0],
        formatter_class=DefaultsWhereUnsaid,
    )
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser(
        "run",
        help="run what a study is missing, then write its report",
        formatter_class=DefaultsWhereUnsaid,
    )
    run.add_argument("study", type=Path, help=f"study folder (holding {STUDY_FILE})")
    run.add_argument(
        "--only", type=lambda s: s.split(","), default=None, help="run only these blocks (comma-separated names)"
    )
    add_executor_options(run)
    report = sub.add_parser(
        "report",
        help="rebuild a study's report from its run folders",
        formatter_class=DefaultsWhereUnsaid,
    )
    report.add_argument("study", type=Path)
    report.add_argument("--recompute", action="store_true", help="recompute KPIs from the events (not summary.json)")
    ff = sub.add_parser(
        "fleet-for",
        help="fleet a policy needs for a service rate (bisection)",
        formatter_class=DefaultsWhereUnsaid,
    )
    ff.add_argument(
        "--service", type=float, required=True, help="target service rate, a fraction (0.943) or percent (94.3)"
    )
    ff.add_argument("--policy", default="nm-rl", help="policy[+rebalancing] whose fleet is searched")
    ff.add_argument("--dates", default="2024-02-22", help="comma-separated days; the mean service over them counts")
    ff.add_argument("--start", default="00:00", help="window start, HH:MM")
    ff.add_argument("--end", default="24:00", help="window end, HH:MM")
    ff.add_argument("--backend", choices=("static", "sumo"), default="static", help="simulator of the probe runs")
    ff.add_argument("--low", type=positive_int, default=500, help="smallest fleet probed")
    ff.add_argument("--high", type=positive_int, default=3000, help="largest fleet probed")
    ff.add_argument("--step", type=positive_int, default=50, help="answer's resolution [vehicles]")
    ff.add_argument(
        "--runs", type=Path, default=Path("results/fleet-for/runs"), help="folder for (and reuse of) the probe runs"
    )
    add_executor_options(ff)
    add_data_dir_option(ff)
    quick = sub.add_parser(
        "quick",
        help="a grid from comma-separated lists, as a study folder",
        formatter_class=DefaultsWhereUnsaid,
    )
    quick.add_argument("out", type=Path, help="study folder to create (study.toml is written into it)")
    quick.add_argument("--policies", default="myopic,nm-rl", help="policy[+rebalancing], e.g. nm-rl+rl")
    quick.add_argument("--fleets", default="1000", help="comma-separated fleet sizes")
    quick.add_argument("--dates", default="2024-02-22", help="comma-separated days")
    quick.add_argument("--backends", default="static", help="comma-separated: static, sumo")
    quick.add_argument("--start", default="17:00", help="window start, HH:MM")
    quick.add_argument("--end", default="18:00", help="window end, HH:MM (24:00 the end of the day)")
    quick.add_argument("--seed", type=int, default=0, help="random seed of every run")
    add_executor_options(quick)
    for sp in sub.choices.values():
        add_debug_option(sp)
    return p


@guarded(
    "python -m ridepool_sumo.study",
    on_interrupt="finished runs are kept, the one in progress is not written; study run resumes",
)
def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging()
    if args.command == "quick":
        check_output(args.out, "OUT")
        text = quick_study_text(args)
        with tempfile.TemporaryDirectory() as tmp:  # checked before anything is written
            (Path(tmp) / STUDY_FILE).write_text(text, encoding="utf-8")
            try:
                load_study(Path(tmp))
            except UsageError as exc:  # named as the file it would have been
                raise UsageError(str(exc).replace(tmp, str(args.out))) from None
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / STUDY_FILE).write_text(text, encoding="utf-8")
        args.study = args.out
    if args.command == "fleet-for":
        return fleet_for_command(args)
    study = load_study(args.study)
    if args.command == "report":
        print(f"written: {write_report(study, collect(study, recompute=args.recompute))}")
        return 0
    executor = make_executor(args.executor or study.executor, args.workers or study.workers, args.address)
    try:
        failed = run_study(study, executor, progress=not args.no_progress, only=args.only)
    finally:
        executor.close()
    print(
        f"written: {study.folder / 'report.md'}"
        + (f"; {failed} runs failed (see runs/*.failed.json)" if failed else "")
    )
    return 1 if failed else 0


def fleet_for_command(args: argparse.Namespace) -> int:
    target = args.service / 100 if args.service > 1 else args.service
    settings = {
        "start": args.start,
        "end": args.end,
        "backend": args.backend,
        **({"data_dir": args.data_dir} if args.data_dir else {}),
    }
    dates = [d.strip() for d in args.dates.split(",") if d.strip()]
    if not 0 < target <= 1:
        raise UsageError(f"--service must be a rate in (0, 1] or a percentage, got {args.service}")
    if args.low >= args.high:
        raise UsageError(f"--low ({args.low}) must be below --high ({args.high})")
    executor = make_executor(args.executor or "local", args.workers, args.address)
    try:
        answer = find_fleet(
            settings,
            args.policy,
            dates,
            target,
            args.low,
            args.high,
            args.step,
            args.runs,
            executor,
            not args.no_progress,
        )
    finally:
        executor.close()
    print(answer.line())
    return 0


if __name__ == "__main__":
    sys.exit(main())
