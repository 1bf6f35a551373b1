"""Errors in what the user gave (options, files): they end a command with one line and exit 2.

Every such error is an :class:`InputError`; anything else escaping a command is a bug and shows
its traceback. Messages name the option, or the file, row and column.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd


class InputError(ValueError):
    """Bad input from the user (an option, a file): shown as one line, no traceback."""


class UsageError(InputError):
    """A command-line option (or a config field) that cannot be used; the message names it."""


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during a simulation, with the simulated time it reached."""

    def __init__(self, t_s: float):
        super().__init__(t_s)
        self.t_s = t_s


class DataError(InputError):
    """Bad input data; the message says where (file, row, column) and what is wrong."""

    def __init__(self, path: Path | str, message: str, row: int | None = None, column: str | None = None):
        where = str(path)
        if row is not None:
            where += f", row {row}"
        if column is not None:
            where += f", column {column!r}"
        super().__init__(f"{where}: {message}")
        self.path, self.row, self.column, self.message = str(path), row, column, message

    def __reduce__(self):  # picklable (a study's worker process sends it back)
        return type(self), (self.path, self.message, self.row, self.column)


def read_csv_table(path: Path, option: str | None = None, **read_csv_args) -> pd.DataFrame:
    """``pandas.read_csv`` whose failures (no file, empty file, a malformed line) are a
    :class:`DataError` naming the file (and the option that named it)."""
    given = f" (given by {option})" if option else ""
    try:
        return pd.read_csv(path, **read_csv_args)
    except FileNotFoundError:
        raise DataError(path, f"file not found{given}") from None
    except pd.errors.EmptyDataError:
        raise DataError(path, f"empty file{given}: expected a header row and data") from None
    except (pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise DataError(path, f"not a readable CSV{given}: {' '.join(str(exc).split())}") from None


def read_table(path: Path, option: str | None = None) -> tuple[pd.DataFrame, int]:
    """A CSV or parquet table and the row number its first data row is reported as (a CSV's header
    is row 1); a file that cannot be read is a :class:`DataError` naming it."""
    if Path(path).suffix != ".parquet":
        return read_csv_table(path, option), 2
    try:
        return pd.read_parquet(path), 1
    except FileNotFoundError:
        raise DataError(path, f"file not found{f' (given by {option})' if option else ''}") from None
    except (OSError, ValueError) as exc:
        raise DataError(path, f"not a readable parquet file: {' '.join(str(exc).split())}") from None


def check_cells(path: Path, table: pd.DataFrame, checks, first_row: int = 1, rows: Sequence[int] | None = None) -> None:
    """Refuse the first bad cell: ``checks`` are (column, bad mask over the rows, what a cell must
    be); the row is reported as ``rows[i]`` if given, else ``i + first_row``."""
    for column, bad, what in checks:
        flagged = np.flatnonzero(np.asarray(bad, dtype=bool))
        if len(flagged):
            i = int(flagged[0])
            row = int(rows[i]) if rows is not None else i + first_row
            value = table[column].iloc[i]
            shown = value.item() if hasattr(value, "item") else value  # 7, not np.int64(7)
            raise DataError(path, f"{shown!r} is not {what}", row=row, column=column)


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
    raw = read_csv_table(path, header=0 if header else None, dtype=str, keep_default_na=False)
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
