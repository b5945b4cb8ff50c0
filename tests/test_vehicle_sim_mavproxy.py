"""MAVProxy, headless, on the GCS link: sees the vehicles, their modes and armed state, sets a mode.

MAVProxy's own ``mode NAME`` command fails for PX4 with pymavlink 2.4.50 (``px4_map`` holds
tuples that ``set_mode`` passes on as a float: "required argument is not a float"), so the mode
is changed with ``long DO_SET_MODE 1 <main> <sub>``, which MAVProxy sends as COMMAND_LONG.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from swarmlink import px4 as modes
from swarmtrack.launch import MavClient, free_base_port, launch_sim

pytestmark = pytest.mark.integration

MAVPROXY = shutil.which("mavproxy.py") or str(Path(sys.executable).parent / "mavproxy.py")


def _wait_for(lines: list[str], text: str, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if any(text in line for line in lines):
            return True
        time.sleep(0.1)
    return False


@contextlib.contextmanager
def _mavproxy(master_port: int, workdir: Path) -> Iterator[tuple[subprocess.Popen[str],
                                                                 list[str]]]:
    """Headless MAVProxy on ``udpin:127.0.0.1:master_port``; yields it and its output lines
    (filled by a reader thread), and exits it (or kills it) afterwards."""
    proc = subprocess.Popen(
        [sys.executable, MAVPROXY, f"--master=udpin:127.0.0.1:{master_port}",
         "--nowait", "--state-basedir", str(workdir)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        cwd=workdir)
    lines: list[str] = []

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)

    reader = threading.Thread(target=pump, daemon=True)
    reader.start()
    assert proc.stdin is not None
    try:
        yield proc, lines
    finally:
        try:
            proc.stdin.write("exit\n")
            proc.stdin.flush()
        except BrokenPipeError:
            pass
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
        proc.stdin.close()
        reader.join(timeout=5)
        if proc.stdout is not None:
            proc.stdout.close()


def _send(proc: subprocess.Popen[str], line: str) -> None:
    assert proc.stdin is not None
    proc.stdin.write(line + "\n")
    proc.stdin.flush()


@pytest.mark.skipif(not Path(MAVPROXY).exists(), reason="MAVProxy not installed")
def test_mavproxy_sees_vehicles_and_changes_mode(tmp_path: Path) -> None:
    base = free_base_port(3)
    with launch_sim("paper", base, ["--duration", "0"]) as sim, \
            _mavproxy(sim.ports.gcs_port, tmp_path) as (proc, lines):
        for k in (1, 2, 3):
            assert _wait_for(lines, f"Detected vehicle {k}:1", 20), "".join(lines)
        assert _wait_for(lines, "Mode LOITER", 5), "".join(lines)
        assert _wait_for(lines, "ARMED", 5)
        _send(proc, "vehicle 2")
        time.sleep(1.0)
        _send(proc, "long DO_SET_MODE 1 3 0")  # POSCTL
        assert _wait_for(lines, "DO_SET_MODE: ACCEPTED", 10), "".join(lines)
        assert _wait_for(lines, "Mode POSCTL", 10), "".join(lines)
        with MavClient(sim.ports.api_port + 1) as api2:  # vehicle 2's API link agrees
            hb = api2.recv_match("HEARTBEAT", 5.0)
            assert modes.Px4Mode.from_custom_mode(hb.custom_mode) == modes.POSCTL
        with MavClient(sim.ports.api_port) as api1:  # and vehicle 1 is unchanged
            hb = api1.recv_match("HEARTBEAT", 5.0)
            assert modes.Px4Mode.from_custom_mode(hb.custom_mode) == modes.LOITER
        _send(proc, "status HEARTBEAT")
        assert _wait_for(lines, "autopilot : 12", 5)


@pytest.mark.skipif(not Path(MAVPROXY).exists(), reason="MAVProxy not installed")
def test_mavproxy_wp_load_and_list(tmp_path: Path) -> None:
    """Issue 18: MAVProxy's ``wp load`` uploaded nothing. A QGC WPL file of 4 items is
    uploaded to vehicle 1 and listed back."""
    base = free_base_port(3)
    lat0, lon0 = 47.3977, 8.5456  # near the scenarios' origin; any valid point will do
    rows = [f"{k}\t{int(k == 0)}\t{0 if k == 0 else 3}\t16\t0\t0\t0\t0\t"
            f"{lat0 + 0.002 * k:.7f}\t{lon0 + 0.001 * k:.7f}\t{300.0 if k else 0.0}\t1"
            for k in range(4)]
    plan = tmp_path / "plan.txt"
    plan.write_text("QGC WPL 110\n" + "\n".join(rows) + "\n", encoding="utf-8")
    with launch_sim("paper", base, ["--duration", "0"]) as sim, \
            _mavproxy(sim.ports.api_port, tmp_path) as (proc, lines):
        assert _wait_for(lines, "Detected vehicle 1:1", 20), "".join(lines)
        time.sleep(1.0)
        _send(proc, f"wp load {plan}")
        assert _wait_for(lines, "Sent all 4 waypoints", 20), "".join(lines)
        with MavClient(sim.ports.gcs_port) as gcs:  # vehicle 1 holds them now
            cur = [m for m in gcs.drain(2.5) if m.get_type() == "MISSION_CURRENT"]
            totals = {m.get_srcSystem(): m.total for m in cur}
            assert totals.get(1) == 4 and totals.get(2) == 0xFFFF, totals  # 2: none
        _send(proc, "wp list")
        assert _wait_for(lines, "Saved 4 waypoints", 20), "".join(lines)


@pytest.mark.skipif(not Path(MAVPROXY).exists(), reason="MAVProxy not installed")
def test_mavproxy_ftp_lists_and_fetches_the_component_metadata(tmp_path: Path) -> None:
    """Issue 18: MAVProxy's FTP request timed out. ``ftp list`` shows the served tree and
    ``ftp get`` fetches the general metadata file COMPONENT_METADATA points at; a write is
    refused at once (read-only tree), not left to time out."""
    base = free_base_port(3)
    out = tmp_path / "general.json"
    with launch_sim("paper", base, ["--duration", "0"]) as sim, \
            _mavproxy(sim.ports.api_port, tmp_path) as (proc, lines):
        assert _wait_for(lines, "Detected vehicle 1:1", 20), "".join(lines)
        time.sleep(1.0)
        _send(proc, "ftp list /")
        assert _wait_for(lines, "general.json", 15), "".join(lines)
        assert _wait_for(lines, "parameters.json", 5), "".join(lines)
        assert _wait_for(lines, "Total size", 5), "".join(lines)
        _send(proc, f"ftp get /general.json {out}")
        assert _wait_for(lines, f"to {out}", 20), "".join(lines)
        general = json.loads(out.read_text(encoding="utf-8"))
        assert general["metadataTypes"][0]["uri"] == "mftp:///parameters.json"
        (tmp_path / "up.txt").write_text("x", encoding="utf-8")
        _send(proc, f"ftp put {tmp_path / 'up.txt'} /up.txt")
        assert _wait_for(lines, "Create failed", 15), "".join(lines[-20:])
