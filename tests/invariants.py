"""Checks every run must pass, computed from its event tables alone."""

from __future__ import annotations

import numpy as np
import pandas as pd

EPS = 1e-6


def check_run_invariants(tables: dict[str, pd.DataFrame], capacity: int) -> None:
    req, stops, assign = tables["requests"], tables["stops"], tables["assignments"]
    # every request ends served or rejected, exactly once
    assert set(req["status"].astype(str)) <= {"served", "rejected"}, req["status"].value_counts()
    assert req["request_id"].is_unique
    served, rejected = req[req["status"] == "served"], req[req["status"] == "rejected"]
    assert served[["t_pickup_s", "t_dropoff_s", "t_assign_s"]].notna().all().all()
    assert rejected["t_reject_s"].notna().all() and rejected["t_pickup_s"].isna().all()
    assert served["t_reject_s"].isna().all()
    # time windows
    assert (served["t_assign_s"] >= served["t_submit_s"] - EPS).all()
    assert (served["t_pickup_s"] >= served["t_assign_s"] - EPS).all()
    assert (served["t_dropoff_s"] > served["t_pickup_s"]).all()
    assert (served["t_pickup_s"] <= served["latest_pickup_s"] + 1e-3).all()
    assert (served["t_dropoff_s"] <= served["latest_dropoff_s"] + 1e-3).all()
    assert (rejected["t_reject_s"] <= rejected["latest_pickup_s"] + EPS).all()
    # each served request: exactly one pickup and one drop-off stop, by its vehicle, in that order
    pax = stops[stops["kind"] != "relocate"]
    counts = pax.groupby(["request_id", "kind"], observed=True).size()
    assert (counts == 1).all()
    assert len(pax) == 2 * len(served)
    by_req = pax.set_index(["request_id", "kind"])
    for kind, col in (("pickup", "t_pickup_s"), ("dropoff", "t_dropoff_s")) if len(served) else ():
        rows = by_req.xs(kind, level="kind").reindex(served["request_id"])
        assert np.allclose(rows["t_s"].to_numpy(), served[col].to_numpy())
        assert (rows["vehicle"].to_numpy() == served["vehicle"].to_numpy()).all()
        assert (rows["node"].to_numpy() == served["origin_node" if kind == "pickup" else "dest_node"].to_numpy()).all()
    # capacity and load bookkeeping
    assert stops["load_after"].between(0, capacity).all()
    assert tables["positions"]["load"].between(0, capacity).all()
    assert tables["legs"]["load"].between(0, capacity).all()
    # relocations never carry passengers
    reloc = stops[stops["kind"] == "relocate"]
    assert (reloc["load_after"] == 0).all() and (reloc["request_id"] == -1).all()
    assert (tables["legs"].loc[tables["legs"]["relocation"], "load"] == 0).all()
    # assignments: one per served request
    assert len(assign) == len(served) and set(assign["request_id"]) == set(served["request_id"])
    check_plan_order(tables)


def check_plan_order(tables: dict[str, pd.DataFrame]) -> None:
    """Replay assignments and served stops step by step: every served stop is the head of its plan."""
    stops, assign = tables["stops"], tables["assignments"]
    plans: dict[int, list[tuple[str, int]]] = {}
    steps = np.union1d(stops["t_step_s"].unique(), assign["t_s"].unique())
    stops_by_step = dict(tuple(stops.groupby("t_step_s", sort=False)))
    assign_by_step = dict(tuple(assign.groupby("t_s", sort=False)))
    for t in steps:
        for row in stops_by_step.get(t, stops.iloc[:0]).itertuples():
            if row.kind == "relocate":  # relocations are not in the assignment log
                continue
            plan = plans.get(row.vehicle, [])
            act = (str(row.kind), int(row.request_id))
            assert act in plan, f"vehicle {row.vehicle} served a stop it was never given: {act}"
            # SUMO may board a waiting passenger early; such stops are flagged, all others in order
            assert row.out_of_order or plan[0] == act, (t, row, plan[:3])
            plan.remove(act)
        for row in assign_by_step.get(t, assign.iloc[:0]).itertuples():
            plan = plans.setdefault(row.vehicle, [])
            plan.insert(row.pickup_pos, ("pickup", int(row.request_id)))
            plan.insert(row.dropoff_pos + 1, ("dropoff", int(row.request_id)))
    assert all(not p for p in plans.values()), "plans left unserved after the drain"
