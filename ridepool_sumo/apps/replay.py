"""Watch a run in sumo-gui: ``python -m ridepool_sumo.replay RUN [--print]``.

A replay is written from the run's events (any backend) into ``RUN/replay/``: every vehicle
enters at its start node when the window opens and drives, by SUMO's own routing, through its
pickup and drop-off stops in the order served, staying at each until the time the run left it
(``until``), parked off the lane; every served passenger appears at submission on the pickup
stop and rides the vehicle that served them (``lines="v<k>"``) to the drop-off stop. A vehicle
that drives faster than in the run waits at its next stop, one that drives slower is late:
stop times are the run's, driving between them is SUMO's on the scenario's net (its link speeds,
not a SUMO run's calibrated ones). Rejected requests and relocations without a stop are not
shown. SUMO runs write their replay at the end of the run; static runs on first use here.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
from pathlib import Path

from ridepool_sumo.apps.cli import add_debug_option, guarded, setup_logging
from ridepool_sumo.sim.replay_config import CONFIG_FILE, REPLAY_DIR, replay_run
from ridepool_sumo.sumo_io.binaries import sumo_binary


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) or sys.platform in ("darwin", "win32")


@guarded("python -m ridepool_sumo.replay")
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m ridepool_sumo.replay",
        description="Open a run in sumo-gui (its replay is written on first use).",
    )
    parser.add_argument("run", type=Path, help="run folder")
    parser.add_argument(
        "--print", dest="print_only", action="store_true", help="only write the replay and print the command"
    )
    parser.add_argument("--rebuild", action="store_true", help="write the replay again")
    parser.add_argument("--data-dir", default=None, help="input data directory (for the scenario's net)")
    add_debug_option(parser)
    args = parser.parse_args(argv)
    setup_logging()
    cfg = args.run / REPLAY_DIR / CONFIG_FILE
    if args.rebuild or not cfg.is_file():
        cfg = replay_run(args.run, data_dir=args.data_dir)
    gui = shutil.which("sumo-gui") or sumo_binary("sumo-gui")
    command = f"{gui} -c {cfg}"
    if args.print_only or not has_display():
        print(f"replay written; open with: {command}" + ("" if args.print_only else "  (no display here)"))
        return 0
    return subprocess.call([gui, "-c", str(cfg)])


if __name__ == "__main__":
    sys.exit(main())
