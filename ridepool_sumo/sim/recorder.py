"""Collects the event stream of a run; the tables it produces are the single source of truth.

Tables (all times in seconds after local midnight):

- ``requests``: one row per request of the window with its fate (status, vehicle, submit / assign /
  pickup / drop-off / reject times, latest pickup and drop-off, direct time).
- ``stops``: every served stop in the order served (vehicle, time, node, kind, request, load after,
  and the controller step whose advance reported it).
- ``assignments``: every matching decision (time, request, vehicle, insertion positions, cost
  before/after, final scheduled stop before/after, number of candidates).
- ``legs``: every drive between two consecutive stops of a vehicle (depart, arrive, nodes, load,
  metres) -- vehicle minutes and kilometres, loaded and empty, are sums over it.
- ``positions``: every vehicle every step (node it is at or reaches next, its zone, load, stops).
- ``relocations``: every rebalancing order (time, vehicle, from and target node and zone, reason).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ridepool_sumo.core.choice_rules import NM_RL_RECORD
from ridepool_sumo.core.insertion import Candidates
from ridepool_sumo.core.match_step import TAKEN, StepMatches
from ridepool_sumo.core.state import REQUEST_STATES, STOP_KINDS, FleetState, RequestBook
from ridepool_sumo.sim.backend import StepReport


def is_multiple(x: float, period: float) -> bool:
    """Whether time ``x`` falls on the grid of ``period`` (up to float noise)."""
    phase = x / period
    return abs(phase - round(phase)) < 1e-9


EVENT_TABLES = ("requests", "stops", "assignments", "legs", "positions", "relocations")


class EventRecorder:
    def __init__(self, node_zone: np.ndarray, positions_period_s: float = 30.0):
        self.node_zone = node_zone
        self.positions_period_s = positions_period_s
        self._stops: list[StepReport] = []
        self._stop_steps: list[np.ndarray] = []
        self._assign: list[tuple] = []
        self._assign_extra: list[dict] = []
        self._reloc: list[tuple] = []
        self._pos_t: list[float] = []
        self._pos: list[tuple[np.ndarray, ...]] = []

    def step(self, t: float, report: StepReport) -> None:
        """Book what the backend reported while advancing to controller time ``t``."""
        if len(report.stop_vehicle) or len(report.leg_vehicle):
            self._stops.append(report)
            self._stop_steps.append(np.full(len(report.stop_vehicle), t))

    def assignment(self, t: float, r: int, cand: Candidates, k: int, extra: dict | None = None) -> None:
        """One matching decision; ``extra`` holds policy-specific columns (same keys every call)."""
        if extra:
            self._assign_extra.append(extra)
        self._assign.append(
            (
                t,
                r,
                int(cand.vehicle[k]),
                int(cand.pickup_pos[k]),
                int(cand.dropoff_pos[k]),
                float(cand.cost_before[k]),
                float(cand.cost_after[k]),
                int(cand.end_node_before[k]),
                float(cand.end_time_before[k]),
                int(cand.end_node_after[k]),
                float(cand.end_time_after[k]),
                len(cand),
            )
        )

    def assignments(self, t: float, m: StepMatches, with_record: bool) -> None:
        """A step's decisions by the compiled loop: the rows :meth:`assignment` books, in order
        (``with_record``: and NM-RL's decision record)."""
        taken = m.outcome == TAKEN
        n = int(taken.sum())
        if with_record:
            self._assign_extra.extend(dict(zip(NM_RL_RECORD, row)) for row in m.record[:, taken].T.tolist())
        self._assign.extend(
            zip(
                [t] * n,
                m.pending[taken].tolist(),
                m.vehicle[taken].tolist(),
                m.pickup_pos[taken].tolist(),
                m.dropoff_pos[taken].tolist(),
                m.cost_before[taken].tolist(),
                m.cost_after[taken].tolist(),
                m.end_node_before[taken].tolist(),
                m.end_time_before[taken].tolist(),
                m.end_node_after[taken].tolist(),
                m.end_time_after[taken].tolist(),
                m.candidates[taken].tolist(),
            )
        )

    def relocation(self, t: float, vehicle: int, from_node: int, to_node: int, reason: str) -> None:
        self._reloc.append((t, vehicle, from_node, to_node, reason))

    def snapshot(self, t: float, fleet: FleetState) -> None:
        if not is_multiple(t, self.positions_period_s):
            return
        self._pos_t.append(t)
        self._pos.append((fleet.pos_node.copy(), fleet.load.astype(np.int8), fleet.n_stops.astype(np.int16)))

    # -- tables ---------------------------------------------------------------------------------
    def tables(self, book: RequestBook, rows: np.ndarray) -> dict[str, pd.DataFrame]:
        return {
            "requests": self._requests(book, rows),
            "stops": self._stop_table(book),
            "assignments": self._assignment_table(book),
            "legs": self._leg_table(),
            "positions": self._position_table(),
            "relocations": self._relocation_table(),
        }

    def _relocation_table(self) -> pd.DataFrame:
        df = pd.DataFrame(self._reloc, columns=["t_s", "vehicle", "from_node", "to_node", "reason"])
        df = df.astype(
            {"t_s": np.float64, "vehicle": np.int32, "from_node": np.int32, "to_node": np.int32, "reason": str}
        )
        df["from_zone"] = self.node_zone[df["from_node"].to_numpy()].astype(np.int16)
        df["to_zone"] = self.node_zone[df["to_node"].to_numpy()].astype(np.int16)
        return df

    @staticmethod
    def _requests(book: RequestBook, rows: np.ndarray) -> pd.DataFrame:
        return pd.DataFrame(
            {
                "request_id": book.request_id[rows],
                "t_submit_s": book.t_submit[rows],
                "origin_node": book.origin[rows],
                "dest_node": book.dest[rows],
                "origin_zone": book.origin_zone[rows],
                "dest_zone": book.dest_zone[rows],
                "direct_s": book.direct_s[rows],
                "latest_pickup_s": book.latest_pickup[rows],
                "latest_dropoff_s": book.latest_dropoff[rows],
                "status": pd.Categorical.from_codes(book.state[rows], categories=list(REQUEST_STATES.values())),
                "vehicle": book.vehicle[rows],
                "t_assign_s": book.t_assign[rows],
                "t_pickup_s": book.t_pickup[rows],
                "t_dropoff_s": book.t_dropoff[rows],
                "t_reject_s": book.t_reject[rows],
            }
        )

    def _cat(self, name: str, dtype) -> np.ndarray:
        parts = [getattr(rep, name) for rep in self._stops]
        return np.concatenate(parts).astype(dtype) if parts else np.zeros(0, dtype)

    def _stop_table(self, book: RequestBook) -> pd.DataFrame:
        req_row = self._cat("stop_request", np.int64)
        request_id = np.where(req_row >= 0, book.request_id[np.maximum(req_row, 0)], -1)
        kind = self._cat("stop_kind", np.int8)
        return pd.DataFrame(
            {
                "vehicle": self._cat("stop_vehicle", np.int32),
                "t_s": self._cat("stop_time", np.float64),
                "node": self._cat("stop_node", np.int32),
                "kind": pd.Categorical.from_codes(kind, categories=list(STOP_KINDS.values())),
                "request_id": request_id,
                "load_after": self._cat("stop_load", np.int16),
                "out_of_order": self._cat("stop_out_of_order", bool),
                "t_step_s": np.concatenate(self._stop_steps) if self._stop_steps else np.zeros(0),
            }
        )

    def _leg_table(self) -> pd.DataFrame:
        return pd.DataFrame(
            {
                "vehicle": self._cat("leg_vehicle", np.int32),
                "t_depart_s": self._cat("leg_t_depart", np.float64),
                "t_arrive_s": self._cat("leg_t_arrive", np.float64),
                "from_node": self._cat("leg_from", np.int32),
                "to_node": self._cat("leg_to", np.int32),
                "load": self._cat("leg_load", np.int16),
                "dist_m": self._cat("leg_dist_m", np.float64),
                "relocation": self._cat("leg_relocation", bool),
            }
        ).sort_values(
            ["t_depart_s", "t_arrive_s"], kind="stable", ignore_index=True
        )  # a step may report a cut-short leg after its successor

    def _assignment_table(self, book: RequestBook) -> pd.DataFrame:
        cols = [
            "t_s",
            "request_row",
            "vehicle",
            "pickup_pos",
            "dropoff_pos",
            "cost_before",
            "cost_after",
            "end_node_before",
            "end_time_before_s",
            "end_node_after",
            "end_time_after_s",
            "n_candidates",
        ]
        df = pd.DataFrame(self._assign, columns=cols)
        if self._assign_extra:
            df = pd.concat([df, pd.DataFrame(self._assign_extra)], axis=1)
        df.insert(
            1,
            "request_id",
            book.request_id[df.pop("request_row").to_numpy(np.int64)] if len(df) else np.zeros(0, np.int64),
        )
        return df.astype(
            {"vehicle": np.int32, "pickup_pos": np.int16, "dropoff_pos": np.int16, "n_candidates": np.int32}
        )

    def _position_table(self) -> pd.DataFrame:
        n_v = len(self._pos[0][0]) if self._pos else 0
        t = np.repeat(np.asarray(self._pos_t), n_v)
        node = np.concatenate([p[0] for p in self._pos]) if self._pos else np.zeros(0, np.int32)
        return pd.DataFrame(
            {
                "t_s": t,
                "vehicle": np.tile(np.arange(n_v, dtype=np.int32), len(self._pos)),
                "node": node,
                "zone": self.node_zone[node].astype(np.int16),
                "load": np.concatenate([p[1] for p in self._pos]) if self._pos else np.zeros(0, np.int8),
                "n_stops": np.concatenate([p[2] for p in self._pos]) if self._pos else np.zeros(0, np.int16),
            }
        )
