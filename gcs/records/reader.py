"""Reading the mission store: the latest state of a mission (to resume), and truth apart.

:func:`latest_state` gives what a restarted GCS needs to carry on — the mission, its last state,
the last estimate per subject, the last formation, and the last reference and command per
vehicle — and never reads the truth tables. :func:`truth_rows` is for evaluation tools only.
Opens its own read-only connection; safe next to a running writer (WAL).
"""

from __future__ import annotations

import json
import sqlite3
from contextlib import closing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gcs.records.store import connect


@dataclass(frozen=True)
class Estimate:
    t_s: float
    mean: np.ndarray
    covariance: np.ndarray


@dataclass(frozen=True)
class MissionSnapshot:
    """The last recorded state of one mission (no truth in it)."""

    mission_id: int
    scenario_name: str
    scenario: Any
    created_utc: str
    state: str | None
    state_t_s: float | None
    last_t_s: float | None
    estimates: dict[str, Estimate] = field(default_factory=dict)
    formation: dict[str, Any] | None = None
    references: dict[int, tuple[float, np.ndarray]] = field(default_factory=dict)
    commands: dict[int, tuple[float, np.ndarray]] = field(default_factory=dict)


def _open(path: str | Path) -> sqlite3.Connection:
    conn = connect(path, readonly=True)
    conn.row_factory = sqlite3.Row
    return conn


def list_missions(path: str | Path) -> list[dict[str, Any]]:
    """Every mission: id, scenario name, created time, latest state."""
    with closing(_open(path)) as conn:
        rows = conn.execute(
            "SELECT m.id, m.scenario_name, m.created_utc, "
            "(SELECT state FROM mission_states s WHERE s.mission_id = m.id "
            " ORDER BY s.rowid DESC LIMIT 1) AS state FROM missions m ORDER BY m.id").fetchall()
    return [dict(r) for r in rows]


def latest_mission_id(path: str | Path) -> int | None:
    """The most recently created mission, or None."""
    with closing(_open(path)) as conn:
        row = conn.execute("SELECT MAX(id) FROM missions").fetchone()
    return None if row[0] is None else int(row[0])


def _last_per(conn: sqlite3.Connection, table: str, key: str, mission_id: int) -> list[Any]:
    return conn.execute(
        f"SELECT * FROM {table} WHERE rowid IN (SELECT MAX(rowid) FROM {table} "
        f"WHERE mission_id = ? GROUP BY {key})", (mission_id,)).fetchall()


def latest_state(path: str | Path, mission_id: int | None = None) -> MissionSnapshot:
    """The latest state of ``mission_id`` (default: the latest mission)."""
    mid = latest_mission_id(path) if mission_id is None else mission_id
    if mid is None:
        raise LookupError(f"{path}: no mission recorded")
    with closing(_open(path)) as conn:
        m = conn.execute("SELECT * FROM missions WHERE id = ?", (mid,)).fetchone()
        if m is None:
            raise LookupError(f"{path}: no mission {mid}")
        st = conn.execute("SELECT state, t_s FROM mission_states WHERE mission_id = ? "
                          "ORDER BY rowid DESC LIMIT 1", (mid,)).fetchone()
        estimates = {
            r["subject"]: Estimate(r["t_s"], np.array(json.loads(r["mean_json"])),
                                   np.array(json.loads(r["covariance_json"])))
            for r in _last_per(conn, "estimates", "subject", mid)}
        f = conn.execute("SELECT * FROM formation WHERE mission_id = ? ORDER BY rowid DESC "
                         "LIMIT 1", (mid,)).fetchone()
        refs = {r["vehicle_id"]: (r["t_s"], np.array(json.loads(r["state_json"])))
                for r in _last_per(conn, "reference_states", "vehicle_id", mid)}
        cmds = {r["vehicle_id"]: (r["t_s"], np.array(json.loads(r["input_json"])))
                for r in _last_per(conn, "commands", "vehicle_id", mid)}
        last = [e.t_s for e in estimates.values()] + [t for t, _ in cmds.values()]
        formation = None
        if f is not None:
            formation = {k: f[k] for k in f.keys() if k != "mission_id"}
            formation["feasible"] = bool(formation["feasible"])
        return MissionSnapshot(
            mission_id=mid, scenario_name=m["scenario_name"],
            scenario=json.loads(m["scenario_json"]), created_utc=m["created_utc"],
            state=None if st is None else st["state"], state_t_s=None if st is None else st["t_s"],
            last_t_s=max(last) if last else None, estimates=estimates, formation=formation,
            references=refs, commands=cmds)


