"""KPIs as pure functions of a run's event tables (see :mod:`ridepool_sumo.sim.recorder`).

Definitions (paper section 4.2): wait = pickup - submission; in-vehicle time = drop-off - pickup;
service rate = served / requests of the window; VMT per passenger = vehicle minutes travelled
(driving, dwell excluded) / served passengers; occupancy = passengers aboard averaged over driving
time (and over distance).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

LATE_TOLERANCE_S = 1e-3


def _mean(x: pd.Series) -> float | None:
    return float(x.mean()) if len(x) else None


def pooled_share(requests: pd.DataFrame, stops: pd.DataFrame) -> float | None:
    """Share of served passengers who shared the vehicle with another passenger during their ride."""
    served = requests[requests["status"] == "served"]
    if served.empty:
        return None
    seq = stops.sort_values(["vehicle", "t_s"], kind="stable").reset_index(drop=True)
    passenger = seq[seq["kind"] != "relocate"]
    row_of = {}
    for kind in ("pickup", "dropoff"):
        part = passenger[passenger["kind"] == kind]
        row_of[kind] = pd.Series(part.index.to_numpy(), index=part["request_id"].to_numpy())
    a = row_of["pickup"].reindex(served["request_id"]).to_numpy()
    b = row_of["dropoff"].reindex(served["request_id"]).to_numpy()
    ok = ~(np.isnan(a) | np.isnan(b))
    if not ok.any():
        return None
    idx = np.empty(2 * ok.sum(), dtype=np.int64)
    idx[0::2], idx[1::2] = a[ok].astype(np.int64), b[ok].astype(np.int64)
    peak = np.maximum.reduceat(seq["load_after"].to_numpy(np.int64), idx)[0::2]
    return float((peak >= 2).mean())


def plan_end_errors(tables: dict[str, pd.DataFrame]) -> np.ndarray:
    """Realised minus planned end (s) of every plan that got no later insertion: an assignment
    whose vehicle served its planned final stop (node ``end_node_after``) and stood idle before
    its next assignment. The planned end is the assignment's ``end_time_after_s``."""
    assign, stops, pos = tables["assignments"], tables["stops"], tables["positions"]
    if assign.empty:
        return np.zeros(0)
    a = (
        assign[["t_s", "vehicle", "end_node_after", "end_time_after_s"]]
        .sort_values(["vehicle", "t_s"], kind="stable")
        .reset_index(drop=True)
    )
    a["t_next"] = a.groupby("vehicle")["t_s"].shift(-1).fillna(np.inf)
    pax = stops[stops["kind"] != "relocate"].sort_values(["t_s"], kind="stable")
    last = pd.merge_asof(
        a.sort_values("t_next"),
        pax[["t_s", "vehicle", "node"]].rename(columns={"t_s": "t_last"}),
        left_on="t_next",
        right_on="t_last",
        by="vehicle",
        allow_exact_matches=False,
    )
    last = last[(last["t_last"] >= last["t_s"]) & (last["node"] == last["end_node_after"])]
    # idle (no stops left) at some recorded step between the last stop and the next assignment
    idle = pos.loc[pos["n_stops"] == 0, ["t_s", "vehicle"]].rename(columns={"t_s": "t_idle"}).sort_values("t_idle")
    last = pd.merge_asof(
        last.sort_values("t_last"), idle, left_on="t_last", right_on="t_idle", by="vehicle", direction="forward"
    )
    done = last[last["t_idle"] < last["t_next"]]
    return (done["t_last"] - done["end_time_after_s"]).to_numpy()


