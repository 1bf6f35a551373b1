"""Where SUMO's programs are: found the way sumolib finds them, not through ``PATH``.

A venv's python called without the venv on ``PATH`` (a Jupyter kernel, a cron job) has no
``netconvert`` on ``PATH``; ``sumolib.checkBinary`` also looks at ``$<NAME>_BINARY``,
``$SUMO_HOME/bin`` and the ``eclipse-sumo`` wheel.
"""

from __future__ import annotations

import os
import shutil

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
