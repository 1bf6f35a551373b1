"""The study report: headlines, the twin and traffic sections, by-hour tables and figures, from the table."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
from helpers import assert_drawn_png
from study_helpers import TINY, cells, sections_in, write_study

from ridepool_sumo.apps.study.grid import load_study
from ridepool_sumo.apps.study.report import write_report
from ridepool_sumo.run_config import RunConfig


def table_row(**fields) -> dict:
    """A study table row of a finished static run (700 vehicles, 16:00-20:00), with ``fields`` set or added."""
    row = {
        "run": "run",
        "blocks": "main",
        "status": "ok",
        "date": "2024-02-22",
        "start": "16:00",
        "end": "20:00",
        "backend": "static",
        "variant": "myopic",
        "fleet": 700,
        "seed": 0,
        "rebalance_every_s": 30.0,
        "values": "shipped",
        "service_rate": 0.9,
        "mean_wait_s": 300.0,
        "mean_in_vehicle_s": 1200.0,
        "vmt_per_passenger_min": 8.0,
        "relocation_vehicle_minutes": 0.0,
        "served": 100,
        "late_pickups": 0,
        "late_dropoffs": 0,
        "rejections_by_hour": json.dumps([0] * 24),
        "checks_failed": "",
        "wall_time_s": 1.0,
        "code_digest": "x",
    }
    return {**row, **fields}


def test_report_headlines_are_computed_from_the_table(tmp_path):
    """NM-RL serving 0.90 vs myopic 0.80 is +12.5 % of myopic (the paper's +8.4 % at 700 beside it,
    diff +4.1); R-RL's wait of 240 s vs NM-RL's 300 s is -20.0 %."""
    folder = write_study(tmp_path / "s", TINY)
    rows = []
    for variant, service, wait in (("myopic", 0.80, 330.0), ("nm-rl", 0.90, 300.0), ("nm-rl+rl", 0.95, 240.0)):
        for date in ("2024-02-22", "2024-02-23"):
            rows.append(
                table_row(
                    run=f"{variant}-{date}",
                    date=date,
                    start="00:00",
                    end="24:00",
                    variant=variant,
                    service_rate=service,
                    mean_wait_s=wait,
                )
            )
    report = write_report(load_study(folder), pd.DataFrame(rows)).read_text()
    matching = report.split("### NM-RL vs myopic")[1].split("###")[0]
    row = next(cells(line) for line in matching.splitlines() if line.startswith("|") and cells(line)[0] == "700")
    assert row[1:4] == ["+12.5", "+8.4", "+4.1"]
    rebalancing = report.split("### Rebalancing vs NM-RL")[1]
    wait_row = next(cells(line) for line in rebalancing.splitlines() if "R-RL" in line and "wait" in line)
    assert wait_row[2:5] == ["700: -20.0", "-20.0", "-27.3"]


def test_report_twin_and_value_sections_from_the_table(tmp_path):
    """Static: myopic 0.60, NM-RL 0.70 (+10 pp); SUMO: 0.55 and 0.63 (+8 pp): SUMO keeps 80 %.
    NM-RL on SUMO with a SUMO-learned table (0.61) is listed beside the shipped table's 0.63."""
    folder = write_study(tmp_path / "s", TINY)
    rows = []
    for backend, variant, values, service, block in (
        ("static", "myopic", "shipped", 0.60, "twin"),
        ("static", "nm-rl", "shipped", 0.70, "twin"),
        ("sumo", "myopic", "shipped", 0.55, "twin"),
        ("sumo", "nm-rl", "shipped", 0.63, "twin"),
        ("sumo", "nm-rl", "sumo-table", 0.61, "sumo-values"),
    ):
        rows.append(
            table_row(
                run=f"{backend}-{variant}-{values}",
                blocks=block,
                backend=backend,
                variant=variant,
                values=values,
                service_rate=service,
                late_pickups=1,
                late_dropoffs=2,
            )
        )
    report = write_report(load_study(folder), pd.DataFrame(rows)).read_text()
    gain = next(
        cells(line) for line in report.splitlines() if line.startswith("|") and cells(line)[:2] == ["700", "NM-RL"]
    )
    assert gain[2:] == ["+10.00 (1)", "+8.00 (1)", "80 %"]
    values = [cells(line) for line in report.split("## NM-RL on SUMO")[1].splitlines() if line.startswith("| sumo")]
    assert [(v[3], v[4]) for v in values] == [("shipped", "63.00"), ("sumo-table", "61.00")]
    assert (folder / "figures" / "twin_static_vs_sumo.png").is_file()


