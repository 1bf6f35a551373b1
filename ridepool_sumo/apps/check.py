"""Check a run folder's event books: ``python -m ridepool_sumo.check RUN [RUN ...]``.

The properties are those of :mod:`ridepool_sumo.audit`, recomputed from the folder alone (its
events and, for a SUMO run, SUMO's own stop, person and trip outputs). Exit code 1 when any fails.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ridepool_sumo.apps.cli import add_debug_option, guarded
from ridepool_sumo.audit import audit_books
from ridepool_sumo.results import read_run


@guarded("python -m ridepool_sumo.check")
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m ridepool_sumo.check", description="Check the event books of run folders."
    )
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--json", action="store_true", help="print the full result (with examples) as JSON")
    add_debug_option(parser)
    args = parser.parse_args(argv)
    ok = True
    for run in args.runs:
        tables, _, manifest = read_run(run)
        sumo_dir = run / "sumo" if manifest.get("backend") == "sumo" else None
        result = audit_books(tables, int(manifest["service_params"]["capacity"]), sumo_dir)
        ok &= result["passed"]
        if args.json:
            print(json.dumps({"run": str(run), **result}, indent=2, default=str))
            continue
        print(f"{run}: {'passed' if result['passed'] else 'FAILED'}")
        for name, check in result["checks"].items():
            n = check["violations"]
            print(f"  {name:22s} {f'{n} violations' if n else 'ok'}")
            for example in check["examples"][:3]:
                print(f"      e.g. {example}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
