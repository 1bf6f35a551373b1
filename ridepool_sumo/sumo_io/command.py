"""The SUMO command line, built in one place for runs, calibrations and probes."""

from __future__ import annotations

import subprocess
from collections.abc import Sequence
from pathlib import Path

from ridepool_sumo.sumo_io.binaries import sumo_binary

NO_TELEPORT = ("--time-to-teleport", "-1")
"""No global gridlock teleport: background cars jump by their vType's rule, taxis never."""
NO_JUMPS = (*NO_TELEPORT, "--time-to-teleport.ride", "-1", "--collision.action", "warn")
"""Runs with taxis also keep collisions from jumping: a collision (TraCI's holds and removals can
cause one) is counted, not acted on; SUMO's default teleports the colliding vehicle ahead, which
skips a taxi's stops or, past its route's end, takes it off the network."""
QUIET = ("--no-step-log", "true", "--no-warnings", "true")
TAXI_DEVICE = ("--device.taxi.dispatch-algorithm", "traci", "--device.taxi.idle-algorithm", "stop")
"""Taxis dispatched by TraCI (the controller), idling at a stop between plans."""


def sumo_command(
    net_file: Path | str,
    additional: Sequence[Path | str],
    *,
    begin: float | None = None,
    seed: int | None = None,
    step_length: float | None = None,
    end: float | None = None,
    routes: Path | str | None = None,
    mesosim: bool = False,
    options: Sequence[str] = NO_TELEPORT,
) -> list[str]:
    """``sumo`` on ``net_file`` with its additional files, quiet; ``begin``, ``seed`` and
    ``step_length`` when given (else SUMO's defaults); ``options``: the run's own outputs and rules
    (default: no global teleport)."""
    cmd = [sumo_binary("sumo"), "-n", str(net_file), "-a", ",".join(map(str, additional))]
    if routes is not None:
        cmd += ["-r", str(routes)]
    for option, value in (("--begin", begin), ("--step-length", step_length), ("--seed", seed)):
        if value is not None:
            cmd += [option, str(value)]
    if end is not None:
        cmd += ["--end", str(end)]
    cmd += [*options, *QUIET]
    if mesosim:
        cmd.append("--mesosim")
    return cmd


def grid_net(path: Path, number: int = 6, length_m: float = 150.0, speed_mps: float = 13.89) -> Path:
    """A ``number`` x ``number`` grid of one-lane links made by netgenerate (priority junctions, no
    internal links): the small network of the tests and probes."""
    subprocess.run(
        [
            sumo_binary("netgenerate"),
            "--grid",
            "--grid.number",
            str(number),
            "--grid.length",
            f"{length_m:g}",
            "--default.lanenumber",
            "1",
            "--default.speed",
            f"{speed_mps:g}",
            "--no-internal-links",
            "--default-junction-type",
            "priority",
            "-o",
            str(path),
        ],
        check=True,
        capture_output=True,
    )
    return path
