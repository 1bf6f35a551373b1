"""The SUMO world calibrated to the data: per-edge speeds, the leg model, and the audit of the books."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import dense_demand, run

from ridepool_sumo.audit import audit_books, failed_checks
from ridepool_sumo.calibration.store import Calibration, ensure_calibration, load_calibration


@pytest.fixture(scope="module")
def calibration(grid):
    return ensure_calibration(grid)


def test_calibrated_grid_realises_the_target_link_times(grid, calibration):
    """Lone probes on the 6x6 grid: the validation routes' realised / target median is within 3 %
    after calibration and no worse than before; speeds stay within the cap."""
    daily = calibration.info["targets"]["daily"]
    before, after = daily["before"]["routes_p10_p50_p90"], daily["after"]["routes_p10_p50_p90"]
    assert abs(after[1] - 1.0) <= 0.03
    assert abs(after[1] - 1.0) <= abs(before[1] - 1.0) + 1e-9
    net = grid.network
    speeds = calibration.speeds_for(None)
    assert np.all(speeds > 0) and np.all(speeds <= 2.0 * net.length_m / net.time_s + 1e-9)
    assert daily["unobserved_edges"] == 0


def test_leg_model_is_a_small_constant_per_leg(calibration):
    """Braking into a stop and pulling out of one: a few seconds per leg, not a factor on its time."""
    legs = calibration.info["leg_model"]
    assert 0.0 < legs["overhead_s"] < 15.0
    assert abs(legs["b"] - 1.0) < 0.06
    assert legs["legs"] >= 900


def test_calibration_is_stored_and_reused(grid, calibration):
    again = load_calibration(grid)
    assert again is not None and again.key == calibration.key
    assert np.array_equal(again.speeds_for(None), calibration.speeds_for(None))
    daily_only = Calibration(
        again.key, again.speeds[["daily"]], again.leg_overhead_s, again.info
    )  # other tests may add hours
    with pytest.raises(LookupError, match="--hourly"):
        daily_only.speeds_for(8)


@pytest.fixture(scope="module")
def sumo_books(grid, tmp_path_factory):
    out = tmp_path_factory.mktemp("books")
    requests, initial = dense_demand(grid, n=20, horizon=600.0, seed=5)
    return run(grid, "sumo", requests, initial, 600.0, out), out


def test_audit_passes_on_true_books_and_catches_each_planted_error(sumo_books):
    tables, out = sumo_books
    assert audit_books(tables, 6, out)["passed"]

    def planted(change) -> list[str]:
        copy = {k: v.copy() for k, v in tables.items()}
        change(copy)
        return [f.split(":")[0] for f in failed_checks(audit_books(copy, 6, out))]

    served = tables["requests"]["status"] == "served"
    first = tables["requests"].index[served][0]

    def late_dropoff(t):
        t["requests"].loc[first, "t_dropoff_s"] += 5.0

    def lost_leg(t):
        t["legs"] = t["legs"].drop(t["legs"].index[len(t["legs"]) // 2])

    def wrong_load(t):
        t["stops"].loc[t["stops"].index[3], "load_after"] += 1

    def stop_back_in_time(t):
        v = t["stops"]["vehicle"].value_counts().index[0]
        rows = t["stops"].index[t["stops"]["vehicle"] == v]
        t["stops"].loc[rows[2], "t_s"] = t["stops"].loc[rows[0], "t_s"] - 1.0

    assert "sumo_stop_times" in planted(late_dropoff)
    assert {"leg_chain", "driving_in_legs"} <= set(planted(lost_leg))
    assert "loads" in planted(wrong_load)
    assert "stop_times_ordered" in planted(stop_back_in_time)
