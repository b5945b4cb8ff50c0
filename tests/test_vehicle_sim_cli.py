"""``swarmtrack sim`` command line (via ``python -m swarmtrack sim``) and the bench."""

from __future__ import annotations

import subprocess
import sys

import pytest

from swarmtrack.bench_sim import bench_sim
from swarmtrack.launch import MavClient, free_base_port, launch_sim

pytestmark = pytest.mark.integration


def test_single_vehicle_process_uses_its_ports() -> None:
    base = free_base_port(3)
    with launch_sim("paper", base, ["--vehicle", "1", "--duration", "0"]) as sim:
        assert sim.info["vehicles"] == [2]
        assert sim.info["ports"]["api_ports"] == [base + 1]
        with MavClient(base + 1) as c:
            hb = c.recv_match("HEARTBEAT", 5.0)
            assert hb is not None and hb.get_srcSystem() == 2


def test_start_line_and_errors() -> None:
    base = free_base_port(3)
    out = subprocess.run([sys.executable, "-m", "swarmtrack", "sim", "paper",
                          "--base-port", str(base), "--duration", "0.5", "--speed", "5"],
                         capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert len(lines) == 1 and f"api udp 127.0.0.1:{base}-{base + 2}" in lines[0]
    bad = subprocess.run([sys.executable, "-m", "swarmtrack", "sim", "no_such_scenario"],
                         capture_output=True, text=True, timeout=30)
    assert bad.returncode == 2 and "no scenario" in bad.stderr
    bad = subprocess.run([sys.executable, "-m", "swarmtrack", "sim", "paper", "--vehicle", "7"],
                         capture_output=True, text=True, timeout=30)
    assert bad.returncode == 2 and "--vehicle 7" in bad.stderr


def test_bench_sim_reports_rates() -> None:
    r = bench_sim(n_vehicles=5, sim_s=2.0)
    assert r["vehicles_per_core_realtime"] >= 10
    assert r["lockstep_steps_per_s_3_vehicles"] > 20
    assert r["cpu_s_per_vehicle_sim_s"] > 0


def test_probe_says_whether_a_vehicle_streams() -> None:
    """``swarmtrack probe``, the compose file's emulator healthcheck (issue 18: healthchecks
    meant "the process exists"): 0 when the vehicle answers, 1 for another system id or a
    closed port, 2 for bad arguments."""
    from swarmtrack.cli import main
    from swarmtrack.probe import streaming

    base = free_base_port(3)
    with launch_sim("paper", base, ["--duration", "0"]) as sim:
        gcs_listen = sim.ports.gcs_listen_port
        assert streaming(("127.0.0.1", gcs_listen), system_id=1)
        assert streaming(("127.0.0.1", gcs_listen + 2), system_id=3)
        assert not streaming(("127.0.0.1", gcs_listen + 1), system_id=1, timeout_s=1.0)
        assert main(["probe", f"127.0.0.1:{gcs_listen}", "--system", "1"]) == 0
        every = [f"127.0.0.1:{gcs_listen + k}" for k in range(3)]
        assert main(["probe", *every, "--system", "1", "--system", "2", "--system", "3"]) == 0
        assert main(["probe", *every, "--system", "1", "--system", "3", "--system", "2",
                     "--timeout", "1"]) == 1  # one of them is not who it should be
        assert main(["probe", *every, "--system", "1", "--system", "2"]) == 2
    assert main(["probe", f"127.0.0.1:{gcs_listen}", "--timeout", "0.5"]) == 1  # it stopped
    assert main(["probe", "127.0.0.1:1", "--timeout", "-1"]) == 2
