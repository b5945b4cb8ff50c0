"""The mission store's SQLite schema: append-only tables, truth kept apart.

Every table is append-only (triggers refuse UPDATE and DELETE); a mission's *state* is the
latest row of ``mission_states``. Times ``t_s`` are mission time in seconds (the loop's clock);
``created_utc`` is the only wall-clock text, for people. Vectors and matrices are JSON arrays
(row-major) next to a few scalar columns for querying. ``truth_target`` and ``truth_uav`` hold
the simulator's truth for evaluation: the estimator never reads them (the reader's
``latest_state`` does not touch them).
"""

from __future__ import annotations

SCHEMA_VERSION = 1

TABLES: dict[str, str] = {
    "missions": """
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        scenario_name TEXT NOT NULL,
        scenario_json TEXT NOT NULL,
        created_utc TEXT NOT NULL""",
    "mission_states": """
        mission_id INTEGER NOT NULL REFERENCES missions(id),
        t_s REAL NOT NULL,
        state TEXT NOT NULL,
        detail_json TEXT""",
    "estimates": """
        mission_id INTEGER NOT NULL REFERENCES missions(id),
        t_s REAL NOT NULL,
        subject TEXT NOT NULL,
        x_m REAL, y_m REAL,
        mean_json TEXT NOT NULL,
        covariance_json TEXT NOT NULL""",
    "formation": """
        mission_id INTEGER NOT NULL REFERENCES missions(id),
        t_s REAL NOT NULL,
        alpha_rad REAL NOT NULL,
        range_m REAL NOT NULL,
        rotation_rad REAL NOT NULL,
        fim_logdet REAL,
        feasible INTEGER NOT NULL,
        mode TEXT""",
    "reference_states": """
        mission_id INTEGER NOT NULL REFERENCES missions(id),
        t_s REAL NOT NULL,
        vehicle_id INTEGER NOT NULL,
        state_json TEXT NOT NULL""",
    "commands": """
        mission_id INTEGER NOT NULL REFERENCES missions(id),
        t_s REAL NOT NULL,
        vehicle_id INTEGER NOT NULL,
        input_json TEXT NOT NULL""",
    "link_figures": """
        mission_id INTEGER NOT NULL REFERENCES missions(id),
        t_s REAL NOT NULL,
        vehicle_id INTEGER NOT NULL,
        heartbeat_age_s REAL,
        packets_received INTEGER NOT NULL,
        packets_lost INTEGER NOT NULL,
        loss_fraction REAL NOT NULL,
        rtt_s REAL,
        rejected_frames INTEGER NOT NULL,
        conflicts INTEGER NOT NULL""",
    "solve_times": """
        mission_id INTEGER NOT NULL REFERENCES missions(id),
        t_s REAL NOT NULL,
        solver TEXT NOT NULL,
        vehicle_id INTEGER,
        duration_s REAL NOT NULL,
        iterations INTEGER,
        converged INTEGER""",
    "radar_returns": """
        mission_id INTEGER NOT NULL REFERENCES missions(id),
        t_s REAL NOT NULL,
        vehicle_id INTEGER NOT NULL,
        range_m REAL NOT NULL,
        azimuth_rad REAL NOT NULL,
        elevation_rad REAL NOT NULL,
        range_var_m2 REAL,
        azimuth_var_rad2 REAL,
        elevation_var_rad2 REAL,
        status TEXT""",
    "events": """
        mission_id INTEGER NOT NULL REFERENCES missions(id),
        t_s REAL NOT NULL,
        kind TEXT NOT NULL,
        detail_json TEXT""",
    "truth_target": """
        mission_id INTEGER NOT NULL REFERENCES missions(id),
        t_s REAL NOT NULL,
        target_id INTEGER NOT NULL,
        state_json TEXT NOT NULL""",
    "truth_uav": """
        mission_id INTEGER NOT NULL REFERENCES missions(id),
        t_s REAL NOT NULL,
        vehicle_id INTEGER NOT NULL,
        state_json TEXT NOT NULL""",
}

INDEXED = [name for name in TABLES if name != "missions"]


def schema_sql() -> str:
    """CREATE statements (idempotent) for every table, its index and its append-only guards."""
    parts = []
    for name, columns in TABLES.items():
        parts.append(f"CREATE TABLE IF NOT EXISTS {name} ({columns});")
        if name in INDEXED:
            parts.append(f"CREATE INDEX IF NOT EXISTS {name}_mission_t "
                         f"ON {name} (mission_id, t_s);")
        for op in ("UPDATE", "DELETE"):
            parts.append(
                f"CREATE TRIGGER IF NOT EXISTS {name}_no_{op.lower()} BEFORE {op} ON {name} "
                f"BEGIN SELECT RAISE(ABORT, '{name} is append-only'); END;")
    parts.append(f"PRAGMA user_version = {SCHEMA_VERSION};")
    return "\n".join(parts)
