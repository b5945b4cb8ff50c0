"""MAVProxy, headless, on the GCS link: sees the vehicles, their modes and armed state, sets a mode.

MAVProxy's own ``mode NAME`` command fails for PX4 with pymavlink 2.4.50 (``px4_map`` holds
tuples that ``set_mode`` passes on as a float: "required argument is not a float"), so the mode
is changed with ``long DO_SET_MODE 1 <main> <sub>``, which MAVProxy sends as COMMAND_LONG.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import threading
import time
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


@pytest.mark.skipif(not Path(MAVPROXY).exists(), reason="MAVProxy not installed")
def test_mavproxy_sees_vehicles_and_changes_mode(tmp_path: Path) -> None:
    base = free_base_port(3)
    with launch_sim("paper", base, ["--duration", "0"]) as sim:
        proc = subprocess.Popen(
            [sys.executable, MAVPROXY, f"--master=udpin:127.0.0.1:{sim.ports.gcs_port}",
             "--nowait", "--state-basedir", str(tmp_path)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            cwd=tmp_path)
        lines: list[str] = []

        def pump() -> None:
            assert proc.stdout is not None
            for line in proc.stdout:
                lines.append(line)

        reader = threading.Thread(target=pump, daemon=True)
        reader.start()
        assert proc.stdin is not None
        try:
            for k in (1, 2, 3):
                assert _wait_for(lines, f"Detected vehicle {k}:1", 20), "".join(lines)
            assert _wait_for(lines, "Mode LOITER", 5), "".join(lines)
            assert _wait_for(lines, "ARMED", 5)
            proc.stdin.write("vehicle 2\n")
            proc.stdin.flush()
            time.sleep(1.0)
            proc.stdin.write("long DO_SET_MODE 1 3 0\n")  # POSCTL
            proc.stdin.flush()
            assert _wait_for(lines, "DO_SET_MODE: ACCEPTED", 10), "".join(lines)
            assert _wait_for(lines, "Mode POSCTL", 10), "".join(lines)
            with MavClient(sim.ports.api_port + 1) as api2:  # vehicle 2's API link agrees
                hb = api2.recv_match("HEARTBEAT", 5.0)
                assert modes.Px4Mode.from_custom_mode(hb.custom_mode) == modes.POSCTL
            with MavClient(sim.ports.api_port) as api1:  # and vehicle 1 is unchanged
                hb = api1.recv_match("HEARTBEAT", 5.0)
                assert modes.Px4Mode.from_custom_mode(hb.custom_mode) == modes.LOITER
            proc.stdin.write("status HEARTBEAT\n")
            proc.stdin.flush()
            assert _wait_for(lines, "autopilot : 12", 5)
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
