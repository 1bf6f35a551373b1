"""Benchmark: one SUMO hour (17:00-18:00, 2024-02-22, 2,000 taxis, myopic, micro 1 s) vs static.

Prints the wall-time split (SUMO stepping and its vehicle updates per second, controller
planning, dispatch calls, travel-time refresh, state sync, output writing), the target ratio
(controller + dispatch + refresh + sync over SUMO stepping: <= 25 % in the imposed world, <= 10 %
with background traffic), the wall time per simulated hour (the window, the drain after it and,
with background traffic, the warm-up before it; goal with background traffic: <= 5 min) and the
KPIs of the SUMO run beside the static-link-time baseline.

    python tools/bench/sumo_hour.py [--fleet 2000] [--start 17:00 --end 18:00] [--tt sumo|static] [--scenario manhattan-background]
        [--sumo-option=--threads --sumo-option=2]

``--sumo-option`` appends to SUMO's command line of this benchmark only (e.g. ``--threads 2``, which
SUMO's maintainers call experimental): a way to measure an option before a scenario adopts it in
its ``[sumo] options``, where it becomes part of the build's key.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fleet", type=int, default=2000)
    parser.add_argument("--date", default="2024-02-22")
    parser.add_argument("--start", default="17:00")
    parser.add_argument("--end", default="18:00")
    parser.add_argument("--policy", default="myopic")
    parser.add_argument("--tt", default="sumo", choices=("sumo", "static"))
    parser.add_argument(
        "--scenario", default="manhattan", help="the SUMO scenario (e.g. manhattan-background: calibrated hours only)"
    )
    parser.add_argument("--keep", type=Path, default=None, help="keep the two run folders under this directory")
    parser.add_argument("--sumo-option", action="append", default=[], help="appended to SUMO's command line")
    args = parser.parse_args()
    if args.sumo_option:
        _append_sumo_options(args.sumo_option)

    from ridepool_sumo.core.params import ServiceParams
    from ridepool_sumo.inputs import load_inputs
    from ridepool_sumo.metrics import kpi_table
    from ridepool_sumo.run_config import RunConfig
    from ridepool_sumo.sim.simulation import execute_run
    from ridepool_sumo.sim.sumo.session import BACKGROUND_WARMUP_S
    from ridepool_sumo.sumo_io.outputs import STATISTICS_FILE

    inputs = load_inputs()
    common = dict(date=args.date, start=args.start, end=args.end, fleet=args.fleet, policy=args.policy)
    with tempfile.TemporaryDirectory() as tmp:
        root = args.keep or Path(tmp)
        _, static = execute_run(
            RunConfig(**common, backend="static"), root / "static", overwrite=True, progress=False, inputs=inputs
        )
        t0 = time.perf_counter()
        _, sumo = execute_run(
            RunConfig(**common, backend="sumo", plan_times=args.tt, scenario=args.scenario),
            root / "sumo",
            overwrite=True,
            progress=True,
            inputs=inputs,
        )
        wall = time.perf_counter() - t0
        manifest = json.loads((root / "sumo" / "manifest.json").read_text())
        calls = manifest["sumo"]["dispatch_calls"]
        events = manifest["event_digests"]["stops"][:16]
        performance = ET.parse(root / "sumo" / "sumo" / STATISTICS_FILE).getroot().find("performance")
        updates = float(performance.get("vehicleUpdatesPerSecond"))
    tm, sm = sumo["timings"], sumo["timings"]["sumo"]
    controller = tm["matching_s"]
    overhead = controller + sm["dispatch_s"] + sm["refresh_s"] + sm["sync_s"]
    simulated_h = tm["steps"] * ServiceParams().step_s / 3600.0  # the window and the drain
    background = "sumo_traffic" in sumo and "background" in sumo["sumo_traffic"]
    warmup_h = BACKGROUND_WARMUP_S / 3600.0 if background else 0.0
    target = "10 %, with background traffic" if background else "25 %, in the imposed world"
    print(
        f"\nSUMO {args.scenario} {args.date} {args.start}-{args.end}, {args.fleet} taxis, {args.policy}, planning with {args.tt} times"
    )
    print(f"wall time {wall:.1f} s (incl. drain after the window and writing); stop events digest {events}")
    print(
        f"simulated {simulated_h:.2f} h (window and drain) + {warmup_h:.1f} h warm-up: {wall / 60.0 / (simulated_h + warmup_h):.1f} min wall per simulated hour"
    )
    print(
        f"  SUMO stepping        {sm['stepping_s']:8.1f} s ({updates:,.0f} vehicle updates per second, SUMO's statistics)"
    )
    print(f"  state sync           {sm['sync_s']:8.1f} s")
    print(f"  controller planning  {controller:8.1f} s")
    print(
        f"  dispatch calls       {sm['dispatch_s']:8.1f} s ({calls:,} dispatchTaxi, {1e3 * sm['dispatch_s'] / max(calls, 1):.2f} ms each)"
    )
    print(f"  travel-time refresh  {sm['refresh_s']:8.1f} s (all-pairs in a worker process)")
    print(f"  adding persons       {sm['persons_s']:8.1f} s")
    print(f"  writing/other        {wall - tm['backend_s'] - tm['matching_s'] - tm['dispatch_s']:8.1f} s")
    print(
        f"(controller + dispatch + refresh + sync) / SUMO stepping = {overhead / sm['stepping_s']:.1%} (target <= {target})"
    )
    print()
    print(kpi_table({"static": static, "sumo": sumo}))


def _append_sumo_options(extra: list[str]) -> None:
    """SUMO's command line of this process's runs with ``extra`` at its end."""
    from ridepool_sumo.sim.sumo import session

    command = session.sumo_command
    session.sumo_command = lambda *args, **kwargs: [*command(*args, **kwargs), *extra]


if __name__ == "__main__":
    main()
