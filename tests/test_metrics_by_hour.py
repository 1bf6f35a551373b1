"""KPIs per clock hour, computed by hand on a three-request day."""

import numpy as np
import pandas as pd
import pytest

from ridepool_sumo.metrics import kpis_by_hour

H = 3600.0


def test_kpis_by_hour_by_hand():
    """07:00 hour: r0 served (wait 120 s, ride 600 s), r1 rejected; 08:00 hour: r2 served (wait
    300 s, ride 900 s) but dropped off 60 s after its latest drop-off. Legs: 10 min departing
    07:10, 6 min departing 08:05. So 07h: 2 requests, 50 % served, wait 2 min, ride 10 min,
    VMT/pax 10 min; 08h: 1 request, 100 %, 5 / 15 min, VMT/pax 6 min, late drop-off share 1."""
    nan = np.nan
    requests = pd.DataFrame(
        {
            "t_submit_s": [7 * H + 60, 7 * H + 900, 8 * H],
            "status": ["served", "rejected", "served"],
            "t_pickup_s": [7 * H + 180, nan, 8 * H + 300],
            "t_dropoff_s": [7 * H + 780, nan, 8 * H + 1200],
            "latest_pickup_s": [7 * H + 660, 7 * H + 1500, 8 * H + 600],
            "latest_dropoff_s": [7 * H + 3000, 7 * H + 4000, 8 * H + 1140],
        }
    )
    legs = pd.DataFrame({"t_depart_s": [7 * H + 600, 8 * H + 300], "t_arrive_s": [7 * H + 1200, 8 * H + 660]})
    out = kpis_by_hour({"requests": requests, "legs": legs})
    assert out.loc[7].to_dict() == pytest.approx(
        {
            "requests": 2,
            "service_rate": 0.5,
            "mean_wait_min": 2.0,
            "mean_in_vehicle_min": 10.0,
            "vmt_per_passenger_min": 10.0,
            "late_pickup_share": 0.0,
            "late_dropoff_share": 0.0,
        }
    )
    assert out.loc[8].to_dict() == pytest.approx(
        {
            "requests": 1,
            "service_rate": 1.0,
            "mean_wait_min": 5.0,
            "mean_in_vehicle_min": 15.0,
            "vmt_per_passenger_min": 6.0,
            "late_pickup_share": 0.0,
            "late_dropoff_share": 1.0,
        }
    )
