"""Re-run a sample of a study's committed runs; where every KPI agrees with its committed row to
the last digit, re-stamp that backend's committed rows with today's code digest, so that a change
that moved code without changing a result does not cost the study's compute again.

    python tools/verify_committed.py results/paper --backend static --sample 3
    python tools/verify_committed.py results/congestion --backend sumo --runs NAME,NAME --keep-stale _tt-forecast

Only rows of the code digests the re-run sample had are re-stamped; ``--keep-stale`` leaves the rows
whose names hold one of its substrings stale (those the change is meant to alter). The evidence (which runs, which digests, when) goes to ``results/<study>/verification.json``, and
the study report's header cites it. Rows whose re-run differs are left as they are (stale: the
next ``study run`` redoes them), and the tool exits 1.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import sys
import tempfile
from pathlib import Path

from ridepool_sumo.apps.study.collect import KPIS, STALE, as_json_values, committed_rows, run_columns, study_runs
from ridepool_sumo.apps.study.grid import load_study
from ridepool_sumo.apps.study.table import read_table, write_table
from ridepool_sumo.results import code_digest
from ridepool_sumo.sim.simulation import execute_run

COMPARED = (*KPIS, "rejections_by_hour", "requests_digest")
VERIFICATION_FILE = "verification.json"


def same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (a != a and b != b)
    return a == b or (str(a) == str(b))


def _unmeasured(value) -> bool:
    """A KPI the row was made without (a column added later): nothing to compare."""
    return value is None or (isinstance(value, float) and value != value)


def merged(before: dict | None, entry: dict) -> dict:
    """One backend's evidence: a verification of other scenarios' rows on the same day adds to it
    (each scenario has its own digest); one that re-stamps rows it stamped replaces it."""
    if before is None or before.get("date") != entry["date"] or set(before["new_digest"]) & set(entry["old_digests"]):
        return entry
    return {
        "date": entry["date"],
        "rows": before["rows"] + entry["rows"],
        "old_digests": sorted({*before["old_digests"], *entry["old_digests"]}),
        "new_digest": sorted({*before["new_digest"], *entry["new_digest"]}),
        "re_run": before["re_run"] + entry["re_run"],
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("study", type=Path)
    p.add_argument("--backend", choices=("static", "sumo"), default="static")
    p.add_argument("--sample", type=int, default=3, help="runs to re-run, spread over the committed ones")
    p.add_argument("--runs", default=None, help="comma-separated: re-run these committed runs instead of a spread")
    p.add_argument(
        "--keep-stale", default="", help="comma-separated name substrings of rows not to re-stamp (they are re-run)"
    )
    args = p.parse_args(argv)
    study = load_study(args.study)
    configs, _ = study_runs(study)
    rows = {n: r for n, r in committed_rows(study.folder).items() if r.get("backend") == args.backend and n in configs}
    names = sorted(rows)
    if not names:
        print(f"{args.study}: no committed {args.backend} rows")
        return 1
    if args.runs:
        sample = args.runs.split(",")
        unknown = [n for n in sample if n not in rows]
        if unknown:
            print(f"--runs: no committed {args.backend} row {unknown[0]!r}", file=sys.stderr)
            return 2
    else:
        step = max(1, len(names) // args.sample)
        sample = names[::step][: args.sample]
    evidence = []
    with tempfile.TemporaryDirectory(prefix="ridepool-verify-") as tmp:
        for name in sample:
            execute_run(configs[name], Path(tmp) / name, overwrite=True, progress=False)
            new = as_json_values(run_columns(Path(tmp), name, configs[name], recompute=False))
            kept = [k for k in COMPARED if k in rows[name] and not _unmeasured(rows[name][k])]
            diff = [k for k in kept if not same(new.get(k), rows[name][k])]
            evidence.append({"run": name, "identical": not diff, "differs_in": diff})
            print(f"{name}: {'identical' if not diff else 'DIFFERS in ' + ', '.join(diff)}")
    if not all(e["identical"] for e in evidence):
        return 1
    table = read_table(study.folder)
    old = sorted({rows[n]["code_digest"] for n in sample})
    mine = (table["backend"] == args.backend) & table["status"].isin(["ok", STALE])  # the bisection's rows too
    mine &= table["code_digest"].isin(old)
    for part in filter(None, args.keep_stale.split(",")):
        mine &= ~table["run"].str.contains(part, regex=False)
    digests = {s: code_digest(s, args.backend) for s in table.loc[mine, "scenario"].unique()}
    table.loc[mine, "code_digest"] = table.loc[mine, "scenario"].map(digests)
    table.loc[mine, "status"] = "ok"
    names = list(table.loc[mine, "run"])
    write_table(study.folder, table)
    path = study.folder / VERIFICATION_FILE
    doc = json.loads(path.read_text()) if path.is_file() else {}
    entry = {
        "date": dt.date.today().isoformat(),
        "rows": len(names),
        "old_digests": old,
        "new_digest": sorted(set(digests.values())),
        "re_run": evidence,
    }
    doc[args.backend] = merged(doc.get(args.backend), entry)
    path.write_text(json.dumps(doc, indent=2) + "\n")
    print(f"{len(names)} {args.backend} rows re-stamped; evidence in {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
