"""Input validation errors that name the file, the row and the field."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd


class DataError(ValueError):
    """Bad input data; the message says where (file, row, column) and what is wrong."""

    def __init__(self, path: Path | str, message: str, row: int | None = None, column: str | None = None):
        where = str(path)
        if row is not None:
            where += f", row {row}"
        if column is not None:
            where += f", column {column!r}"
        super().__init__(f"{where}: {message}")
        self.path, self.row, self.column = str(path), row, column


def read_numeric_csv(
    path: Path,
    columns: list[str],
    integer: set[str] = frozenset(),
    nonnegative: set[str] = frozenset(),
    header: bool = False,
) -> pd.DataFrame:
    """Read a CSV whose columns must all be finite numbers; raise :class:`DataError` on the first bad cell.

    Rows are reported 1-based as a text editor shows them (the header, if any, is row 1).
    """
    raw = pd.read_csv(path, header=0 if header else None, dtype=str, keep_default_na=False)
    if raw.shape[1] != len(columns):
        raise DataError(path, f"expected {len(columns)} columns ({', '.join(columns[:4])}...), found {raw.shape[1]}")
    raw.columns = columns
    first_row = 2 if header else 1
    out = {}
    for col in columns:
        values = pd.to_numeric(raw[col].str.strip(), errors="coerce").to_numpy(dtype=float)
        bad = ~np.isfinite(values)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise DataError(path, f"not a finite number: {raw[col].iloc[i]!r}", row=i + first_row, column=col)
        if col in integer:
            frac = values != np.round(values)
            if frac.any():
                i = int(np.flatnonzero(frac)[0])
                raise DataError(path, f"not an integer: {raw[col].iloc[i]!r}", row=i + first_row, column=col)
        if col in nonnegative and (values < 0).any():
            i = int(np.flatnonzero(values < 0)[0])
            raise DataError(path, f"negative value {values[i]:g}", row=i + first_row, column=col)
        out[col] = values.astype(np.int64) if col in integer else values
    return pd.DataFrame(out)


def check_unique(path: Path, values: np.ndarray, column: str, first_row: int = 1) -> None:
    """Raise on the first repeated value of ``values``."""
    seen = pd.Series(values).duplicated()
    if seen.any():
        i = int(np.flatnonzero(seen.to_numpy())[0])
        raise DataError(path, f"duplicate id {values[i]}", row=i + first_row, column=column)
