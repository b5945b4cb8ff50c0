"""What the ground station records: a ``.tlog`` of every MAVLink packet and the mission store.

- :mod:`~gcs.records.tlog`: :class:`TlogWriter` (a packet sink for ``GcsLink``), readable by
  pymavlink/mavlogdump/MAVProxy.
- :mod:`~gcs.records.schema`, :mod:`~gcs.records.store`: the append-only SQLite store (WAL),
  :class:`MissionStore` with typed ``insert_*`` methods.
- :mod:`~gcs.records.reader`: :func:`latest_state` to resume a mission; truth read apart.
"""

from gcs.records.reader import (
    Estimate,
    MissionSnapshot,
    latest_mission_id,
    latest_state,
    list_missions,
    rows,
    truth_rows,
)
from gcs.records.store import MissionStore
from gcs.records.tlog import TlogWriter, read_tlog_records

__all__ = [
    "Estimate", "MissionSnapshot", "MissionStore", "TlogWriter", "latest_mission_id",
    "latest_state", "list_missions", "read_tlog_records", "rows", "truth_rows",
]
