"""Learn a scenario's travel-time profile from earlier SUMO runs of it (their edgeData per slot).

    python -m ridepool_sumo.learn_times --scenario manhattan-background --from-runs RUN_DIR [RUN_DIR ...]

writes ``sumo_scenarios/<scenario>/profile/`` (or ``--out``), which ``run --tt profile`` and
``--tt forecast`` plan with (docs/forecast.md). Learn from runs of other days (or seeds) than those
you evaluate on, or the profile has seen the future it forecasts.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ridepool_sumo.apps.cli import add_data_dir_option, add_debug_option, guarded, setup_logging
from ridepool_sumo.errors import DataError, UsageError
from ridepool_sumo.forecast.profile import PROFILE_EDGEDATA_FILE, learn_profile, profile_folder, save_profile
from ridepool_sumo.paths import sha256_of
from ridepool_sumo.results import git_commit, package_versions
from ridepool_sumo.sumo_io.outputs import read_edgedata

PROG = "python -m ridepool_sumo.learn_times"


def run_source(run_dir: Path, scenario: str) -> tuple[Path, dict]:
    """A run folder's profile edgeData and what the run was, if it is a SUMO run of ``scenario``."""
    manifest_file = run_dir / "manifest.json"
    if not manifest_file.is_file():
        raise UsageError(f"--from-runs: {run_dir} is not a run folder (no manifest.json)")
    config = json.loads(manifest_file.read_text())["config"]
    if config.get("backend") != "sumo" or config.get("scenario") != scenario:
        raise UsageError(
            f"--from-runs: {run_dir} is a {config.get('backend')} run of scenario {config.get('scenario')}, "
            f"not a SUMO run of {scenario}"
        )
    edgedata = run_dir / "sumo" / PROFILE_EDGEDATA_FILE
    if not edgedata.is_file():
        raise DataError(edgedata, "missing: the run predates the profile's edgeData; run it again")
    keys = ("date", "start", "end", "fleet", "policy", "seed", "traffic_factor")
    return edgedata, {"run": run_dir.name, **{k: config.get(k) for k in keys}, "sha256": sha256_of(edgedata)}


@guarded(PROG)
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", required=True, help="a scenario under sumo_scenarios/ with SUMO runs of it")
    parser.add_argument("--from-runs", nargs="+", type=Path, required=True, help="SUMO run folders of the scenario")
    parser.add_argument("--out", type=Path, default=None, help="profile folder (default: the scenario's profile/)")
    add_data_dir_option(parser)
    add_debug_option(parser)
    args = parser.parse_args(argv)
    sources = [run_source(d, args.scenario) for d in args.from_runs]
    setup_logging()
    from ridepool_sumo.scenario import build_scenario

    scenario = build_scenario(args.scenario, args.data_dir)
    runs = [read_edgedata(path, scenario.sumo_edge_ids) for path, _ in sources]
    profile = learn_profile(scenario.planning_network, runs, tuple(s["run"] for _, s in sources))
    out = args.out or profile_folder(args.scenario)
    provenance = {
        "scenario": args.scenario,
        "runs": [s for _, s in sources],
        "git_commit": git_commit(),
        "versions": package_versions(),
    }
    save_profile(profile, out, provenance)
    learned = profile.traversals.sum(axis=1)
    print(
        f"profile of {len(runs)} run(s): {len(profile.slots)} slots of {profile.slot_s:.0f} s, "
        f"{learned.mean():,.0f} traversals a slot; written to {out}"
    )
    return 0
