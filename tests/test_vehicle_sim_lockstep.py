"""Lockstep: a seeded run driven by a station that acks every step is reproducible."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from swarmlink import swarmtrack as mavlink
from swarmtrack.launch import MavClient, free_base_port, launch_sim

pytestmark = pytest.mark.integration

M = mavlink
N_STEPS = 40
IGNORE_POS_ACC_YAWRATE = 1 | 2 | 4 | 64 | 128 | 256 | 2048


def _run(out: Path) -> tuple[list[dict[str, object]], int]:
    """Drive one lockstep run from vehicle 1's API link: setpoints, OFFBOARD, then the ack."""
    base = free_base_port(3)
    args = ["--lockstep", "--lockstep-timeout", "20", "--seed", "7",
            "--duration", str(N_STEPS * 0.1), "--out", str(out)]
    n_radar = 0
    with launch_sim("paper", base, args) as sim, MavClient(sim.ports.api_port) as c:
        last = -1
        deadline = time.monotonic() + 60
        while last < N_STEPS and time.monotonic() < deadline:
            m = c.recv_match(("SWARMTRACK_SIM_STEP", "SWARMTRACK_RADAR"), 1.0)
            if m is None:
                continue
            if m.get_type() == "SWARMTRACK_RADAR":
                n_radar += 1
                continue
            assert m.lockstep == 1 and m.dt_usec == 100_000
            if m.step == last:  # a repeat while the world waits
                continue
            assert m.step == last + 1
            last = m.step
            assert m.time_usec == m.step * 100_000
            ve = 20.0 + 0.1 * m.step
            c.mav.set_position_target_local_ned_send(m.time_usec // 1000, 1, 1, 1,
                                                     IGNORE_POS_ACC_YAWRATE, 0, 0, 0, 5.0, ve,
                                                     0.0, 0, 0, 0, 0.0, 0.0)
            if m.step == 2:
                c.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
            c.mav.swarmtrack_sim_step_ack_send(m.step, 0)
        assert last == N_STEPS
        assert sim.proc.wait(timeout=20) == 0
        end = sim.wait_event(lambda e: e.get("event") == "end", 5.0)
        assert end is not None and end["lockstep_timeouts"] == 0
    lines = (out / "truth.jsonl").read_text().splitlines()
    return [json.loads(x) for x in lines], n_radar


def test_two_lockstep_runs_are_identical(tmp_path: Path) -> None:
    a, ra = _run(tmp_path / "a")
    b, rb = _run(tmp_path / "b")
    assert len(a) == N_STEPS + 1
    assert a == b
    assert ra == rb > 0
    assert a[-1]["uavs"][0]["mode"] == "OFFBOARD"
    assert a[-1]["t_s"] == pytest.approx(N_STEPS * 0.1)
