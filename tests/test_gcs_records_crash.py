"""The records survive SIGKILL of their writer (a child process, killed mid-write): the mission
store keeps every committed batch, the tlog everything up to its last flush."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from gcs.records import MissionStore, latest_state, read_tlog_records, rows

pytestmark = pytest.mark.integration


def _killed_after(script: str, *lines: bytes) -> int:
    """Run ``script`` in a child, wait for it to print ``lines``, SIGKILL it; its status."""
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                            cwd=Path(__file__).resolve().parents[1], env=dict(os.environ))
    try:
        assert proc.stdout is not None
        for line in lines:
            assert proc.stdout.readline().strip() == line
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        if proc.stdout is not None:
            proc.stdout.close()
    return proc.returncode


def test_rows_survive_sigkill_of_the_writer(tmp_path: Path) -> None:
    path = tmp_path / "killed.sqlite"
    script = textwrap.dedent(f"""
        import time
        from gcs.records import MissionStore
        store = MissionStore({str(path)!r}, commit_every_rows=100, commit_interval_s=10.0)
        mid = store.create_mission("paper", {{"uavs": 3}})
        for k in range(1000):
            store.insert_command(mid, 0.1 * k, 1, [20.0, 0.0, 0.0])
        print("committed", flush=True)  # 1000 rows = 10 full batches, all committed
        for k in range(1000, 1050):
            store.insert_command(mid, 0.1 * k, 1, [20.0, 0.0, 0.0])  # an open batch
        print("pending", flush=True)
        time.sleep(60)
    """)
    assert _killed_after(script, b"committed", b"pending") == -signal.SIGKILL
    got = rows(path, "commands", 1)
    assert len(got) == 1000  # every committed batch; the open one is lost, nothing torn
    snap = latest_state(path, 1)
    assert snap.commands[1][0] == pytest.approx(99.9)
    with MissionStore(path) as store:  # a restarted GCS appends on
        store.insert_command(1, 200.0, 1, [1.0, 0.0, 0.0])
    assert latest_state(path, 1).commands[1][0] == 200.0


def test_sigkill_loses_at_most_the_last_moments(tmp_path: Path) -> None:
    path = tmp_path / "killed.tlog"
    script = textwrap.dedent(f"""
        import sys, time
        from pymavlink.dialects.v20 import common as dialect
        from gcs.links import MavCodec
        from gcs.records import TlogWriter
        codec = MavCodec(dialect, system_id=1, component_id=1)
        tlog = TlogWriter({str(path)!r}, flush_interval_s=0.05)
        for i in range(1000):
            tlog.write(codec.pack(codec.factory.attitude_encode(i, 0, 0, 0, 0, 0, 0)))
        time.sleep(0.06)
        tlog.write(codec.pack(codec.factory.attitude_encode(1000, 0, 0, 0, 0, 0, 0)))
        print("written", flush=True)
        time.sleep(60)
    """)
    _killed_after(script, b"written")
    records = list(read_tlog_records(path))
    assert len(records) == 1001
