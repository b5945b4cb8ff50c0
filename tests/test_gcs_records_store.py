"""The mission store: WAL, append-only, resume from the latest state (SIGKILL:
test_gcs_records_crash)."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import numpy as np
import pytest

from gcs.links.health import LinkHealth
from gcs.records import MissionStore, latest_state, list_missions, rows, truth_rows
from gcs.records.schema import TABLES

pytestmark = pytest.mark.unit


def _fill(store: MissionStore) -> int:
    mid = store.create_mission("paper", {"uavs": 3, "dt_s": 0.1})
    store.set_state(mid, 0.0, "running")
    for k in range(10):
        t = 0.1 * k
        store.insert_estimate(mid, t, "target", [k, 2 * k, 0, 5, 0], np.eye(5) * (k + 1))
        store.insert_estimate(mid, t, "uav1", [0, 0, 300, 0, k], np.eye(5))
        store.insert_formation(mid, t, np.pi / 6, 100.0, 0.0, 12.5, True)
        for v in (1, 2):
            store.insert_reference(mid, t, v, [k, v, 300, 0, 0])
            store.insert_command(mid, t, v, [20.0, 0.0, 0.01 * k])
        store.insert_solve_time(mid, t, "cilqg", 0.004, vehicle_id=1, iterations=3,
                                converged=True)
        store.insert_truth_target(mid, t, [k + 0.5, 2 * k, 0])
        store.insert_truth_uav(mid, t, 1, [0, 0, 300, 0, 0])
        store.insert_radar(mid, t, 1, [300.0, 0.1, -1.2], [0.01, 3e-4, 3e-4])
    store.insert_link_health(mid, 1, LinkHealth(1.0, 0.2, 100, 2, 2 / 102, 0, 0.01, 0.01, 1, 0))
    store.insert_event(mid, 0.9, "vehicle_lost", {"vehicle": 2})
    return mid


def test_wal_and_latest_state(tmp_path: Path) -> None:
    path = tmp_path / "missions.sqlite"
    with MissionStore(path) as store:
        assert store.journal_mode == "wal"
        mid = _fill(store)
    snap = latest_state(path)
    assert snap.mission_id == mid and snap.state == "running"
    assert snap.scenario == {"uavs": 3, "dt_s": 0.1}
    assert snap.estimates["target"].mean == pytest.approx([9, 18, 0, 5, 0])
    assert snap.estimates["target"].covariance == pytest.approx(np.eye(5) * 10)
    assert snap.last_t_s == pytest.approx(0.9)
    assert snap.formation is not None and snap.formation["feasible"] is True
    assert snap.references[2][1] == pytest.approx([9, 2, 300, 0, 0])
    assert snap.commands[1][1] == pytest.approx([20.0, 0.0, 0.09])
    assert list_missions(path)[0]["state"] == "running"
    assert len(rows(path, "link_figures", mid)) == 1
    assert len(truth_rows(path, "truth_target", mid)) == 10
    with pytest.raises(ValueError):
        rows(path, "truth_uav", mid)
    conn = sqlite3.connect(path)
    assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    conn.close()


def test_tables_are_append_only(tmp_path: Path) -> None:
    path = tmp_path / "m.sqlite"
    with MissionStore(path) as store:
        _fill(store)
    conn = sqlite3.connect(path)
    try:
        for table in TABLES:
            with pytest.raises(sqlite3.IntegrityError, match="append-only"):
                conn.execute(f"DELETE FROM {table}")
        with pytest.raises(sqlite3.IntegrityError, match="append-only"):
            conn.execute("UPDATE mission_states SET state = 'done'")
    finally:
        conn.close()


def test_latest_state_errors(tmp_path: Path) -> None:
    path = tmp_path / "empty.sqlite"
    MissionStore(path).close()
    with pytest.raises(LookupError):
        latest_state(path)
    with pytest.raises(LookupError):
        latest_state(path, 42)


def test_radar_returns_are_stored(tmp_path: Path) -> None:
    path = tmp_path / "radar.sqlite"
    with MissionStore(path) as store:
        mid = store.create_mission("paper", {"uavs": 3})
        store.insert_radar(mid, 1.25, 2, [310.0, 0.1, -1.2], [0.01, 3e-4, 3e-4])
    (row,) = rows(path, "radar_returns", mid)
    assert (row["t_s"], row["vehicle_id"], row["range_m"]) == (1.25, 2, 310.0)
    assert row["elevation_var_rad2"] == 3e-4 and row["status"] is None


def test_radar_returns_keep_their_verdict_and_read_as_arrays(tmp_path: Path) -> None:
    """Issue 18: the returns with what the station did with each (used, gated, stale, …),
    and a documented reader that gives them as arrays."""
    from gcs.records import radar_returns

    path = tmp_path / "radar.sqlite"
    with MissionStore(path) as store:
        mid = store.create_mission("paper", {"uavs": 3})
        store.insert_radar(mid, 1.0, 1, [300.0, 0.1, -1.0], [0.01, 3e-4, 3e-4], "used")
        store.insert_radar(mid, 1.0, 2, [900.0, 0.2, -0.3], [0.01, 3e-4, 3e-4], "gated")
        store.insert_radar(mid, 1.1, 3, [310.0, 0.0, -1.1], [0.01, 3e-4, 3e-4], "used_late")
    r = radar_returns(path, mid)
    assert len(r) == 3 and r.z.shape == (3, 3) and r.variances.shape == (3, 3)
    assert list(r.status) == ["used", "gated", "used_late"]
    used = r.where("used", "used_late")
    assert list(used.vehicle_id) == [1, 3] and used.z[1, 0] == 310.0
    assert len(radar_returns(path, mid + 1)) == 0


def test_a_store_from_before_the_radar_status_is_upgraded(tmp_path: Path) -> None:
    import sqlite3

    path = tmp_path / "old.sqlite"
    with sqlite3.connect(path) as conn:  # the radar_returns table as commit d6ab86e made it
        conn.execute("CREATE TABLE radar_returns (mission_id INTEGER NOT NULL, t_s REAL NOT "
                     "NULL, vehicle_id INTEGER NOT NULL, range_m REAL NOT NULL, azimuth_rad "
                     "REAL NOT NULL, elevation_rad REAL NOT NULL, range_var_m2 REAL, "
                     "azimuth_var_rad2 REAL, elevation_var_rad2 REAL)")
    with MissionStore(path) as store:
        mid = store.create_mission("paper", {"uavs": 3})
        store.insert_radar(mid, 2.0, 1, [300.0, 0.1, -1.0], [0.01, 3e-4, 3e-4], "stale")
    (row,) = rows(path, "radar_returns", mid)
    assert row["status"] == "stale"


def test_the_formation_keeps_its_mode_and_an_older_store_is_upgraded(tmp_path: Path) -> None:
    """A restarted station resumes only an abeam formation (an orbit's row holds its spacing
    and radius): each row says which it was; a store from before the column reads NULL."""
    import sqlite3

    path = tmp_path / "m.sqlite"
    with MissionStore(path) as store:
        mid = store.create_mission("paper", {"uavs": 3})
        store.insert_formation(mid, 1.0, 0.4, 100.0, 0.0, 12.0, True, "optimise")
        store.insert_formation(mid, 2.0, 2.09, 80.0, 1.3, 11.0, True, "standoff")
    snap = latest_state(path)
    assert snap.formation is not None and snap.formation["mode"] == "standoff"
    assert [r["mode"] for r in rows(path, "formation", mid)] == ["optimise", "standoff"]

    old = tmp_path / "old.sqlite"
    with sqlite3.connect(old) as conn:  # the formation table before the mode column
        conn.execute("CREATE TABLE formation (mission_id INTEGER NOT NULL, t_s REAL NOT NULL, "
                     "alpha_rad REAL NOT NULL, range_m REAL NOT NULL, rotation_rad REAL NOT "
                     "NULL, fim_logdet REAL, feasible INTEGER NOT NULL)")
    with MissionStore(old) as store:
        mid = store.create_mission("paper", {"uavs": 3})
        store.insert_formation(mid, 1.0, 0.4, 100.0, 0.0, 12.0, True)
    (row,) = rows(old, "formation", mid)
    assert row["mode"] is None and row["alpha_rad"] == 0.4