def rows(path: str | Path, table: str, mission_id: int) -> list[dict[str, Any]]:
    """Every row of a non-truth ``table`` for a mission, in insertion order (analysis)."""
    if table.startswith("truth_"):
        raise ValueError("truth tables are read with truth_rows(), by evaluation code only")
    return _rows(path, table, mission_id)


def truth_rows(path: str | Path, table: str, mission_id: int) -> list[dict[str, Any]]:
    """Rows of ``truth_target`` or ``truth_uav`` — for evaluation, never for estimation."""
    if table not in ("truth_target", "truth_uav"):
        raise ValueError(f"{table} is not a truth table")
    return _rows(path, table, mission_id)


def _rows(path: str | Path, table: str, mission_id: int) -> list[dict[str, Any]]:
    from gcs.records.schema import TABLES

    if table not in TABLES:
        raise ValueError(f"unknown table {table!r}")
    with closing(_open(path)) as conn:
        return [dict(r) for r in conn.execute(
            f"SELECT * FROM {table} WHERE mission_id = ? ORDER BY rowid", (mission_id,))]


@dataclass(frozen=True)
class RadarReturns:
    """A mission's radar returns, in the order the station decided on them: ``N`` rows of
    mission time ``t_s [N]``, MAVLink ``vehicle_id [N]``, ``z [N, 3]`` (range m, azimuth rad,
    elevation rad, the UAV's body frame), their ``variances [N, 3]`` and ``status [N]``
    (``gcs.fusion.RADAR_VERDICTS``; empty for a store written before statuses existed)."""

    t_s: np.ndarray
    vehicle_id: np.ndarray
    z: np.ndarray
    variances: np.ndarray
    status: np.ndarray

    def __len__(self) -> int:
        return len(self.t_s)

    def where(self, *statuses: str) -> RadarReturns:
        """The rows with one of ``statuses`` (e.g. ``"used", "used_late"``)."""
        keep = np.isin(self.status, statuses)
        return RadarReturns(self.t_s[keep], self.vehicle_id[keep], self.z[keep],
                            self.variances[keep], self.status[keep])


def radar_returns(path: str | Path, mission_id: int) -> RadarReturns:
    """A mission's ``radar_returns`` as arrays (replay them through another filter)."""
    with closing(_open(path)) as conn:
        got = conn.execute(
            "SELECT t_s, vehicle_id, range_m, azimuth_rad, elevation_rad, range_var_m2, "
            "azimuth_var_rad2, elevation_var_rad2, status FROM radar_returns "
            "WHERE mission_id = ? ORDER BY rowid", (mission_id,)).fetchall()
    if not got:
        empty = np.zeros((0, 3))
        return RadarReturns(np.zeros(0), np.zeros(0, int), empty, empty.copy(),
                            np.zeros(0, dtype="<U10"))
    t = np.array([r[0] for r in got], float)
    vid = np.array([r[1] for r in got], int)
    z = np.array([r[2:5] for r in got], float)
    var = np.array([[np.nan if v is None else v for v in r[5:8]] for r in got], float)
    status = np.array([r[8] or "" for r in got], dtype="<U10")
    return RadarReturns(t, vid, z, var, status)
