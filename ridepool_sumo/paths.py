"""Where input data and generated artifacts live.

One resolver for the data directory (``--data-dir`` > ``$RIDEPOOL_DATA`` > ``../shared/data`` beside
the checkout) and one for the cache of generated artifacts (``$RIDEPOOL_CACHE`` > ``~/.cache``).
Every input file is declared once in :data:`DATA_FILES` with what it is for and where its public
original lives, so that a missing file produces an error a user can act on.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from ridepool_sumo.errors import InputError

DATA_ENV = "RIDEPOOL_DATA"
CACHE_ENV = "RIDEPOOL_CACHE"
PROJECT_ROOT = Path(__file__).resolve().parent.parent
SCENARIOS_DIR = PROJECT_ROOT / "sumo_scenarios"
"""The shipped scenarios."""
SCENARIOS_ENV = "RIDEPOOL_SCENARIOS"
"""A folder of the user's own scenarios, searched before the shipped ones (``scenario new`` writes there)."""


def own_scenarios_dir() -> Path:
    """Where ``scenario new`` writes: ``$RIDEPOOL_SCENARIOS``, else beside the shipped scenarios."""
    env = os.environ.get(SCENARIOS_ENV)
    return Path(env).expanduser().resolve() if env else SCENARIOS_DIR


def scenario_folder(name: str, scenarios_dir: Path = SCENARIOS_DIR) -> Path:
    """The folder of scenario ``name``: in ``$RIDEPOOL_SCENARIOS`` if it is there, else in ``scenarios_dir``."""
    own = own_scenarios_dir() / name
    return own if (own / "scenario.toml").is_file() else Path(scenarios_dir) / name


_NETWORK_ORIGIN = (
    "the Alonso-Mora et al. (2017) Manhattan network, GitHub wallarelvo/nyc-taxi-analysis, data/nyc-graph/*.csv"
)
_ZONES_ORIGIN = "NYC TLC taxi zones (taxi_zones.zip), https://www.nyc.gov/site/tlc/about/tlc-trip-record-data.page"
_TRIPS_ORIGIN = "NYC TLC trip record data, https://www.nyc.gov/site/tlc/about/tlc-trip-record-data.page"


@dataclass(frozen=True)
class DataFile:
    relpath: str
    purpose: str
    origin: str


DATA_FILES: dict[str, DataFile] = {
    f.relpath: f
    for f in [
        DataFile("manhattan/points.csv", "road network node coordinates", _NETWORK_ORIGIN),
        DataFile("manhattan/edges.csv", "road network directed links", _NETWORK_ORIGIN),
        DataFile("manhattan/week.csv", "hourly weekday link travel times", _NETWORK_ORIGIN),
        DataFile("manhattan/sat.csv", "hourly Saturday link travel times", _NETWORK_ORIGIN),
        DataFile("manhattan/sun.csv", "hourly Sunday link travel times", _NETWORK_ORIGIN),
        DataFile(
            "manhattan/node_zone.csv",
            "independently computed node->zone map (used to cross-check)",
            _NETWORK_ORIGIN + " + TLC taxi zones",
        ),
        DataFile(
            "taxi_zones/manhattan_zones_wgs84.geojson",
            "Manhattan taxi-zone polygons (WGS84)",
            _ZONES_ORIGIN + " (reprojected to EPSG:4326)",
        ),
        DataFile("taxi_zones/taxi_zone_lookup.csv", "taxi-zone id -> borough/name lookup", _ZONES_ORIGIN),
        DataFile(
            "trips/tlc_yellow_2024H1_sample10k.parquet",
            "10k-trip sample of 2024 yellow-taxi records (shares, OD prior)",
            _TRIPS_ORIGIN + " (yellow, Jan-Jun 2024)",
        ),
        DataFile(
            "trips/yellow_2024-01_04_daily_pickups_citywide.csv",
            "real daily citywide yellow pickup counts",
            _TRIPS_ORIGIN + " (daily counts of the yellow month files)",
        ),
        DataFile(
            "trips/yellow_2024-01_04_hourly_pickups_citywide.csv",
            "real hourly citywide yellow pickup counts",
            _TRIPS_ORIGIN + " (hourly counts of the yellow month files)",
        ),
        DataFile(
            "trips/yellow_2024-02_03_top20zones_hourly_pickups.csv",
            "real hourly pickups of the 20 busiest zones, Feb-Mar 2024",
            _TRIPS_ORIGIN + " (zone-hour counts of the yellow month files)",
        ),
        DataFile(
            "trips/derived/feb2024_daily_citywide_and_est_manhattan_internal.csv",
            "per-day paper learning/test set labels for February 2024",
            "derived in shared/data from the daily citywide counts",
        ),
    ]
}


class DataFileMissing(FileNotFoundError, InputError):
    """An input file is not where the data directory says it should be."""