def test_report_background_by_hour_against_the_run_without_the_fleet(tmp_path):
    """Without the fleet 600 s at 16:00 and 1,000 s at 17:00; with it 660 s (+10.0 %) and 900 s
    (-10.0 %); over the window 840 s vs 800 s: 5.0 % longer, and the median 714 s vs 700 s: 2.0 %.
    The table's pairing of the fleet run with it is the paired table's one row (no-fleet: none).
    The volumes the runs drove (base x factor, the table's copy of their manifests), and no copy of
    a calibration that is not stored here. A run of the day is not compared with the window's run
    without the fleet."""
    folder = write_study(tmp_path / "s", TINY)
    base, factors = np.arange(24) * 1000.0, [1.0] * 17 + [1.2] * 7
    rows = []
    for fleet, variant, block, by_hour, mean, median in (
        (1, "myopic", "traffic-no-fleet", (600.0, 1000.0), 800.0, 700.0),
        (2000, "nm-rl", "traffic", (660.0, 900.0), 840.0, 714.0),
    ):
        hours = {
            f"{h}": {
                "trips_departed": 100,
                "trips_finished": 90,
                "trips_removed": 4,
                "mean_duration_s": d,
                "median_duration_s": d - 50.0,
                "mean_time_loss_s": 0.0,
            }
            for h, d in zip((16, 17), by_hour)
        }
        rows.append(
            table_row(
                run=f"bg-{fleet}",
                blocks=block,
                end="18:00",
                backend="sumo",
                scenario="manhattan-background",
                variant=variant,
                fleet=fleet,
                plan_end_error_p50_s=0.0,
                rejections_by_hour=[0] * 24,
                wall_time_s=60.0,
                **{
                    "background_trips": 200,
                    "background_finished": 180,
                    "background_removed": 8,
                    "background_never_entered": 3 * fleet,
                    "background_mean_duration_s": mean,
                    "background_median_duration_s": median,
                    "background_mean_time_loss_s": 0.0,
                    "background_by_hour": hours,
                    "teleports": 0,
                    "gridlock_stopped_short": 0,
                    "gridlock_removed": 0,
                    "gridlock_removed_for_background": 0,
                    "gridlock_rerouted": 0,
                    "gridlock_let_in": 0,
                    "sumo_stepping_s": 30.0,
                    "traffic": "background",
                    "background_volumes": base.tolist(),
                    "background_factors": factors,
                    "background_paired": None
                    if fleet == 1
                    else {
                        "16": {
                            "both": 85,
                            "mean change [s]": 30.4,
                            "median change [s]": 12.0,
                            "mean change, both within 1 h [s]": 8.0,
                            "base only": 5,
                            "run only": 2,
                        }
                    },
                },
            )
        )
    day = {**rows[1], "run": "bg-day", "variant": "myopic", "start": "00:00", "end": "24:00", "background_paired": None}
    rows.append({**day, "background_mean_duration_s": 500.0, "background_median_duration_s": 450.0})
    report = write_report(load_study(folder), pd.DataFrame(rows)).read_text()
    said = [line for line in report.splitlines() if line.endswith("than without the fleet.")]
    assert len(said) == 1 and said[0].startswith("- manhattan-background, 16:00–18:00: NM-RL"), "not the day's run"
    paired = [
        cells(line)
        for line in report.split("paired trip by trip")[1].split("Background trips an hour")[0].splitlines()
        if line.startswith("| manhattan-background")
    ]
    assert paired == [["manhattan-background", "NM-RL, 2,000", "16", "85", "12", "30", "8", "5", "2"]]
    assert (
        "makes the median background trip 2.0 % longer (714 s vs 700 s) and the mean background trip 5.0 % longer (840 s vs 800 s) than without the fleet"
        in report
    )
    runs = {
        c[1]: c
        for c in map(
            cells, report.split("Background traffic (")[1].split("Background trips by departure hour")[0].splitlines()
        )
        if len(c) > 6 and c[0] == "manhattan-background"
    }
    assert runs["NM-RL, 2,000"][2:5] == ["200", "180", "8"] and runs["NM-RL, 2,000"][5] == "6000"
    by_hour = {
        (c[1], c[2]): c
        for c in map(
            cells, report.split("Background trips by departure hour")[1].split("paired trip by trip")[0].splitlines()
        )
        if len(c) > 6 and c[0] == "manhattan-background"
    }
    assert by_hour[("NM-RL, 2,000", "16")][-1] == "10.0" and by_hour[("NM-RL, 2,000", "17")][-1] == "-10.0"
    assert by_hour[("Myopic, 1", "17")][-4:] == ["4", "950.0", "1000.0", ""]
    assert (folder / "figures" / "background_by_hour.png").is_file()
    drove = [
        cells(line)
        for line in report.split("Background trips an hour the runs drove")[1]
        .split("Wall time per window hour")[0]
        .splitlines()
        if line.startswith("| manhattan-background")
    ]
    assert drove == [["manhattan-background", "16,000", "20,400", "no"]]  # not the scenario's base volumes


