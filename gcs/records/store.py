"""The mission store: a typed, batched, append-only writer over SQLite in WAL mode.

``journal_mode=WAL`` with ``synchronous=NORMAL``: a committed transaction survives the
writer process being killed (SIGKILL); after an OS crash or power loss the last commits may be
lost, never the database's integrity. Rows are inserted into an open transaction and committed
every ``commit_every_rows`` rows or ``commit_interval_s`` seconds (checked on each insert), and
on :meth:`MissionStore.commit`/``close`` — so a kill loses at most the last batch.

Thread safety: one :class:`MissionStore` per process and thread (sqlite3 connections refuse
use from another thread); call it from the loop's thread, or give a worker thread its own.
Readers (:mod:`gcs.records.reader`) open their own connections and may run concurrently, in
other threads or processes: WAL lets them read while the writer writes.
"""

from __future__ import annotations

import datetime as _dt
import json
import sqlite3
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from gcs.records.schema import schema_sql


def _json(value: Any) -> str:
    if isinstance(value, str):
        return value
    if isinstance(value, np.ndarray | np.generic):
        value = np.asarray(value).tolist()
    return json.dumps(value, allow_nan=True, default=lambda o: np.asarray(o).tolist())


def _array_json(a: ArrayLike) -> str:
    return json.dumps(np.asarray(a, dtype=float).tolist())


def connect(path: str | Path, readonly: bool = False) -> sqlite3.Connection:
    """A connection with the store's pragmas (WAL, synchronous=NORMAL, foreign keys)."""
    if readonly:
        conn = sqlite3.connect(f"file:{Path(path)}?mode=ro", uri=True)
    else:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        conn = sqlite3.connect(str(path), isolation_level=None)
        conn.execute("PRAGMA journal_mode=WAL")
        conn.execute("PRAGMA synchronous=NORMAL")
    conn.execute("PRAGMA foreign_keys=ON")
    conn.execute("PRAGMA busy_timeout=5000")
    return conn


