"""The paper's published values: the only numbers of a report not computed from run folders.

Typed in from ``nonmyopic_ridepooling_rl.tex`` (section "Results"); each entry says where. Changes
are relative to the baseline named, in percent of the baseline's value (the paper's "+8.4 %").
"""

from __future__ import annotations

# NM-RL vs myopic, by fleet (matching results, "Service rate", "in-vehicle and wait", "VMT")
NMRL_VS_MYOPIC: dict[str, dict[int, float]] = {
    "service_rate": {700: 8.4, 2000: 3.1},
    "mean_in_vehicle_s": {700: -4.4, 1000: -9.6},
    "mean_wait_s": {700: -8.2, 1000: -20.8},
    "vmt_per_passenger_min": {700: -4.0, 1000: -0.1, 1500: 3.3, 2000: 3.2},
}

# "Fleet size reduction": NM-RL at 1,500 serves 95.5 %, myopic at 2,000 serves 94.3 %
FLEET_FOR = {
    "reference": "myopic",
    "reference_fleet": 2000,
    "reference_service": 94.3,
    "policy": "nm-rl",
    "fleet": 1500,
    "service_at_fleet": 95.5,
}

# "Rebalancing results": largest change over the fleets ("up to") of R-RL / R-B vs NM-RL alone
REBALANCING_VS_NMRL: dict[str, dict[str, float]] = {
    "nm-rl+rl": {"service_rate": 15.1, "mean_wait_s": -27.3, "mean_in_vehicle_s": -12.5, "vmt_per_passenger_min": 17.3},
    "nm-rl+rejection": {
        "service_rate": 13.4,
        "mean_wait_s": -16.3,
        "mean_in_vehicle_s": -8.0,
        "vmt_per_passenger_min": 6.1,
    },
}

# "Rejections": NM-RL cuts the peak-hour (18:00) rejections at 1,500 by "around 50 percent"
PEAK_REJECTION_CUT = {"fleet": 1500, "hour": 18, "change": -50.0}
