"""Fleet and request state as flat arrays, the form the compiled kernels read and write.

A vehicle's position is the node it is at or will reach next (``pos_node``) and the time it is
there and free to leave (``pos_time``); plans start from that node, so a vehicle between two nodes
is never re-routed mid-link. Its remaining stops are row ``v`` of the ``stop_*`` matrices, the
first ``n_stops[v]`` entries in visiting order. A stop refers to a request by its row in the
:class:`RequestBook`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from ridepool_sumo.core.params import ServiceParams

PICKUP, DROPOFF, RELOCATE = 0, 1, 2
STOP_KINDS = {PICKUP: "pickup", DROPOFF: "dropoff", RELOCATE: "relocate"}

# request lifecycle
UNSEEN, PENDING, ASSIGNED, ONBOARD, SERVED, REJECTED = 0, 1, 2, 3, 4, 5
REQUEST_STATES = {
    UNSEEN: "unseen",
    PENDING: "pending",
    ASSIGNED: "assigned",
    ONBOARD: "onboard",
    SERVED: "served",
    REJECTED: "rejected",
}


@dataclass(eq=False)
class FleetState:
    capacity: np.ndarray  # int32 (V,)
    pos_node: np.ndarray  # int32 (V,)
    pos_time: np.ndarray  # float64 (V,)
    dwell_node: np.ndarray  # int32 (V,) node where the vehicle stands after serving a stop, else -1
    drive_clock_s: np.ndarray  # float64 (V,) departure of the drive under way (its hour's link times hold), NaN if none
    load: np.ndarray  # int32 (V,) passengers on board
    n_stops: np.ndarray  # int32 (V,)
    stop_node: np.ndarray  # int32 (V, S)
    stop_kind: np.ndarray  # int8 (V, S)
    stop_req: np.ndarray  # int64 (V, S) request row

    @classmethod
    def create(cls, initial_nodes: np.ndarray, capacity: int, start_time: float, max_stops: int = 16) -> FleetState:
        v = len(initial_nodes)
        return cls(
            capacity=np.full(v, capacity, dtype=np.int32),
            pos_node=np.asarray(initial_nodes, dtype=np.int32).copy(),
            pos_time=np.full(v, float(start_time)),
            dwell_node=np.full(v, -1, dtype=np.int32),
            drive_clock_s=np.full(v, np.nan),
            load=np.zeros(v, dtype=np.int32),
            n_stops=np.zeros(v, dtype=np.int32),
            stop_node=np.full((v, max_stops), -1, dtype=np.int32),
            stop_kind=np.full((v, max_stops), -1, dtype=np.int8),
            stop_req=np.full((v, max_stops), -1, dtype=np.int64),
        )

    @property
    def n_vehicles(self) -> int:
        return len(self.pos_node)

    @property
    def max_stops(self) -> int:
        return self.stop_node.shape[1]

    def ensure_room(self, extra: int) -> None:
        """Grow the stop matrices when some route could not take ``extra`` more stops."""
        need = int(self.n_stops.max(initial=0)) + extra
        if need <= self.max_stops:
            return
        width = max(need, 2 * self.max_stops)
        for name, fill in (("stop_node", -1), ("stop_kind", -1), ("stop_req", -1)):
            old = getattr(self, name)
            new = np.full((old.shape[0], width), fill, dtype=old.dtype)
            new[:, : old.shape[1]] = old
            setattr(self, name, new)

    def stops_of(self, v: int) -> list[tuple[int, int, int]]:
        """(node, kind, request row) of vehicle ``v``'s remaining stops, for inspection and tests."""
        n = int(self.n_stops[v])
        return list(zip(self.stop_node[v, :n].tolist(), self.stop_kind[v, :n].tolist(), self.stop_req[v, :n].tolist()))


@dataclass(eq=False)
class RequestBook:
    """Per-request arrays: the demand plus everything that happens to each request."""

    request_id: np.ndarray  # int64
    t_submit: np.ndarray  # float64
    origin: np.ndarray  # int32 node
    dest: np.ndarray  # int32 node
    origin_zone: np.ndarray  # int16
    dest_zone: np.ndarray  # int16
    direct_s: np.ndarray  # float64 shortest travel time origin -> destination
    latest_pickup: np.ndarray  # float64
    latest_dropoff: np.ndarray  # float64
    state: np.ndarray  # int8
    vehicle: np.ndarray  # int32, -1 if never assigned
    t_assign: np.ndarray  # float64, NaN if never
    t_pickup: np.ndarray
    t_dropoff: np.ndarray
    t_reject: np.ndarray

    @classmethod
    def from_requests(cls, requests: pd.DataFrame, time_s: np.ndarray, params: ServiceParams) -> RequestBook:
        """The requests with their deadlines from the direct times ``time_s[origin, dest]``
        (the controller sets them anew at submission, see :meth:`set_deadlines`)."""
        origin = requests["origin_node"].to_numpy(np.int32)
        dest = requests["dest_node"].to_numpy(np.int32)
        t_submit = requests["t_submit_s"].to_numpy(np.float64)
        direct = time_s[origin, dest].astype(np.float64)
        n = len(requests)
        nan = lambda: np.full(n, np.nan)  # noqa: E731
        return cls(
            request_id=requests["request_id"].to_numpy(np.int64),
            t_submit=t_submit,
            origin=origin,
            dest=dest,
            origin_zone=requests["origin_zone"].to_numpy(np.int16),
            dest_zone=requests["dest_zone"].to_numpy(np.int16),
            direct_s=direct,
            latest_pickup=params.latest_pickup(t_submit),
            latest_dropoff=params.latest_dropoff(t_submit, direct),
            state=np.zeros(n, dtype=np.int8),
            vehicle=np.full(n, -1, dtype=np.int32),
            t_assign=nan(),
            t_pickup=nan(),
            t_dropoff=nan(),
            t_reject=nan(),
        )

    def set_deadlines(self, rows: np.ndarray, direct_s: np.ndarray, params: ServiceParams) -> None:
        """Direct ride times known at submission (the planner's time model then) and the latest
        drop-off that follows from them."""
        self.direct_s[rows] = direct_s
        self.latest_dropoff[rows] = params.latest_dropoff(self.t_submit[rows], direct_s)

    def __len__(self) -> int:
        return len(self.request_id)
