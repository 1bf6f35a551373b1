"""The KPI rules at their edges, by hand: deadlines to the millisecond, hour boundaries, empty parts,
relocation driving, plan-end errors, the one-screen table."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from helpers import tiny_run_tables

from ridepool_sumo.metrics import kpi_table, kpis_by_hour, plan_end_errors, summarize

H = 3600.0


def requests_at(t_submit, status, t_pickup, t_dropoff, latest_pickup, latest_dropoff, direct=None) -> pd.DataFrame:
    n = len(t_submit)
    return pd.DataFrame(
        {
            "request_id": np.arange(n),
            "status": status,
            "t_submit_s": t_submit,
            "t_assign_s": t_submit,
            "t_pickup_s": t_pickup,
            "t_dropoff_s": t_dropoff,
            "direct_s": direct if direct is not None else np.full(n, 100.0),
            "latest_pickup_s": latest_pickup,
            "latest_dropoff_s": latest_dropoff,
        }
    )


def test_a_deadline_met_to_the_millisecond_is_not_late_a_hundredth_after_is():
    """Pickup exactly at the latest pickup: on time; 10 ms after: late (the tolerance is 1 ms). Same
    for drop-offs; a request that was rejected is never late."""
    nan = np.nan
    req = requests_at(
        [0.0, 0.0, 0.0, 0.0],
        ["served", "served", "served", "rejected"],
        [600.0, 600.01, 100.0, nan],
        [900.0, 950.0, 1200.01, nan],
        [600.0, 600.0, 600.0, 0.0],
        [1000.0, 1000.0, 1200.0, 0.0],
    )
    tables = {**tiny_run_tables(), "requests": req}
    s = summarize(tables)
    assert (s["late_pickups"], s["late_dropoffs"]) == (1, 1)
    by_hour = kpis_by_hour(tables)
    assert by_hour.loc[0, "late_pickup_share"] == pytest.approx(1 / 3) and by_hour.loc[
        0, "late_dropoff_share"
    ] == pytest.approx(1 / 3)


def test_hours_split_at_the_full_hour():
    """Submitted at 00:59:59.5, 01:00:00.5 and 23:30: hours 0, 1 and 23; 24 hourly counts."""
    req = requests_at(
        [3599.5, 3600.5, 23.5 * H],
        ["rejected", "served", "rejected"],
        [np.nan, 3700.0, np.nan],
        [np.nan, 3800.0, np.nan],
        [H] * 3,
        [24 * H] * 3,
    )
    tables = {**tiny_run_tables(), "requests": req}
    s = summarize(tables)
    assert (
        len(s["requests_by_hour"]) == 24
        and s["requests_by_hour"][0] == 1
        and s["requests_by_hour"][1] == 1
        and s["requests_by_hour"][23] == 1
    )
    assert s["rejections_by_hour"][0] == 1 and s["rejections_by_hour"][1] == 0 and s["rejections_by_hour"][23] == 1
    legs = pd.DataFrame({"t_depart_s": [3599.5, 3600.5, 23.5 * H], "t_arrive_s": [3659.5, 3720.5, 23.5 * H + 60]})
    out = kpis_by_hour({"requests": req, "legs": legs})
    assert list(out.index) == [0, 1, 23]
    assert out.loc[1, "vmt_per_passenger_min"] == pytest.approx(2.0)  # the 01:00:00.5 leg (2 min) over 1 served
    assert np.isnan(out.loc[0, "vmt_per_passenger_min"]) and np.isnan(
        out.loc[23, "vmt_per_passenger_min"]
    )  # driving, nobody served


def test_an_hour_of_two_served_and_no_driving():
    """Two served at 05:xx, no leg departing in hour 5: VMT per passenger 0; both late drop-offs: share 1."""
    req = requests_at(
        [5 * H, 5 * H + 60],
        ["served", "served"],
        [5 * H + 100, 5 * H + 200],
        [5 * H + 900, 5 * H + 900],
        [6 * H] * 2,
        [5 * H + 800] * 2,
    )
    out = kpis_by_hour({"requests": req, "legs": pd.DataFrame({"t_depart_s": [4 * H], "t_arrive_s": [4 * H + 600]})})
    assert (
        out.loc[5, "vmt_per_passenger_min"] == 0.0
        and out.loc[5, "late_dropoff_share"] == 1.0
        and out.loc[5, "late_pickup_share"] == 0.0
    )


def test_late_night_hours_and_a_drop_off_exactly_at_its_deadline():
    """Hour 23: two served, 12 min of driving departing 23:10 -> VMT per passenger 6 min; hour 0:
    one served, no driving. A drop-off exactly at its latest drop-off is on time."""
    req = requests_at(
        [23 * H, 23 * H + 60, 60.0],
        ["served"] * 3,
        [23 * H + 100, 23 * H + 200, 100.0],
        [23 * H + 900, 23 * H + 1000, 700.0],
        [24 * H] * 3,
        [23 * H + 900, 23 * H + 1000, 700.0],
    )
    out = kpis_by_hour(
        {"requests": req, "legs": pd.DataFrame({"t_depart_s": [23 * H + 600], "t_arrive_s": [23 * H + 1320]})}
    )
    assert out.loc[23, "vmt_per_passenger_min"] == pytest.approx(6.0) and out.loc[0, "vmt_per_passenger_min"] == 0.0
    assert out.loc[23, "late_dropoff_share"] == 0.0
    assert summarize({**tiny_run_tables(), "requests": req})["late_dropoffs"] == 0


def test_relocation_driving_and_empty_minutes_by_hand():
    """The tiny run plus one relocation leg of 90 s and 1.5 km (empty): 1 relocation, 1.5 relocation
    veh-min, 1.5 km; empty driving 100 + 50 + 90 = 240 s = 4 min; p95 of waits 45, 100, 190 = 181 s."""
    t = tiny_run_tables()
    legs = pd.concat(
        [
            t["legs"],
            pd.DataFrame(
                {
                    "vehicle": [1],
                    "t_depart_s": [800.0],
                    "t_arrive_s": [890.0],
                    "load": [0],
                    "dist_m": [1500.0],
                    "relocation": [True],
                }
            ),
        ],
        ignore_index=True,
    )
    s = summarize({**t, "legs": legs, "relocations": pd.DataFrame({"vehicle": [1], "t_s": [800.0]})})
    assert (
        s["relocations"] == 1
        and s["relocation_vehicle_minutes"] == pytest.approx(1.5)
        and s["relocation_vehicle_km"] == pytest.approx(1.5)
    )
    assert s["empty_vehicle_minutes"] == pytest.approx(4.0) and s["p95_wait_s"] == pytest.approx(181.0)
    plain = summarize(tiny_run_tables())
    assert plain["relocations"] == 0 and plain["relocation_vehicle_minutes"] == 0.0 and plain["plans_completed"] == 0


def test_parts_without_driving_or_distance():
    """No driving at all: occupancies are undefined (None), not 0/0; half a second of driving is
    driving; a zero direct time leaves the detour ratio out, a half-second one does not."""
    t = tiny_run_tables()
    still = t["legs"].assign(t_arrive_s=t["legs"]["t_depart_s"], dist_m=0.0)
    s = summarize({**t, "legs": still})
    assert s["occupancy_time_weighted"] is None and s["occupancy_distance_weighted"] is None
    brief = t["legs"].iloc[[1]].assign(t_arrive_s=150.5, dist_m=0.5)
    s = summarize({**t, "legs": brief})
    assert s["occupancy_time_weighted"] == pytest.approx(1.0) and s["occupancy_distance_weighted"] == pytest.approx(1.0)
    req = t["requests"].assign(direct_s=[0.0, 0.5, 300.0, 100.0])
    # ratios: request 1 left out (direct 0), 2: 300 / 0.5 = 600, 4: 100 / 100 = 1
    assert summarize({**t, "requests": req})["mean_detour_ratio"] == pytest.approx((600.0 + 1.0) / 2)


def test_three_riders_together_are_pooled():
    t = tiny_run_tables()
    stops = t["stops"].copy()
    stops.loc[stops["request_id"] == 2, "load_after"] = [3, 2]  # someone else aboard all along: peak load 3
    assert summarize({**t, "stops": stops})["pooled_share"] == pytest.approx(2 / 3)


def plan_tables() -> dict[str, pd.DataFrame]:
    """Vehicle 0: assigned at 0 s, plan ends at node 5 at 500 s; drops off at node 5 at 530 s, idle
    at 540 s; assigned again at 900 s (plan ends at node 7 at 1200 s), its last stop at node 8 at
    1300 s (not the planned end node) then a relocation stop at node 7. Vehicle 1: assigned at 0 s
    (end node 3 at 400 s), re-assigned at 300 s before finishing (a later insertion), then ends at
    node 3 at 700 s planned 650 s, idle at 720 s; last assignment, no later one.
    Completed plans: v0's first (530 - 500 = +30 s) and v1's second (700 - 650 = +50 s)."""
    assignments = pd.DataFrame(
        {
            "t_s": [0.0, 900.0, 0.0, 300.0],
            "vehicle": [0, 0, 1, 1],
            "end_node_after": [5, 7, 3, 3],
            "end_time_after_s": [500.0, 1200.0, 400.0, 650.0],
        }
    )
    stops = pd.DataFrame(
        {
            "t_s": [100.0, 530.0, 1000.0, 1300.0, 1400.0, 200.0, 700.0],
            "vehicle": [0, 0, 0, 0, 0, 1, 1],
            "node": [2, 5, 6, 8, 7, 1, 3],
            "kind": ["pickup", "dropoff", "pickup", "dropoff", "relocate", "pickup", "dropoff"],
        }
    )
    positions = pd.DataFrame(
        {"t_s": [540.0, 930.0, 1310.0, 330.0, 720.0], "vehicle": [0, 0, 0, 1, 1], "n_stops": [0, 2, 1, 2, 0]}
    )
    return {"assignments": assignments, "stops": stops, "positions": positions}


def test_plan_end_errors_by_hand():
    assert sorted(plan_end_errors(plan_tables()).tolist()) == [30.0, 50.0]


def test_plan_end_edges():
    """A busy step between the last stop and the next assignment is not idling; a last stop at
    another node than planned (lower or higher) is no completion even when the vehicle idles; a
    stop at the very time of the next assignment belongs to the next plan; a plan completed by a
    stop at its own assignment time counts."""
    t = plan_tables()
    busy = pd.DataFrame({"t_s": [600.0, 250.0, 1320.0, 1010.0], "vehicle": [0, 1, 0, 2], "n_stops": [1, 0, 0, 0]})
    t["positions"] = pd.concat([t["positions"][t["positions"]["t_s"] != 540.0], busy], ignore_index=True)
    # v0's first plan: busy at 600, no idle row before 900 -> gone; v1 idles at 250 after a pickup at
    # node 1 (planned end 3) -> no completion; v0's second plan ends at node 8, not 7, idles at 1320 -> none
    t["stops"] = pd.concat(
        [
            t["stops"],
            pd.DataFrame({"t_s": [900.0, 1000.0], "vehicle": [0, 2], "node": [6, 4], "kind": ["pickup", "dropoff"]}),
        ],
        ignore_index=True,
    )
    t["assignments"] = pd.concat(
        [
            t["assignments"],
            pd.DataFrame({"t_s": [1000.0], "vehicle": [2], "end_node_after": [4], "end_time_after_s": [990.0]}),
        ],
        ignore_index=True,
    )
    assert sorted(plan_end_errors(t).tolist()) == [10.0, 50.0]
    t["positions"] = pd.concat(
        [t["positions"], pd.DataFrame({"t_s": [540.0], "vehicle": [0], "n_stops": [0]})], ignore_index=True
    )
    assert sorted(plan_end_errors(t).tolist()) == [
        10.0,
        30.0,
        50.0,
    ]  # idle at 540 again: the stop at 900 is the next plan's


def test_a_plan_whose_vehicle_never_idles_before_the_next_assignment_is_not_completed():
    t = plan_tables()
    t["positions"] = t["positions"][~((t["positions"]["vehicle"] == 0) & (t["positions"]["t_s"] == 540.0))]
    assert plan_end_errors(t).tolist() == [50.0]
    t["positions"].loc[t["positions"]["t_s"] == 930.0, "n_stops"] = (
        0  # idle exactly when reassigned: still not before it
    )
    t["assignments"].loc[t["assignments"]["t_s"] == 900.0, "t_s"] = 930.0
    assert plan_end_errors(t).tolist() == [50.0]


def test_the_one_screen_table():
    s = {
        "static": {"requests": 1234, "service_rate": 0.5, "mean_wait_s": 90.0, "late_pickups": 2},
        "sumo-background": {"requests": 5, "mean_wait_s": None},
    }
    lines = kpi_table(s).splitlines()
    assert lines[0] == "KPI".ljust(30) + "static".rjust(17) + "sumo-background".rjust(17)
    assert lines[1] == "requests".ljust(30) + "1,234".rjust(17) + "5".rjust(17)
    assert lines[3] == "service rate".ljust(30) + "50.00%".rjust(17) + "-".rjust(17)
    assert lines[4] == "mean wait [min]".ljust(30) + "1.50".rjust(17) + "-".rjust(17)
    assert len(lines) == 15
    narrow = kpi_table({"a": {"requests": 1}}).splitlines()[0]
    assert narrow == "KPI".ljust(30) + "a".rjust(14)  # a column is at least 12 characters wide, plus 2
