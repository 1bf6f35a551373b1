"""Does this SUMO's mesoscopic model carry the taxi commands the SUMO backend sends?

The backend (``ridepool_sumo/sim/sumo/``) re-dispatches taxis wherever they are, at a
stop they stand at too (pooling changes a plan while its taxi boards or alights), and sends an
idle taxi off its idling stop with ``insertStop`` + ``resume``. Each case below does one of these
to one taxi on a 6x6 grid, micro and meso, each in a child process of its own so that a crash of
libsumo is an outcome, not the end of the probe:

- ``re-dispatch driving``: a second passenger added to the plan while the taxi drives to the first;
- ``re-dispatch at pickup``: the same while it stands at the first passenger's pickup (SUMO rebuilds
  the stop list and aborts the stop it stands at);
- ``append at pickup``: the second passenger appended behind the plan there (SUMO extends the route
  and keeps the stop);
- ``relocate idle``: an idle taxi sent to another link (``insertStop`` behind its idling stop, then
  ``resume``).

A case is ``ok`` when every passenger arrives (relocate: when the taxi reaches the link). SUMO 1.28:
all ok in micro; in meso ``re-dispatch at pickup`` crashes libsumo (SIGSEGV in
``MEVehicle::resumeFromStopping``, called from ``MSDevice_Taxi::dispatchShared`` through
``MSBaseVehicle::abortNextStop``) and ``relocate idle`` never leaves (libsumo: "resume not yet
implemented for meso"), which is why runs keep the micro model (README, SUMO backend).

    python tools/sumo_meso_probe.py [--models micro meso] [--json]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

CASES = ("re-dispatch driving", "re-dispatch at pickup", "append at pickup", "relocate idle")
MODELS = ("micro", "meso")
VTYPES = Path(__file__).resolve().parents[1] / "sumo_scenarios" / "manhattan" / "vtypes.add.xml"
PICKUP_EDGE, DROP_EDGE, SECOND_PICKUP_EDGE, SECOND_DROP_EDGE, RELOCATE_EDGE = "B0C0", "D0E0", "C0D0", "E0E1", "B1C1"
HORIZON_S = 1200


def make_grid(folder: Path) -> Path:
    """A 6x6 grid of one-lane 150 m links (the tests' grid)."""
    from ridepool_sumo.sumo_io.command import grid_net

    return grid_net(folder / "grid.net.xml")


def run_case(model: str, case: str, net: Path) -> str:
    """One case in this process: ``ok`` or what went wrong (a crash ends the process instead).
    Only libsumo is imported here (it ignores the program name), so the child runs on any path."""
    import libsumo as traci

    cmd = [
        "sumo",
        "-n",
        str(net),
        "-a",
        str(VTYPES),
        "--device.taxi.dispatch-algorithm",
        "traci",
        "--device.taxi.idle-algorithm",
        "stop",
        "--no-step-log",
        "true",
        "--no-warnings",
        "true",
        "--end",
        str(HORIZON_S),
    ]
    traci.start(cmd + (["--mesosim"] if model == "meso" else []))
    try:
        traci.route.add("entry", ["A0B0"])
        traci.vehicle.add("taxi", "entry", typeID="taxi", depart="0", departPos="0", line="taxi")
        if case == "relocate idle":
            return _relocate_idle(traci)
        return _pooled_trip(traci, case)
    finally:
        traci.close()


def _add_person(traci, pid: str, origin: str, dest: str) -> str:
    traci.person.add(pid, origin, 50.0)
    traci.person.appendDrivingStage(pid, dest, lines="taxi")
    traci.simulationStep()
    return next(r.id for r in traci.person.getTaxiReservations(0) if r.persons == (pid,))


def _at_reached_stop(traci) -> bool:
    """The taxi has reached the first stop of its list (meso reports no stop state)."""
    stops = traci.vehicle.getStops("taxi", 1)
    return bool(stops) and stops[0].arrival >= 0 and traci.vehicle.getRoadID("taxi") == PICKUP_EDGE


def _pooled_trip(traci, case: str) -> str:
    first = _add_person(traci, "p1", PICKUP_EDGE, DROP_EDGE)
    traci.vehicle.dispatchTaxi("taxi", [first, first])
    second = None
    while traci.simulation.getTime() < HORIZON_S and (second is None or traci.simulation.getMinExpectedNumber() > 0):
        traci.simulationStep()
        ready = traci.vehicle.getRoadID("taxi") == "A0B0" if case == "re-dispatch driving" else _at_reached_stop(traci)
        if second is None and ready:
            second = _add_person(traci, "p2", SECOND_PICKUP_EDGE, SECOND_DROP_EDGE)
            plan = [second, second] if case == "append at pickup" else [first, second, first, second]
            traci.vehicle.dispatchTaxi("taxi", plan)
    if second is None:
        return "failed: the taxi never got where the case re-dispatches it"
    left = traci.person.getIDList()
    return "ok" if not left else f"failed: {', '.join(left)} not delivered by t={HORIZON_S} s"


def _relocate_idle(traci) -> str:
    for _ in range(30):  # the idle taxi parks at its idling stop at the end of its entry link
        traci.simulationStep()
    traci.vehicle.insertStop("taxi", 1, RELOCATE_EDGE, 50.0, 0, 0.0, flags=1)
    traci.vehicle.resume("taxi")
    while traci.simulation.getTime() < HORIZON_S:
        traci.simulationStep()
        if traci.vehicle.getRoadID("taxi") == RELOCATE_EDGE:
            return "ok"
    return f"failed: the taxi did not leave its idling stop (still on {traci.vehicle.getRoadID('taxi')} at t={HORIZON_S} s)"


def probe(models: tuple[str, ...] = MODELS, cases: tuple[str, ...] = CASES) -> dict[str, dict[str, str]]:
    """Every case under every model, each in a fresh process: {model: {case: outcome}}."""
    outcomes: dict[str, dict[str, str]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        net = make_grid(Path(tmp))
        for model in models:
            outcomes[model] = {}
            for case in cases:
                child = subprocess.run(
                    [sys.executable, __file__, "--child", model, case, str(net)], capture_output=True, text=True
                )
                if child.returncode < 0:
                    outcomes[model][case] = f"crashed (signal {-child.returncode})"
                elif child.returncode != 0:
                    outcomes[model][case] = (
                        "error: " + (child.stderr.strip().splitlines() or ["exit %d" % child.returncode])[-1]
                    )
                else:
                    outcomes[model][case] = child.stdout.strip().splitlines()[-1]
    return outcomes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", nargs="+", choices=MODELS, default=list(MODELS))
    parser.add_argument("--json", action="store_true", help="print the outcomes as JSON")
    parser.add_argument("--child", nargs=3, metavar=("MODEL", "CASE", "NET"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        model, case, net = args.child
        print(run_case(model, case, Path(net)))
        return
    import libsumo

    outcomes = probe(tuple(args.models))
    if args.json:
        print(json.dumps(outcomes, indent=2))
        return
    print(libsumo.getVersion()[1])
    for model, by_case in outcomes.items():
        for case, outcome in by_case.items():
            print(f"{model:6} {case:24} {outcome}")


if __name__ == "__main__":
    main()
