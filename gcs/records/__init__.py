"""What the ground station records: a ``.tlog`` of every MAVLink packet and the mission store.

- :mod:`~gcs.records.tlog`: :class:`TlogWriter` (a packet sink for ``GcsLink``), readable by
  pymavlink/mavlogdump/MAVProxy.
- :mod:`~gcs.records.schema`, :mod:`~gcs.records.store`: the append-only SQLite store (WAL),
  :class:`MissionStore` with typed ``insert_*`` methods.
- :mod:`~gcs.records.reader`: :func:`latest_state` to resume a mission; :func:`radar_returns`
  as arrays, to replay a mission through another filter; truth read apart.
"""

from gcs.records.reader import (
    Estimate,
    MissionSnapshot,
    RadarReturns,
    latest_mission_id,
    latest_state,
    list_missions,
    radar_returns,
    rows,
    truth_rows,
)
from gcs.records.store import MissionStore
from gcs.records.tlog import TlogWriter, read_tlog_records

__all__ = [
    "Estimate", "MissionSnapshot", "MissionStore", "RadarReturns", "TlogWriter",
    "latest_mission_id", "latest_state", "list_missions", "radar_returns", "read_tlog_records",
    "rows", "truth_rows",
]
