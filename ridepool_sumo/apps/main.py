"""``ridepool <command> ...``: every command of the project behind one console script.

``python -m ridepool_sumo.<command>`` runs the same ``main`` (each is a launcher of three lines)."""

from __future__ import annotations

import importlib
import sys

COMMANDS = {
    "run": ("ridepool_sumo.apps.run", "simulate one day or window"),
    "study": ("ridepool_sumo.apps.study.__main__", "run a study's grid and write its report"),
    "scenario": ("ridepool_sumo.apps.scenario", "build or calibrate a SUMO scenario"),
    "demand": ("ridepool_sumo.apps.demand", "write a day's requests"),
    "learn": ("ridepool_sumo.apps.learn", "learn a value table V(t, z) by n-step TD"),
    "learn-times": ("ridepool_sumo.apps.learn_times", "learn a scenario's travel-time profile from SUMO runs"),
    "estimate-lambda": ("ridepool_sumo.apps.estimate_lambda", "estimate NM-RL's lambda (paper Eq. 7)"),
    "plot": ("ridepool_sumo.apps.plot", "figures of runs and value tables"),
    "compare": ("ridepool_sumo.apps.compare", "KPIs of run folders side by side"),
    "check": ("ridepool_sumo.apps.check", "check a run folder's event books"),
    "replay": ("ridepool_sumo.apps.replay", "open a run in sumo-gui"),
}


def usage() -> str:
    width = max(map(len, COMMANDS))
    lines = [f"  {name:<{width}}  {what}" for name, (_, what) in COMMANDS.items()]
    return "usage: ridepool <command> [options]   (ridepool <command> --help)\n\ncommands:\n" + "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else list(argv)
    if not args or args[0] in ("-h", "--help"):
        print(usage())
        return 0 if args else 2
    name, rest = args[0], args[1:]
    if name not in COMMANDS:
        print(f"ridepool: error: unknown command {name!r}\n\n{usage()}", file=sys.stderr)
        return 2
    return importlib.import_module(COMMANDS[name][0]).main(rest)


def launch(command: str, module_name: str) -> None:
    """What ``python -m ridepool_sumo.<command>`` runs."""
    if module_name == "__main__":
        sys.exit(main([command, *sys.argv[1:]]))
