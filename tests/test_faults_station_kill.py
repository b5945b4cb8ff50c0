"""The ground station killed with SIGKILL mid-mission and started again on the same mission
directory (real time, over UDP): it resumes the same mission from its store, and every row
and tlog packet recorded before the kill is still there and readable afterwards.

(A *vehicle* process killed and restarted rejoining the formation is
``tests/test_gcs_station_faults.py::test_killed_vehicle_leaves_and_rejoins``.)"""

from __future__ import annotations

import json
import signal
import sqlite3
import subprocess
import sys
import time
from contextlib import closing
from pathlib import Path
from typing import Any

import pytest

from gcs.records import read_tlog_records, rows
from swarmlink import swarmtrack as mavlink
from swarmtrack.launch import free_base_port, launch_sim

pytestmark = pytest.mark.integration

DURATION_S = 30.0
KILL_AFTER_S = 10.0  # of mission time
WALL_LIMIT_S = 120.0


def _station(base: int, mission_dir: Path) -> subprocess.Popen[str]:
    cmd = [sys.executable, "-m", "swarmtrack", "gcs", "paper", "--base-port", str(base),
           "--duration", str(DURATION_S), "--mission-dir", str(mission_dir), "--json",
           "--discover-timeout", "20"]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _tables(db: Path) -> dict[str, list[tuple[Any, ...]]]:
    with closing(sqlite3.connect(f"file:{db}?mode=ro", uri=True)) as conn:
        names = [r[0] for r in conn.execute(
            "SELECT name FROM sqlite_master WHERE type = 'table' "
            "AND name NOT LIKE 'sqlite_%' ORDER BY name")]
        return {n: conn.execute(f"SELECT * FROM {n} ORDER BY rowid").fetchall() for n in names}


def _last_estimate_t(db: Path) -> float | None:
    if not db.exists():
        return None
    try:
        est = rows(db, "estimates", 1)
    except sqlite3.Error:
        return None
    return est[-1]["t_s"] if est else None


def _valid_packets(records: list[tuple[int, bytes]]) -> int:
    """Every record decodes as one MAVLink frame with a good CRC (the swarmtrack dialect)."""
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    for _t, packet in records:
        msgs = mav.parse_buffer(packet) or []
        assert len(msgs) == 1 and not isinstance(msgs[0], mavlink.MAVLink_bad_data), packet
    return len(records)


@pytest.mark.slow
def test_station_sigkill_resumes_mission(tmp_path: Path) -> None:
    base = free_base_port(3)
    mission = tmp_path / "mission"
    db, tlog = mission / "mission.sqlite", mission / "mission.tlog"
    with launch_sim("paper", base, ["--duration", "0"]):
        first = _station(base, mission)
        try:
            deadline = time.monotonic() + WALL_LIMIT_S
            start_t: float | None = None
            while time.monotonic() < deadline and first.poll() is None:
                t = _last_estimate_t(db)
                if t is not None:
                    start_t = t if start_t is None else start_t
                    if t - start_t >= KILL_AFTER_S:
                        break
                time.sleep(0.2)
            assert first.poll() is None, first.communicate()[1]
            first.send_signal(signal.SIGKILL)
            first.wait(timeout=10)
        finally:
            if first.poll() is None:
                first.kill()
            first.communicate()
        assert first.returncode == -signal.SIGKILL
        before = _tables(db)
        packets_before = list(read_tlog_records(tlog))
        assert _valid_packets(packets_before) > 500
        assert len(before["estimates"]) > 50
        states = [r for r in rows(db, "mission_states", 1)]
        assert [s["state"] for s in states] == ["running"]  # killed: never ended

        second = _station(base, mission)
        try:
            out, err = second.communicate(timeout=WALL_LIMIT_S)
        finally:
            if second.poll() is None:
                second.kill()
                second.communicate()
    assert second.returncode == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    # the same mission, carried on to its end
    assert summary["mission_id"] == 1 and summary["end_reason"] == "duration"
    after = _tables(db)
    assert len(after["missions"]) == 1
    ev = {r["kind"]: r for r in rows(db, "events", 1)}
    assert "mission_resumed" in ev
    resumed = json.loads(ev["mission_resumed"]["detail_json"])
    assert resumed["start_t_s"] == pytest.approx(states[0]["t_s"])
    assert [r["state"] for r in rows(db, "mission_states", 1)][-1] == "done"
    est_after = rows(db, "estimates", 1)
    assert est_after[-1]["t_s"] >= states[0]["t_s"] + DURATION_S - 0.2
    assert est_after[-1]["t_s"] > before["estimates"][-1][1] + 5.0
    # the vehicles (in failsafe while the station was down) were put back into OFFBOARD
    accepted = [json.loads(r["detail_json"]) for r in rows(db, "events", 1)
                if r["kind"] == "command_accepted"
                and r["t_s"] > ev["mission_resumed"]["t_s"] - 1e-6]
    assert {a["system_id"] for a in accepted if a["action"] == "offboard"} == {1, 2, 3}
    # every row recorded before the kill is still there, unchanged, in order
    for table, old in before.items():
        assert after[table][:len(old)] == old, table
    # ...and so is every tlog packet, still readable, with the new ones after them
    packets_after = list(read_tlog_records(tlog))
    assert packets_after[:len(packets_before)] == packets_before
    assert _valid_packets(packets_after) > len(packets_before) + 500
