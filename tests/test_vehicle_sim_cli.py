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
