"""Every user error ends with one line naming the option or file (row, column), exit code 2, no
traceback and no run folder; what is dropped from a demand is printed and kept in the summary;
Ctrl-C ends with one line and exit 130."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ridepool_sumo.apps.run import main
from ridepool_sumo.paths import DATA_ENV, resolve_data_dir

WINDOW = ["--date", "2024-02-22", "--start", "17:00", "--end", "17:05", "--fleet", "20", "--no-progress"]


def outcome(capsys, args: list[str]) -> tuple[int, str]:
    """(exit code, last line on stderr) of the run command: argparse exits, the guard returns."""
    try:
        code = main(args)
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    return code, err.strip().splitlines()[-1] if err.strip() else ""


def demand(n: int = 3, **columns) -> pd.DataFrame:
    base = {
        "request_id": np.arange(n),
        "t_submit_s": 61200.0 + 10.0 * np.arange(n),
        "origin_node": np.full(n, 10),
        "dest_node": np.full(n, 20),
        "origin_zone": np.zeros(n, int),
        "dest_zone": np.zeros(n, int),
        "date": ["2024-02-22"] * n,
    }
    base.update(columns)
    return pd.DataFrame(base)


CSV_CASES = {
    "missing column": (demand().drop(columns="dest_zone"), "missing column(s) ['dest_zone']"),
    "NaN node": (
        demand(origin_node=[10, np.nan, 12]),
        "row 3, column 'origin_node': a node index must be a whole number in [0, 4091), got nan",
    ),
    "unknown node": (
        demand(dest_node=[10, 11, 99_999]),
        "row 4, column 'dest_node': a node index must be a whole number in [0, 4091), got 99999",
    ),
    "fractional node": (
        demand(origin_node=[10, 12.5, 12]),
        "row 3, column 'origin_node': a node index must be a whole number in [0, 4091), got 12.5",
    ),
    "fractional request id": (
        demand(request_id=[1, 2.5, 3]),
        "row 3, column 'request_id': a request id must be a whole number",
    ),
    "text request id": (demand(request_id=["a", "b", "c"]), "row 2, column 'request_id': a request id must be"),
    "negative time": (
        demand(t_submit_s=[61200.0, -5.0, 61300.0]),
        "row 3, column 't_submit_s': the submission time in seconds after midnight must be a finite number in [0, 86400)",
    ),
    "after the day": (
        demand(t_submit_s=[61200.0, 61300.0, 90_000.0]),
        "row 4, column 't_submit_s': the submission time in seconds after midnight must be a finite number in [0, 86400)",
    ),
    "duplicate id": (demand(request_id=[5, 6, 5]), "row 4, column 'request_id': duplicate request_id 5"),
}


@pytest.mark.parametrize("case", sorted(CSV_CASES))
def test_bad_demand_rows_name_file_row_and_column(case, tmp_path, capsys):
    frame, message = CSV_CASES[case]
    path = tmp_path / "demand.csv"
    frame.to_csv(path, index=False)
    code, line = outcome(capsys, [*WINDOW, "--demand", str(path), "--out", str(tmp_path / "run")])
    assert code == 2 and str(path) in line and message in line, line
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    "write, message",
    [
        (lambda p: p.write_text(""), "empty file (given by --demand)"),
        (
            lambda p: p.write_text("request_id,t_submit_s,origin_node,dest_node,origin_zone,dest_zone,date\n"),
            "no requests in the demand file",
        ),
    ],
)
def test_empty_demand_files(write, message, tmp_path, capsys):
    path = tmp_path / "demand.csv"
    write(path)
    code, line = outcome(capsys, [*WINDOW, "--demand", str(path), "--out", str(tmp_path / "run")])
    assert code == 2 and str(path) in line and message in line, line
    parquet = tmp_path / "demand.parquet"
    demand(0).to_parquet(parquet)
    code, line = outcome(capsys, [*WINDOW, "--demand", str(parquet), "--out", str(tmp_path / "run")])
    assert code == 2 and str(parquet) in line and "no requests in the demand file" in line, line


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--demand", "/nonexistent/demand.csv"], "/nonexistent/demand.csv: demand file not found (given by --demand)"),
        (["--date", "2019-01-01"], "--date 2019-01-01: the calibrated demand covers 2024-02-01..2024-03-31"),
        (["--date", "2024-04-10"], "--date 2024-04-10: the calibrated demand covers 2024-02-01..2024-03-31"),
        (
            ["--values", "/nonexistent/table", "--policy", "nm-rl"],
            "/nonexistent/table: no such value-table folder (given by --values)",
        ),
        (
            ["--initial-positions", "/nonexistent/positions.csv"],
            "/nonexistent/positions.csv: file not found (given by --initial-positions)",
        ),
        (["--data-dir", "/nonexistent-data"], "missing input file /nonexistent-data/manhattan/points.csv"),
        (["--scenario", "atlantis", "--backend", "sumo"], "--scenario: no scenario 'atlantis'"),
        (["--scenario", "atlantis"], "--scenario: no scenario 'atlantis'"),  # the city of a static run too
    ],
)
def test_missing_inputs_are_named(extra, message, tmp_path, capsys):
    code, line = outcome(capsys, [*WINDOW, *extra, "--out", str(tmp_path / "run")])
    assert code == 2 and message in line, line
    assert not (tmp_path / "run").exists()


def test_bad_initial_positions(tmp_path, capsys):
    path = tmp_path / "positions.csv"
    pd.DataFrame({"vehicle": [0, 1], "node_id": [1, 999_999]}).to_csv(path, index=False)
    code, line = outcome(
        capsys,
        ["--fleet", "2", *WINDOW[:6], "--no-progress", "--initial-positions", str(path), "--out", str(tmp_path / "a")],
    )
    assert code == 2 and f"{path}, row 3, column 'node_id': unknown node id 999999" in line, line
    pd.DataFrame({"vehicle": [0, 1, 2], "node_id": [1, 2, 3]}).to_csv(path, index=False)
    code, line = outcome(
        capsys,
        ["--fleet", "2", *WINDOW[:6], "--no-progress", "--initial-positions", str(path), "--out", str(tmp_path / "a")],
    )
    assert code == 2 and f"{path}: 3 rows for a fleet of 2" in line, line


def test_value_table_of_the_wrong_shape(tmp_path, capsys):
    from ridepool_sumo.learning.values_io import SHIPPED_VALUES

    folder = tmp_path / "table"
    folder.mkdir()
    df = pd.read_parquet(SHIPPED_VALUES / "values.parquet")
    df[df["zone"] < 60].to_parquet(folder / "values.parquet")  # 60 zones, the map has 69
    (folder / "manifest.json").write_text((SHIPPED_VALUES / "manifest.json").read_text())
    code, line = outcome(
        capsys, [*WINDOW, "--policy", "nm-rl", "--values", str(folder), "--out", str(tmp_path / "run")]
    )
    assert code == 2 and str(folder) in line and "value table has 60 zones, the zone map 69" in line, line
    (folder / "values.parquet").unlink()
    code, line = outcome(
        capsys, [*WINDOW, "--policy", "nm-rl", "--values", str(folder), "--out", str(tmp_path / "run")]
    )
    assert code == 2 and f"{folder / 'values.parquet'}: missing" in line, line


def test_truncated_network_line_names_file_and_row(tmp_path, capsys):
    data = tmp_path / "data"
    source = resolve_data_dir()
    for sub in ("taxi_zones", "trips"):
        (data / sub).parent.mkdir(parents=True, exist_ok=True)
        os.symlink(source / sub, data / sub)
    (data / "manhattan").mkdir()
    for f in (source / "manhattan").iterdir():
        if f.name != "edges.csv":
            os.symlink(f, data / "manhattan" / f.name)
    lines = (source / "manhattan" / "edges.csv").read_text().splitlines()
    lines[41] = lines[41].rsplit(",", 1)[0]  # the 42nd line loses its last field
    (data / "manhattan" / "edges.csv").write_text("\n".join(lines) + "\n")
    code, line = outcome(capsys, [*WINDOW, "--data-dir", str(data), "--out", str(tmp_path / "run")])
    assert code == 2 and f"{data / 'manhattan' / 'edges.csv'}, row 42" in line, line


def test_existing_out_is_refused_before_simulating(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    t0 = time.perf_counter()
    code, line = outcome(capsys, [*WINDOW, "--out", str(out)])
    assert code == 2 and f"--out {out}: the run folder exists" in line and time.perf_counter() - t0 < 5.0


def test_dropped_requests_are_counted_printed_and_summarized(tmp_path, capsys):
    """Two of five requests go from a node to itself: dropped, said, and in the summary."""
    path = tmp_path / "demand.csv"
    demand(5, dest_node=[20, 10, 20, 10, 20]).to_csv(path, index=False)
    assert main([*WINDOW, "--demand", str(path), "--out", str(tmp_path / "run")]) == 0
    printed = capsys.readouterr()
    assert "dropped from the demand: 2 (origin equals destination)" in printed.out
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["dropped_requests"] == {"origin_equals_destination": 2} and summary["requests"] == 3


def test_ctrl_c_is_one_line_exit_130_and_leaves_nothing(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "ridepool_sumo.run", "--date", "2024-02-22", "--fleet", "500", "--out", str(out)]
    env = {**os.environ, DATA_ENV: str(resolve_data_dir())}
    # SIGINT back to its default first: a shell's background job (a CI runner's, too) starts with it ignored, and Python keeps that
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.time() + 120
    seen = ""
    while time.time() < deadline and "static/myopic" not in seen:  # the progress bar: simulating
        seen += os.read(proc.stderr.fileno(), 4096).decode(errors="replace")
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    lines = (seen + err).strip().splitlines()
    assert proc.returncode == 130, lines[-5:]
    assert "Traceback" not in seen + err
    assert re.fullmatch(r"python -m ridepool_sumo.run: interrupted at t=\d\d:\d\d:\d\d; nothing written", lines[-1]), (
        lines[-3:]
    )
    assert not out.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(("run.tmp", "sumo-"))]


def test_garbage_rows_of_a_tlc_file_are_printed_and_summarized(tmp_path, capsys):
    path = tmp_path / "trips.csv"
    pd.DataFrame(
        {
            "tpep_pickup_datetime": ["2024-02-22 17:01:00", "2024-02-22 17:02:00", "not a time", "2024-02-22 17:03:00"],
            "tpep_dropoff_datetime": [
                "2024-02-22 17:20:00",
                "2024-02-22 17:25:00",
                "2024-02-22 17:30:00",
                "2024-02-22 17:40:00",
            ],
            "PULocationID": [161, 236, 161, 999],
            "DOLocationID": [236, 161, 236, 161],
        }
    ).to_csv(path, index=False)
    assert main([*WINDOW, "--tlc", str(path), "--out", str(tmp_path / "run")]) == 0
    printed = capsys.readouterr().out
    assert (
        "dropped from the demand: 1 (unparsable time)" in printed
        and "dropped from the demand: 1 (unknown zone)" in printed
    )
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["requests"] == 2 and summary["dropped_requests"]["unparsable_time"] == 1


def test_written_files_get_the_usual_permissions(tmp_path, manhattan):
    from ridepool_sumo.data.requests import save_requests

    umask = os.umask(0o022)
    try:
        save_requests(
            demand().pipe(
                lambda d: d.astype(
                    {"origin_node": "int32", "dest_node": "int32", "origin_zone": "int16", "dest_zone": "int16"}
                )
            ),
            tmp_path / "d.parquet",
        )
    finally:
        os.umask(umask)
    assert (tmp_path / "d.parquet").stat().st_mode & 0o777 == 0o644


def test_output_paths_are_checked_before_anything_runs(tmp_path, capsys, monkeypatch):
    """An --out that cannot be created, or that lies in the data directory, is one line before any
    input is loaded; nothing is written."""
    from ridepool_sumo.apps.demand import main as demand_main
    from ridepool_sumo.paths import resolve_data_dir

    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    code, line = outcome(capsys, [*WINDOW, "--out", str(blocker / "run")])
    assert code == 2 and "--out" in line and "cannot be created" in line and str(blocker) in line
    if Path("/proc/self").is_dir():  # no folder can be made in /proc, though os.access lets root write there
        code, line = outcome(capsys, [*WINDOW, "--out", "/proc/no-such/run"])
        assert code == 2 and "--out /proc/no-such/run: cannot be written in /proc" in line, line
    data = resolve_data_dir()
    code, line = outcome(capsys, [*WINDOW, "--out", str(data / "manhattan" / "run")])
    assert code == 2 and "inside the data directory" in line
    assert demand_main(["--date", "2024-02-22", "--out", str(data / "demand.parquet")]) == 2
    err = capsys.readouterr().err
    assert "inside the data directory" in err and len(err.strip().splitlines()) == 1
    assert not (data / "demand.parquet").exists() and not (data / "manhattan" / "run").exists()
    assert demand_main(["--date", "2024-02-30", "--out", str(tmp_path / "d.parquet")]) == 2
    assert "not a date" in capsys.readouterr().err and not (tmp_path / "d.parquet").exists()


def test_learn_times_names_the_run_folder_that_cannot_teach_it(tmp_path, capsys):
    """Not a run folder, a run of another backend, a SUMO run without the profile's edgeData: one
    line each, exit 2, no profile written."""
    from ridepool_sumo.apps.learn_times import main as learn_times

    out = tmp_path / "profile"

    def attempt(run: Path) -> tuple[int, str]:
        code = learn_times(["--scenario", "manhattan-background", "--from-runs", str(run), "--out", str(out)])
        lines = [x for x in capsys.readouterr().err.splitlines() if x.strip()]
        assert len(lines) == 1 and not out.exists(), lines
        return code, lines[0]

    code, line = attempt(tmp_path)
    assert code == 2 and f"{tmp_path} is not a run folder" in line, line
    run = tmp_path / "run"
    run.mkdir()
    (run / "manifest.json").write_text(json.dumps({"config": {"backend": "static", "scenario": "manhattan"}}))
    code, line = attempt(run)
    assert code == 2 and "is a static run of scenario manhattan, not a SUMO run of manhattan-background" in line, line
    (run / "manifest.json").write_text(json.dumps({"config": {"backend": "sumo", "scenario": "manhattan-background"}}))
    code, line = attempt(run)
    assert code == 2 and "edgedata-profile.xml: missing" in line, line