def summarize(tables: dict[str, pd.DataFrame]) -> dict:
    """The run's KPIs, computed only from its event tables."""
    req, legs, pos = tables["requests"], tables["legs"], tables["positions"]
    served = req[req["status"] == "served"]
    n_req, n_served = len(req), len(served)
    wait = served["t_pickup_s"] - served["t_submit_s"]
    ivt = served["t_dropoff_s"] - served["t_pickup_s"]
    dur = legs["t_arrive_s"] - legs["t_depart_s"]
    loaded = legs["load"] > 0
    hours = np.arange(24)
    sub_hour = (req["t_submit_s"] // 3600).astype(int) % 24
    rej = req["status"] == "rejected"
    veh_min = float(dur.sum() / 60.0)
    return {
        "fleet_size": int(pos["vehicle"].nunique()),
        "requests": n_req,
        "served": n_served,
        "rejected": int(rej.sum()),
        "service_rate": n_served / n_req if n_req else None,
        "mean_wait_s": _mean(wait),
        "p95_wait_s": float(wait.quantile(0.95)) if n_served else None,
        "mean_in_vehicle_s": _mean(ivt),
        "mean_detour_ratio": _mean(ivt / served["direct_s"].where(served["direct_s"] > 0)),
        "vehicle_minutes": veh_min,
        "vmt_per_passenger_min": veh_min / n_served if n_served else None,
        "vehicle_km": float(legs["dist_m"].sum() / 1000.0),
        "loaded_vehicle_km": float(legs.loc[loaded, "dist_m"].sum() / 1000.0),
        "empty_vehicle_km": float(legs.loc[~loaded, "dist_m"].sum() / 1000.0),
        "loaded_vehicle_minutes": float(dur[loaded].sum() / 60.0),
        # rebalancing: driving while relocating (a relocation cut short by a match counts up to the
        # node the vehicle reached next); included in vehicle_minutes / VMT above
        "relocations": int(len(tables["relocations"])) if "relocations" in tables else 0,
        "relocation_vehicle_minutes": float(dur[legs["relocation"]].sum() / 60.0),
        "relocation_vehicle_km": float(legs.loc[legs["relocation"], "dist_m"].sum() / 1000.0),
        "empty_vehicle_minutes": float(dur[~loaded].sum() / 60.0),
        "occupancy_time_weighted": float((legs["load"] * dur).sum() / dur.sum()) if dur.sum() > 0 else None,
        "occupancy_distance_weighted": float((legs["load"] * legs["dist_m"]).sum() / legs["dist_m"].sum())
        if legs["dist_m"].sum() > 0
        else None,
        "pooled_share": pooled_share(req, tables["stops"]),
        # promises broken (SUMO: traffic the planner did not foresee): kept and served, counted here
        "late_pickups": int((served["t_pickup_s"] > served["latest_pickup_s"] + LATE_TOLERANCE_S).sum()),
        "late_dropoffs": int((served["t_dropoff_s"] > served["latest_dropoff_s"] + LATE_TOLERANCE_S).sum()),
        **_plan_end_summary(plan_end_errors(tables)),
        "requests_by_hour": np.bincount(sub_hour, minlength=24)[hours].tolist(),
        "rejections_by_hour": np.bincount(sub_hour[rej], minlength=24)[hours].tolist(),
    }


def kpis_by_hour(tables: dict[str, pd.DataFrame]) -> pd.DataFrame:
    """Per clock hour of submission: requests, service rate, mean wait and in-vehicle time [min],
    late pickups and drop-offs (share of served); VMT per passenger = vehicle minutes of the legs
    departing in the hour / passengers served of the hour's requests."""
    req, legs = tables["requests"], tables["legs"]
    hour = (req["t_submit_s"] // 3600).astype(int) % 24
    served = req["status"] == "served"
    wait = (req["t_pickup_s"] - req["t_submit_s"]).where(served)
    ivt = (req["t_dropoff_s"] - req["t_pickup_s"]).where(served)
    late_p = served & (req["t_pickup_s"] > req["latest_pickup_s"] + LATE_TOLERANCE_S)
    late_d = served & (req["t_dropoff_s"] > req["latest_dropoff_s"] + LATE_TOLERANCE_S)
    g = pd.DataFrame(
        {"hour": hour, "served": served, "wait": wait, "ivt": ivt, "late_p": late_p, "late_d": late_d}
    ).groupby("hour")
    minutes = (
        ((legs["t_arrive_s"] - legs["t_depart_s"]) / 60.0).groupby((legs["t_depart_s"] // 3600).astype(int) % 24).sum()
    )
    out = pd.DataFrame(
        {
            "requests": g.size(),
            "service_rate": g["served"].mean(),
            "mean_wait_min": g["wait"].mean() / 60.0,
            "mean_in_vehicle_min": g["ivt"].mean() / 60.0,
            "vmt_per_passenger_min": minutes.reindex(g.size().index, fill_value=0.0)
            / g["served"].sum().replace(0, np.nan),
            "late_pickup_share": g["late_p"].sum() / g["served"].sum().replace(0, np.nan),
            "late_dropoff_share": g["late_d"].sum() / g["served"].sum().replace(0, np.nan),
        }
    )
    out.index.name = "hour"
    return out


def _plan_end_summary(errors: np.ndarray) -> dict:
    if not len(errors):
        return {"plan_end_error_p50_s": None, "plan_end_error_p90_s": None, "plans_completed": 0}
    return {
        "plan_end_error_p50_s": float(np.median(errors)),
        "plan_end_error_p90_s": float(np.quantile(errors, 0.9)),
        "plans_completed": int(len(errors)),
    }


KPI_ROWS = [
    ("requests", "requests", "{:,}"),
    ("served", "served", "{:,}"),
    ("service_rate", "service rate", "{:.2%}"),
    ("mean_wait_s", "mean wait [min]", "min"),
    ("mean_in_vehicle_s", "mean in-vehicle [min]", "min"),
    ("vmt_per_passenger_min", "VMT per passenger [veh-min]", "{:.2f}"),
    ("vehicle_km", "vehicle km", "{:,.0f}"),
    ("empty_vehicle_km", "  of which empty", "{:,.0f}"),
    ("relocation_vehicle_minutes", "  relocation veh-min", "{:,.0f}"),
    ("occupancy_time_weighted", "occupancy (driving)", "{:.2f}"),
    ("pooled_share", "pooled rides", "{:.1%}"),
    ("late_pickups", "late pickups", "{:,}"),
    ("late_dropoffs", "late drop-offs", "{:,}"),
    ("plan_end_error_p50_s", "plan end, realised - planned p50 [s]", "{:.1f}"),
]


def format_kpi(value, fmt: str) -> str:
    if value is None:
        return "-"
    if fmt == "min":
        return f"{value / 60.0:.2f}"
    return fmt.format(value)


def kpi_table(summaries: dict[str, dict]) -> str:
    """A one-screen text table: one column per run."""
    names = list(summaries)
    width = max(12, *(len(n) for n in names))
    lines = ["KPI".ljust(30) + "".join(n.rjust(width + 2) for n in names)]
    for key, label, fmt in KPI_ROWS:
        lines.append(label.ljust(30) + "".join(format_kpi(summaries[n].get(key), fmt).rjust(width + 2) for n in names))
    return "\n".join(lines)