def test_the_realised_vs_data_section_with_no_measured_run_is_empty_not_an_error():
    """A traffic study whose background runs are all stale or missing has no edgeData rows: the
    section is left out (an empty selection once made pandas drop every column)."""
    from ridepool_sumo.apps.study.report_traffic import TrafficSections

    class Lines(TrafficSections):
        def __init__(self):
            self.lines = []

        def add(self, *lines):
            self.lines += lines

    columns = {"world": ["manhattan-background"], "variant": ["myopic"], "fleet": [2000], "start": ["17:00"]}
    measured = pd.DataFrame(
        {**columns, "end": ["18:00"], "realised_vs_data": [{"17": [0.9, 1.0, 1.1, 0.8, 0.95, 1.2]}]}
    )
    for rows, expect in ((measured.iloc[:0], 0), (measured.assign(realised_vs_data=[float("nan")]), 0), (measured, 1)):
        report = Lines()
        report.realised_vs_data(rows)
        assert sum("| 17" in str(line) or "17 " in str(line) for line in report.lines) >= expect
        assert bool(report.lines) == bool(expect)


def test_a_day_of_measured_hours_gets_the_by_hour_figure(tmp_path):
    """A run of a day (kept by clock hour) is drawn hour by hour (routes and links, each with its
    band); a run of one hour is not."""

    columns = {"world": ["manhattan-background"] * 2, "variant": ["myopic"] * 2, "fleet": [2000] * 2}
    day = {f"{h:02d}": [0.95, 1.0 + h / 100, 1.05, 0.9, 1.01, 1.1] for h in range(24)}
    rows = pd.DataFrame(
        {
            **columns,
            "start": ["00:00", "17:00"],
            "end": ["24:00", "18:00"],
            "realised_vs_data": [day, {"17": [0.9, 1.0, 1.1, 0.8, 0.95, 1.2]}],
        }
    )
    report = sections_in(tmp_path)
    report.realised_vs_data(rows.iloc[1:])
    assert report.drawn == []
    report.realised_vs_data(rows)
    assert report.drawn == ["match_by_hour.png"]
    assert_drawn_png(tmp_path / "match_by_hour.png")


def test_a_window_by_hour_puts_the_runs_side_by_side(tmp_path):
    """Each run's hourly service and late shares in one cell per hour, in per cent, a run that did
    not cover an hour left blank, and a figure named by the window."""

    def hours(late: float, first: int) -> dict:
        return {
            f"{h:02d}": {
                "requests": 100 + h,
                "service_rate": 1.0 - late,
                "late_pickup_share": late,
                "late_dropoff_share": 2 * late,
            }
            for h in range(first, 20)
        }

    rows = pd.DataFrame(
        {
            "world": ["static", "manhattan-background"],
            "variant": ["myopic", "nm-rl"],
            "kpis_by_hour": [hours(0.0, 16), hours(0.01, 17)],
        }
    )
    report = sections_in(tmp_path)
    report.window_by_hour(rows, "16:00", "20:00")
    table = next(line for line in report.lines if "manhattan-background, NM-RL" in str(line))
    header, _, *body = table.splitlines()
    assert [c.strip() for c in header.strip("|").split("|")] == [
        "hour",
        "manhattan-background, NM-RL",
        "static, Myopic",
    ]
    cells = {r.strip("|").split("|")[0].strip(): [c.strip() for c in r.strip("|").split("|")[1:]] for r in body}
    assert cells["17"] == ["99.0 / 1.0 / 2.0", "100.0 / 0.0 / 0.0"]
    assert cells["16"] == ["", "100.0 / 0.0 / 0.0"]
    assert list(cells) == ["16", "17", "18", "19"]
    assert report.drawn == ["by_hour_1600-2000.png"]
    assert_drawn_png(tmp_path / "by_hour_1600-2000.png")


def test_the_table_keeps_by_hour_the_traffic_runs_of_two_hours_or_more():
    from ridepool_sumo.apps.study.collect import by_hour

    def window(start: str, end: str) -> RunConfig:
        return RunConfig(date="2024-02-22", start=start, end=end)

    evening, peak = window("16:00", "20:00"), window("17:00", "18:00")
    assert by_hour(evening, ["traffic-plus-20"]) and by_hour(window("00:00", "24:00"), ["traffic-day"])
    assert not by_hour(peak, ["traffic-planning"]), "one hour: its row says it all"
    assert not by_hour(evening, ["twin"]), "not a traffic block"
