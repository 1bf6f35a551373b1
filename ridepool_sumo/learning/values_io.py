"""Value tables on disk: ``<folder>/values.parquet`` (interval, zone, location_id, value, count) and
``<folder>/manifest.json`` (how the table was made), written atomically."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from ridepool_sumo.errors import DataError, UsageError
from ridepool_sumo.learning.td import TDConfig, ValueTable
from ridepool_sumo.paths import PROJECT_ROOT, SCENARIOS_DIR, atomic_folder

SHIPPED_VALUES = PROJECT_ROOT / "sumo_scenarios" / "manhattan" / "values" / "static-myopic-f7000-14days"
"""Manhattan's table (made by the learn command's defaults); nm-rl's default there."""


def shipped_values(scenario: str) -> Path:
    """The one table under the scenario's ``values/`` (or the nearest ancestor's): nm-rl's default."""
    from ridepool_sumo.scenario.spec import read_spec

    home = read_spec(scenario, SCENARIOS_DIR).values_home
    tables = sorted(p for p in home.iterdir() if (p / VALUES_FILE).is_file()) if home else []
    if len(tables) != 1:
        found = f"{len(tables)} tables in {home}" if home else "no values/ folder"
        raise UsageError(
            f"--values: scenario {scenario} ships {'no value table' if not tables else 'several'} ({found}); "
            f"name one with --values, or learn one: python -m ridepool_sumo.learn --scenario {scenario} "
            f"--out sumo_scenarios/{scenario}/values/NAME"
        )
    return tables[0]


LAMBDA_KEY = "lambda"
"""A table's NM-RL λ (paper Eq. 7, ``estimate-lambda --write``): nm-rl's default λ with this table."""
VALUES_FILE = "values.parquet"
MANIFEST_FILE = "manifest.json"


def save_values(table: ValueTable, folder: Path, manifest: dict, location_ids: np.ndarray) -> Path:
    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    k, z = np.meshgrid(np.arange(table.value.shape[0]), np.arange(table.n_zones), indexing="ij")
    df = pd.DataFrame(
        {
            "interval": k.ravel().astype(np.int16),
            "zone": z.ravel().astype(np.int16),
            "location_id": np.asarray(location_ids)[z.ravel()].astype(np.int64),  # a city's ids may be large
            "value": table.value.ravel(),
            "count": table.count.ravel(),
        }
    )
    with atomic_folder(folder) as tmp:
        df.to_parquet(tmp / VALUES_FILE, index=False)
        full = {**manifest, "td": table.config.as_dict(), "days": list(table.days)}
        (tmp / MANIFEST_FILE).write_text(json.dumps(full, indent=2, sort_keys=True, default=str) + "\n")
    return folder


def write_lambda(folder: Path, lam: float, estimate: dict) -> None:
    """Record λ in the table's manifest (atomically): nm-rl then uses it with this table."""
    path = Path(folder) / MANIFEST_FILE
    manifest = json.loads(path.read_text()) if path.is_file() else {}
    manifest.update({LAMBDA_KEY: lam, "lambda_estimate": estimate})
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(manifest, indent=2, sort_keys=True, default=str) + "\n")
    tmp.replace(path)


def load_values(path: Path, option: str | None = None) -> tuple[ValueTable, dict]:
    """A value table from its folder (or its values.parquet), with its manifest."""
    path = Path(path)
    given = f" (given by {option})" if option else ""
    if not path.exists():
        raise DataError(path, f"no such value-table folder{given}; make one with python -m ridepool_sumo.learn")
    folder = path if path.is_dir() else path.parent
    values_file = folder / VALUES_FILE
    if not values_file.is_file():
        raise DataError(values_file, f"missing: a value-table folder{given} holds {VALUES_FILE} and {MANIFEST_FILE}")
    manifest = json.loads((folder / MANIFEST_FILE).read_text()) if (folder / MANIFEST_FILE).is_file() else {}
    try:
        df = pd.read_parquet(values_file)
    except (OSError, ValueError) as exc:
        raise DataError(values_file, f"not a readable parquet file: {' '.join(str(exc).split())}") from None
    for col in ("interval", "zone", "value", "count"):
        if col not in df.columns:
            raise DataError(values_file, "missing column", column=col)
    n_k, n_z = int(df["interval"].max()) + 1, int(df["zone"].max()) + 1
    if len(df) != n_k * n_z or not np.isfinite(df["value"]).all():
        raise DataError(values_file, f"expected a complete finite {n_k} x {n_z} grid, got {len(df)} rows")
    value = np.zeros((n_k, n_z))
    count = np.zeros((n_k, n_z), dtype=np.int64)
    value[df["interval"], df["zone"]] = df["value"]
    count[df["interval"], df["zone"]] = df["count"]
    td = manifest.get("td", {})
    config = TDConfig(**{k: td[k] for k in ("n", "gamma", "interval_s", "n_intervals") if k in td})
    if config.n_intervals != n_k:
        raise DataError(values_file, f"{n_k} intervals but the manifest says {config.n_intervals}")
    return ValueTable(value, count, config, list(manifest.get("days", []))), manifest
