"""Where SUMO's programs are: found the way sumolib finds them, not through ``PATH``.

A venv's python called without the venv on ``PATH`` (a Jupyter kernel, a cron job) has no
``netconvert`` on ``PATH``; ``sumolib.checkBinary`` also looks at ``$<NAME>_BINARY``,
``$SUMO_HOME/bin`` and the ``eclipse-sumo`` wheel.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import sumolib


class SumoNotFound(RuntimeError):
    """A SUMO program is not installed where sumolib looks for it."""


def sumo_binary(name: str) -> str:
    """Absolute path of SUMO program ``name`` (``sumo``, ``netconvert``, ``netgenerate`` ...)."""
    found = sumolib.checkBinary(name)
    if os.path.isabs(found) and os.access(found, os.X_OK):
        return found
    on_path = shutil.which(found)
    if on_path:
        return on_path
    raise SumoNotFound(
        f"SUMO program {name!r} not found (looked at ${name.upper()}_BINARY, $SUMO_HOME/bin, the eclipse-sumo "
        f"package and PATH); install it with: pip install 'eclipse-sumo>=1.28,<1.29'"
    )


def sumo_file(relative: str) -> Path:
    """A file of the installed SUMO (e.g. ``tools/game/DRT/osm.net.xml``): under ``$SUMO_HOME``, else
    in the ``eclipse-sumo`` package (importing libsumo may point ``$SUMO_HOME`` at a data-only copy
    without the tools)."""
    homes = [Path(os.environ["SUMO_HOME"])] if os.environ.get("SUMO_HOME") else []
    try:
        import sumo

        homes.append(Path(sumo.SUMO_HOME))
    except ImportError:
        pass
    found = [home / relative for home in homes if (home / relative).is_file()]
    return found[0] if found else (homes[-1] if homes else Path("$SUMO_HOME")) / relative