def default_data_dir() -> Path:
    return PROJECT_ROOT.parent / "shared" / "data"


def resolve_data_dir(cli_value: str | os.PathLike[str] | None = None) -> Path:
    """The data directory: the CLI value, else ``$RIDEPOOL_DATA``, else ``../shared/data``."""
    if cli_value:
        return Path(cli_value).expanduser().resolve()
    env = os.environ.get(DATA_ENV)
    if env:
        return Path(env).expanduser().resolve()
    return default_data_dir()


def data_file(data_dir: Path, relpath: str) -> Path:
    """Path of a declared input file, or :class:`DataFileMissing` saying what it is and where to get it."""
    path = Path(data_dir) / relpath
    if path.is_file():
        return path
    info = DATA_FILES.get(relpath)
    what = f" ({info.purpose})" if info else ""
    where = f"; public original: {info.origin}" if info else ""
    raise DataFileMissing(
        f"missing input file {path}{what}{where}; set the data directory with --data-dir or ${DATA_ENV} (now: {data_dir})"
    )


def cache_dir() -> Path:
    """Directory for generated artifacts (travel-time tables, SUMO nets); created on demand."""
    env = os.environ.get(CACHE_ENV)
    root = Path(env).expanduser() if env else Path.home() / ".cache" / "ridepool-sumo"
    root.mkdir(parents=True, exist_ok=True)
    return root


def usual_mode(path: Path) -> Path:
    """Give a ``tempfile.mkdtemp`` / ``mkstemp`` result (private: 0700 / 0600) the permissions
    an ordinary new file or folder gets under the user's umask, before it is renamed into place."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, (0o777 if Path(path).is_dir() else 0o666) & ~umask)
    return Path(path)


@contextlib.contextmanager
def atomic_folder(target: Path, overwrite: bool = True) -> Iterator[Path]:
    """Yield a temporary folder beside ``target``; when the block ends without error it replaces
    ``target`` whole (a reader never sees a half-written folder), else it is removed."""
    target = Path(target)
    restore_interrupted(target)
    if target.exists() and not overwrite:
        raise FileExistsError(f"{target} exists")
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = usual_mode(Path(tempfile.mkdtemp(prefix=target.name + ".tmp-", dir=target.parent)))
    try:
        yield tmp
        if target.exists():
            trash = Path(tempfile.mkdtemp(prefix=target.name + ".old-", dir=target.parent))
            os.replace(target, trash / "old")
            os.replace(tmp, target)
            shutil.rmtree(trash)
        else:
            os.replace(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def restore_interrupted(target: Path) -> None:
    """Put back the old ``target`` of a replacement that was killed between its two renames (the
    old folder moved aside, the new one not yet in place), so that no reader sees it missing for
    longer than the next look. Called by :func:`atomic_folder`."""
    target = Path(target)
    if target.exists():
        return
    for old in sorted(target.parent.glob(target.name + ".old-*/old")):
        os.replace(old, target)
        shutil.rmtree(old.parent, ignore_errors=True)
        return


def is_staging(path: Path) -> bool:
    """A folder :func:`atomic_folder` writes or moves aside (``NAME.tmp-*``, ``NAME.old-*``), not a result."""
    return ".tmp-" in path.name or ".old-" in path.name


def sha256_of(path: Path, chunk: int = 1 << 20) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def check_output(path: os.PathLike[str] | str, option: str, data_dir: str | os.PathLike[str] | None = None) -> Path:
    """An output path checked before anything runs: not inside the data directory, and creatable
    and writable (its nearest existing ancestor is a writable folder). One :class:`UsageError` line."""
    from ridepool_sumo.errors import UsageError

    target = Path(path).expanduser().resolve()
    data = resolve_data_dir(data_dir).resolve()
    if target == data or data in target.parents:
        raise UsageError(f"{option} {path}: inside the data directory {data}; write results elsewhere")
    ancestor = target
    while not ancestor.exists():
        ancestor = ancestor.parent
    if ancestor != target and not ancestor.is_dir():
        raise UsageError(f"{option} {path}: cannot be created, {ancestor} is a file")
    folder = ancestor if ancestor.is_dir() else ancestor.parent
    try:  # a folder made and removed: os.access says yes to root where mkdir fails (/proc, some mounts)
        os.rmdir(tempfile.mkdtemp(prefix=".ridepool-probe-", dir=folder))
    except OSError as exc:
        raise UsageError(f"{option} {path}: cannot be written in {folder} ({exc.strerror})") from None
    return target


def shown_path(path: Path) -> str:
    """A path as a message shows it: relative to the checkout when inside it."""
    path = Path(path).resolve()
    return str(path.relative_to(PROJECT_ROOT)) if path.is_relative_to(PROJECT_ROOT) else str(path)
