"""Run folders: events, summary and manifest, written under a temporary name and renamed whole.

A reader never sees a half-written run: everything goes to ``<out>.tmp-*`` first and the folder is
renamed into place at the end (an existing run is replaced only with ``overwrite=True``).
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import platform
import shutil
import subprocess
from pathlib import Path

import pandas as pd

from ridepool_sumo.code_digest import engine_digest
from ridepool_sumo.errors import DataError
from ridepool_sumo.paths import PROJECT_ROOT, SCENARIOS_DIR, atomic_folder, sha256_of, shown_path
from ridepool_sumo.scenario.spec import scenario_files

VERSIONED_PACKAGES = (
    "ridepool-sumo",
    "numpy",
    "pandas",
    "pyarrow",
    "scipy",
    "numba",
    "networkx",
    "shapely",
    "pyproj",
    "eclipse-sumo",
    "libsumo",
)


def package_versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in VERSIONED_PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def git_commit() -> str | None:
    try:
        res = subprocess.run(["git", "rev-parse", "HEAD"], cwd=PROJECT_ROOT, capture_output=True, text=True, timeout=5)
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=PROJECT_ROOT,
            capture_output=True,
            text=True,
            timeout=5,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    if res.returncode != 0:
        return None
    return res.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def code_digest(scenario: str, backend: str) -> str:
    """Digest of the code a run of ``backend`` executes (:mod:`ridepool_sumo.code_digest`) and, for
    SUMO, of its scenario's files (those of the scenarios it extends included): the study reuses a
    run only while this is unchanged; unlike the git commit, it ignores edits elsewhere in the
    checkout, docstrings, comments and formatting."""
    files = {}
    if backend == "sumo":
        for p in scenario_files(scenario, SCENARIOS_DIR):
            files[str(p.relative_to(PROJECT_ROOT) if p.is_relative_to(PROJECT_ROOT) else p)] = p
    return engine_digest(backend, PROJECT_ROOT, files)


def data_checksums(paths: list[Path], root: Path) -> dict[str, str]:
    out = {}
    for p in sorted(set(Path(x) for x in paths)):
        try:
            key = str(p.resolve().relative_to(root.resolve()))
        except ValueError:
            key = shown_path(p)  # a city's files: relative to the checkout where they are in it
        out[key] = sha256_of(p)
    return out


def table_digest(df: pd.DataFrame) -> str:
    """Content hash of a table (values and column names), for reproducibility checks."""
    h = hashlib.sha256(",".join(df.columns).encode())
    h.update(pd.util.hash_pandas_object(df, index=False).to_numpy().tobytes())
    return h.hexdigest()


def write_run(
    out_dir: Path,
    tables: dict[str, pd.DataFrame],
    summary: dict,
    manifest: dict,
    overwrite: bool = False,
    extra: dict[str, Path] | None = None,
) -> Path:
    """Write a run folder atomically; ``extra`` maps sub-folder names to folders moved into it."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not overwrite:
        raise FileExistsError(f"run folder {out_dir} exists; choose another --out or pass --overwrite")
    with atomic_folder(out_dir) as tmp:
        (tmp / "events").mkdir()
        digests = {}
        for name, df in tables.items():
            df.to_parquet(tmp / "events" / f"{name}.parquet", index=False, compression="zstd")
            digests[name] = table_digest(df)
        manifest = {**manifest, "event_digests": digests}
        for name, folder in (extra or {}).items():
            shutil.move(str(folder), tmp / name)
        _write_json(tmp / "summary.json", summary)
        _write_json(tmp / "manifest.json", manifest)
    return out_dir


def _write_json(path: Path, obj: dict) -> None:
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(obj, fh, indent=2, sort_keys=True, default=str)
        fh.write("\n")


def read_tables(run_dir: Path, names: tuple[str, ...]) -> dict[str, pd.DataFrame]:
    """Some event tables of a run folder."""
    return {n: pd.read_parquet(Path(run_dir) / "events" / f"{n}.parquet") for n in names}


def read_run(run_dir: Path) -> tuple[dict[str, pd.DataFrame], dict, dict]:
    """(event tables, summary, manifest) of a run folder."""
    run_dir = Path(run_dir)
    if not (run_dir / "manifest.json").is_file():
        raise DataError(run_dir, "not a run folder (no manifest.json)")
    tables = {p.stem: pd.read_parquet(p) for p in sorted((run_dir / "events").glob("*.parquet"))}
    with open(run_dir / "summary.json", encoding="utf-8") as fh:
        summary = json.load(fh)
    with open(run_dir / "manifest.json", encoding="utf-8") as fh:
        manifest = json.load(fh)
    return tables, summary, manifest