class MissionStore:
    """Append rows for missions; batches inserts and commits them periodically."""

    def __init__(self, path: str | Path, *, commit_every_rows: int = 500,
                 commit_interval_s: float = 0.5) -> None:
        self.path = Path(path)
        self._conn = connect(self.path)
        self._conn.executescript(schema_sql())
        # columns added since: a store written before them gets them (NULL in its old rows)
        for table, column in (("radar_returns", "status"), ("formation", "mode")):
            columns = {r[1] for r in self._conn.execute(f"PRAGMA table_info({table})")}
            if column not in columns:
                self._conn.execute(f"ALTER TABLE {table} ADD COLUMN {column} TEXT")
        self.commit_every_rows = commit_every_rows
        self.commit_interval_s = commit_interval_s
        self._pending = 0
        self._last_commit_s = time.monotonic()
        self.rows_written = 0

    # -- transaction handling ---------------------------------------------------------------
    def _insert(self, sql: str, values: Sequence[Any]) -> int:
        if not self._conn.in_transaction:
            self._conn.execute("BEGIN")
        cur = self._conn.execute(sql, values)
        self._pending += 1
        self.rows_written += 1
        if (self._pending >= self.commit_every_rows
                or time.monotonic() - self._last_commit_s >= self.commit_interval_s):
            self.commit()
        return int(cur.lastrowid or 0)

    def commit(self) -> None:
        """Make every pending row durable (against a killed process)."""
        if self._conn.in_transaction:
            self._conn.execute("COMMIT")
        self._pending = 0
        self._last_commit_s = time.monotonic()

    def close(self) -> None:
        self.commit()
        self._conn.close()

    def __enter__(self) -> MissionStore:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    @property
    def journal_mode(self) -> str:
        return str(self._conn.execute("PRAGMA journal_mode").fetchone()[0])

    # -- missions ---------------------------------------------------------------------------
    def create_mission(self, scenario_name: str, scenario: Mapping[str, Any] | str,
                       created_utc: str | None = None) -> int:
        """A new mission row (committed at once); returns its id."""
        created = created_utc or _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
        mission_id = self._insert(
            "INSERT INTO missions (scenario_name, scenario_json, created_utc) VALUES (?, ?, ?)",
            (scenario_name, _json(scenario), created))
        self.commit()
        return mission_id

    def set_state(self, mission_id: int, t_s: float, state: str,
                  detail: Any | None = None) -> None:
        """Append a state change (``"created"``, ``"running"``, ``"done"``, …); committed."""
        self._insert("INSERT INTO mission_states VALUES (?, ?, ?, ?)",
                     (mission_id, t_s, state, None if detail is None else _json(detail)))
        self.commit()

    # -- rows -------------------------------------------------------------------------------
    def insert_estimate(self, mission_id: int, t_s: float, subject: str, mean: ArrayLike,
                        covariance: ArrayLike) -> None:
        """A belief: ``subject`` ``"target"`` or ``"uav<sysid>"``, mean [n], covariance [n, n]."""
        m = np.asarray(mean, dtype=float)
        self._insert("INSERT INTO estimates VALUES (?, ?, ?, ?, ?, ?, ?)",
                     (mission_id, t_s, subject, float(m[0]), float(m[1]), _array_json(m),
                      _array_json(covariance)))

    def insert_formation(self, mission_id: int, t_s: float, alpha_rad: float, range_m: float,
                         rotation_rad: float, fim_logdet: float | None, feasible: bool,
                         mode: str | None = None) -> None:
        """The formation flown: ``(α, R, δ)`` of an abeam one (``mode`` ``optimise`` or
        ``fixed``), or an orbit's spacing, radius and first phase (``standoff``, ``search``)."""
        self._insert("INSERT INTO formation VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                     (mission_id, t_s, alpha_rad, range_m, rotation_rad, fim_logdet,
                      int(feasible), mode))

    def insert_reference(self, mission_id: int, t_s: float, vehicle_id: int,
                         state: ArrayLike) -> None:
        """A UAV's reference state s̄ [5] (ENU)."""
        self._insert("INSERT INTO reference_states VALUES (?, ?, ?, ?)",
                     (mission_id, t_s, vehicle_id, _array_json(state)))

    def insert_command(self, mission_id: int, t_s: float, vehicle_id: int,
                       u: ArrayLike) -> None:
        """The input applied to a UAV, ``u = [V, φ̇, β̇]``."""
        self._insert("INSERT INTO commands VALUES (?, ?, ?, ?)",
                     (mission_id, t_s, vehicle_id, _array_json(u)))

    def insert_link_figures(self, mission_id: int, t_s: float, vehicle_id: int, *,
                            heartbeat_age_s: float | None, packets_received: int,
                            packets_lost: int, loss_fraction: float, rtt_s: float | None,
                            rejected_frames: int, conflicts: int) -> None:
        """One vehicle's link health (``gcs.links.LinkHealth`` fields)."""
        self._insert("INSERT INTO link_figures VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                     (mission_id, t_s, vehicle_id, heartbeat_age_s, packets_received,
                      packets_lost, loss_fraction, rtt_s, rejected_frames, conflicts))

    def insert_link_health(self, mission_id: int, vehicle_id: int, health: Any,
                           t_s: float | None = None) -> None:
        """Convenience for a ``gcs.links.LinkHealth`` object."""
        self.insert_link_figures(
            mission_id, health.t_s if t_s is None else t_s, vehicle_id,
            heartbeat_age_s=health.heartbeat_age_s, packets_received=health.packets_received,
            packets_lost=health.packets_lost, loss_fraction=health.loss_fraction,
            rtt_s=health.rtt_s, rejected_frames=health.rejected_frames,
            conflicts=health.conflicts)

    def insert_solve_time(self, mission_id: int, t_s: float, solver: str, duration_s: float,
                          vehicle_id: int | None = None, iterations: int | None = None,
                          converged: bool | None = None) -> None:
        self._insert("INSERT INTO solve_times VALUES (?, ?, ?, ?, ?, ?, ?)",
                     (mission_id, t_s, solver, vehicle_id, duration_s, iterations,
                      None if converged is None else int(converged)))

    def insert_radar(self, mission_id: int, t_s: float, vehicle_id: int, z: ArrayLike,
                     variances: ArrayLike, status: str | None = None) -> None:
        """One radar return as the station received it: mission time of the measurement,
        ``z = [range_m, azimuth_rad, elevation_rad]`` in the UAV's body frame, its
        variances, and what the station did with it (``gcs.fusion.RADAR_VERDICTS``: used,
        used_late, gated, stale, no_pose, not_member), so that a mission can be replayed
        through another filter (:func:`gcs.records.reader.radar_returns`)."""
        r, az, el = (float(x) for x in np.asarray(z, float))
        vr, vaz, vel = (float(x) for x in np.asarray(variances, float))
        self._insert("INSERT INTO radar_returns VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                     (mission_id, t_s, vehicle_id, r, az, el, vr, vaz, vel, status))

    def insert_event(self, mission_id: int, t_s: float, kind: str,
                     detail: Any | None = None) -> None:
        self._insert("INSERT INTO events VALUES (?, ?, ?, ?)",
                     (mission_id, t_s, kind, None if detail is None else _json(detail)))

    def insert_truth_target(self, mission_id: int, t_s: float, state: ArrayLike,
                            target_id: int = 0) -> None:
        """Simulator truth of the target (evaluation only; the estimator never reads it)."""
        self._insert("INSERT INTO truth_target VALUES (?, ?, ?, ?)",
                     (mission_id, t_s, target_id, _array_json(state)))

    def insert_truth_uav(self, mission_id: int, t_s: float, vehicle_id: int,
                         state: ArrayLike) -> None:
        """Simulator truth of a UAV (evaluation only)."""
        self._insert("INSERT INTO truth_uav VALUES (?, ?, ?, ?)",
                     (mission_id, t_s, vehicle_id, _array_json(state)))
