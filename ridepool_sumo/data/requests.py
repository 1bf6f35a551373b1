"""The one ``Requests`` table every demand source produces and every simulator consumes.

Columns (one row per ride request, one passenger each):

=================  =======  =========================================================
request_id         int64    unique within the table
t_submit_s         float64  seconds after the day's local midnight
origin_node        int32    network node index (0-based position in ``points.csv``)
dest_node          int32    network node index
origin_zone        int16    Manhattan zone index 0..68 (ascending LocationID)
dest_zone          int16    Manhattan zone index
date               str      local calendar date, ``YYYY-MM-DD``
=================  =======  =========================================================

Rows are sorted by (t_submit_s, request_id): the controller processes requests in that order.
The table's provenance (real TLC records or the calibrated synthetic generator) travels with it in
``DataFrame.attrs`` and in the parquet file's metadata.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from ridepool_sumo.errors import DataError, read_csv_table
from ridepool_sumo.paths import usual_mode

COLUMNS: dict[str, str] = {
    "request_id": "int64",
    "t_submit_s": "float64",
    "origin_node": "int32",
    "dest_node": "int32",
    "origin_zone": "int16",
    "dest_zone": "int16",
    "date": "str",
}
_META_KEY = b"ridepool_sumo.demand"
DAY_S = 86_400.0  # a Requests table is one day


def make_requests(columns: dict[str, np.ndarray], provenance: dict) -> pd.DataFrame:
    """Build a sorted Requests table with the canonical dtypes and attached provenance."""
    df = pd.DataFrame({c: columns[c] for c in COLUMNS})
    df = df.astype({c: t for c, t in COLUMNS.items() if t != "str"})
    df["date"] = df["date"].astype(str)
    df = df.sort_values(["t_submit_s", "request_id"], kind="stable").reset_index(drop=True)
    df.attrs["provenance"] = provenance
    return df


def column_domains(n_nodes: int, n_zones: int) -> dict[str, tuple[bool, float, float, str]]:
    """Each numeric column's domain, declared once: (whole numbers only, low, high exclusive, meaning)."""
    return {
        "request_id": (True, -(2.0**53), 2.0**53, "a request id"),
        "t_submit_s": (False, 0.0, DAY_S, "the submission time in seconds after midnight"),
        "origin_node": (True, 0.0, float(n_nodes), "a node index"),
        "dest_node": (True, 0.0, float(n_nodes), "a node index"),
        "origin_zone": (True, 0.0, float(n_zones), "a zone index"),
        "dest_zone": (True, 0.0, float(n_zones), "a zone index"),
    }


def validate_requests(
    df: pd.DataFrame, n_nodes: int, n_zones: int, source: str | Path = "requests", first_row: int = 1
) -> pd.DataFrame:
    """Check schema and ranges; raise :class:`DataError` naming the first bad row and column.

    ``first_row`` is the number reported for the table's first row (2 for a CSV with its header).
    """
    missing = [c for c in COLUMNS if c not in df.columns]
    if missing:
        raise DataError(source, f"missing column(s) {missing}; a Requests table has {list(COLUMNS)}")
    for col, (whole, low, high, meaning) in column_domains(n_nodes, n_zones).items():
        values = pd.to_numeric(df[col], errors="coerce").to_numpy(dtype=float)
        good = np.isfinite(values) & (values >= low) & (values < high)
        if whole:
            good &= np.mod(np.where(good, values, 0.0), 1.0) == 0.0
        if not good.all():
            i = int(np.flatnonzero(~good)[0])
            bad = df[col].iloc[i]
            kind = "a whole number" if whole else "a finite number"
            raise DataError(
                source,
                f"{meaning} must be {kind} in [{low:g}, {high:g}), got {bad.item() if hasattr(bad, 'item') else bad!r}",
                row=i + first_row,
                column=col,
            )
    dup = df["request_id"].duplicated()
    if dup.any():
        i = int(np.flatnonzero(dup.to_numpy())[0])
        raise DataError(
            source, f"duplicate request_id {df['request_id'].iloc[i]}", row=i + first_row, column="request_id"
        )
    return make_requests({c: df[c].to_numpy() for c in COLUMNS}, dict(df.attrs.get("provenance", {})))


def save_requests(df: pd.DataFrame, path: Path) -> None:
    """Write atomically as parquet, provenance in the file metadata."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    table = pa.Table.from_pandas(df, preserve_index=False)
    meta = dict(table.schema.metadata or {})
    meta[_META_KEY] = json.dumps(df.attrs.get("provenance", {}), sort_keys=True).encode()
    table = table.replace_schema_metadata(meta)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", dir=path.parent)
    os.close(fd)
    usual_mode(Path(tmp))
    try:
        pq.write_table(table, tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def read_requests(path: Path) -> pd.DataFrame:
    """A Requests parquet written by :func:`save_requests`, as it was saved (no checks: our own file)."""
    table = pq.read_table(path)
    raw = (table.schema.metadata or {}).get(_META_KEY)
    return make_requests({c: table.column(c).to_numpy() for c in COLUMNS}, json.loads(raw) if raw else {})


def load_requests(path: Path, n_nodes: int, n_zones: int) -> pd.DataFrame:
    """Read a Requests parquet (or CSV) file and validate it; requests from a node to itself are
    dropped (counted in ``attrs["provenance"]["dropped"]``)."""
    path = Path(path)
    if not path.is_file():
        raise DataError(path, "demand file not found (given by --demand)")
    is_csv = path.suffix.lower() == ".csv"
    if is_csv:
        df, provenance = read_csv_table(path, "--demand"), {"source": "csv", "file": str(path)}
    else:
        try:
            table = pq.read_table(path)
        except (OSError, pa.ArrowException) as exc:
            raise DataError(
                path, f"not a readable parquet file (given by --demand): {' '.join(str(exc).split())}"
            ) from None
        raw = (table.schema.metadata or {}).get(_META_KEY)
        provenance = json.loads(raw) if raw else {"source": "parquet", "file": str(path)}
        df = table.to_pandas()
    if df.empty:
        raise DataError(path, "no requests in the demand file")
    df.attrs["provenance"] = provenance
    requests = validate_requests(df, n_nodes, n_zones, source=path, first_row=2 if is_csv else 1)
    return drop_self_loops(requests)


def drop_self_loops(requests: pd.DataFrame) -> pd.DataFrame:
    """Requests whose origin is their destination ask for no ride: drop and count them."""
    loop = (requests["origin_node"] == requests["dest_node"]).to_numpy()
    if not loop.any():
        return requests
    provenance = dict(requests.attrs.get("provenance", {}))
    provenance["dropped"] = {**provenance.get("dropped", {}), "origin_equals_destination": int(loop.sum())}
    kept = requests.loc[~loop].reset_index(drop=True)
    kept.attrs["provenance"] = provenance
    return kept
