"""A study's committed table: scalar columns in ``comparison.csv`` (one row a run), the
structured ones (lists and tables per hour) in ``runs.json`` beside it (run -> column -> value),
so that the CSV opens in any tool and no cell holds JSON."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from ridepool_sumo.errors import UsageError

TABLE_FILE = "comparison.csv"
DETAILS_FILE = "runs.json"
STRUCTURED = (
    "rejections_by_hour",
    "background_by_hour",
    "background_paired",
    "background_volumes",
    "background_factors",
    "realised_vs_data",
    "kpis_by_hour",
)
"""Columns whose value is a list or a mapping."""
KEY_COLUMNS = {"run", "status", "backend", "code_digest"}


def write_table(folder: Path, table: pd.DataFrame) -> Path:
    """``comparison.csv`` and ``runs.json`` of ``table`` (each written whole, then renamed)."""
    folder = Path(folder)
    structured = [c for c in STRUCTURED if c in table.columns]
    details = {
        run: {c: value for c in structured if (value := row[c]) is not None and not _missing(value)}
        for run, row in zip(table["run"], table[structured].to_dict("records"))
    }
    _write(folder / TABLE_FILE, table.drop(columns=structured).to_csv(index=False))
    _write(folder / DETAILS_FILE, json.dumps({r: d for r, d in details.items() if d}, indent=1, sort_keys=True) + "\n")
    return folder / TABLE_FILE


def read_table(folder: Path) -> pd.DataFrame | None:
    """The committed table with its structured columns as values (None without a table); a table
    of the earlier format (JSON in cells) is read as well. A file that is not one is one line."""
    path = Path(folder) / TABLE_FILE
    if not path.is_file():
        return None
    try:
        table = pd.read_csv(path, dtype={"run": str, "code_digest": str, "requests_digest": str})
    except (ValueError, pd.errors.ParserError) as exc:
        raise UsageError(
            f"{path}: not a readable table ({exc}); delete it and `study report` rebuilds it from runs/"
        ) from None
    missing = KEY_COLUMNS - set(table.columns)
    if missing:
        raise UsageError(
            f"{path}: not a study table (no column {', '.join(sorted(missing))}); "
            "delete it and `study report` rebuilds it from runs/"
        )
    table = table.astype(object).where(table.notna(), None)
    for column in STRUCTURED:  # the earlier format
        if column in table.columns:
            table[column] = [json.loads(v) if isinstance(v, str) else v for v in table[column]]
    details_file = Path(folder) / DETAILS_FILE
    details = json.loads(details_file.read_text(encoding="utf-8")) if details_file.is_file() else {}
    for column in STRUCTURED:
        if any(column in d for d in details.values()):
            table[column] = [details.get(run, {}).get(column) for run in table["run"]]
    return table


def _missing(value) -> bool:
    return isinstance(value, float) and value != value


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)
