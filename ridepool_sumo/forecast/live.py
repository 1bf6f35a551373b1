"""The forecast's live measurement: SUMO's own edgeData of every vehicle (background cars and
taxis) over the last refresh period, read as SUMO writes it.

It is the same estimator the profile is learned with (:mod:`ridepool_sumo.forecast.profile`), so
the measurement and the profile it is shrunk towards compare like with like: the taxis' own
traversal times count junction passages and stop approaches that edgeData leaves out. SUMO flushes
each interval as it ends; the reader keeps its place in the file and parses only the intervals
written since its last read.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

from ridepool_sumo.sumo_io.outputs import EdgeInterval, edge_interval

LIVE_ATTRIBUTES = "sampledSeconds traveltime entered"
"""Only what the correction reads: the file of a day holds a few hundred intervals."""


def live_edgedata_xml(path: Path, begin_s: float, period_s: float) -> str:
    """The additional-file line that makes SUMO write the live edgeData."""
    return (
        f'    <edgeData id="live" file="{path}" begin="{begin_s}" period="{period_s:g}" '
        f'excludeEmpty="true" writeAttributes="{LIVE_ATTRIBUTES}"/>\n'
    )


class LiveEdgeData:
    """The newest complete interval of a live edgeData file SUMO is writing."""

    def __init__(self, path: Path, sumo_edge_ids: list[str]) -> None:
        self.path = Path(path)
        self._index = {e: k for k, e in enumerate(sumo_edge_ids)}
        self._offset = 0
        self.newest: EdgeInterval | None = None

    def read(self) -> EdgeInterval | None:
        """The newest interval written so far (None before the first)."""
        if not self.path.is_file():
            return self.newest
        with open(self.path, "rb") as f:
            f.seek(self._offset)
            text = f.read().decode()
        end = text.rfind("</interval>")
        if end < 0:
            return self.newest
        chunk = text[: end + len("</interval>")]
        self._offset += len(chunk.encode())
        start = chunk.find("<interval")
        for interval in ET.fromstring(f"<chunk>{chunk[start:]}</chunk>").iter("interval"):
            self.newest = edge_interval(interval, self._index)
        return self.newest
