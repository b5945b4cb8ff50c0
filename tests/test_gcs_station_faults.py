"""End to end over UDP with one emulator process per vehicle: a vehicle process killed
mid-run leaves the formation, the other two keep the target; restarted, it rejoins."""

from __future__ import annotations

import asyncio
import subprocess
from pathlib import Path

import numpy as np
import pytest

from gcs.station import QUIET_STREAMS_HZ, GroundStation
from swarmtrack.launch import free_base_port
from tests.support.station import events, run_station, start_vehicle, stop

pytestmark = pytest.mark.integration

KILL_S, RESTART_S, END_S = 20.0, 32.0, 45.0


@pytest.mark.slow
def test_killed_vehicle_leaves_and_rejoins(tmp_path: Path) -> None:
    base = free_base_port(3)
    extra = ["--lockstep", "--lockstep-timeout", "30", "--duration", "0"]
    procs: list[subprocess.Popen[str]] = [start_vehicle(base, k, extra) for k in range(3)]
    times: dict[str, float] = {}

    async def faults(station: GroundStation) -> None:
        while (station.fusion.now_s or 0.0) < KILL_S:
            await asyncio.sleep(0.01)
        procs[2].kill()
        times["kill"] = station.fusion.now_s or 0.0
        while (station.fusion.now_s or 0.0) < RESTART_S:
            await asyncio.sleep(0.01)
        procs.append(start_vehicle(base, 2, extra))
        times["restart"] = station.fusion.now_s or 0.0

    try:
        station, summary = run_station(base, END_S, tmp_path, side=faults,
                                       discover_timeout_s=20.0)
    finally:
        for p in procs:
            stop(p)
    assert summary["end_reason"] == "duration"
    left = [e for e in events(station, "vehicle_left_formation") if e["system_id"] == 3]
    assert left and left[0]["members"] == [1, 2]
    # its last data are at most one step after the kill was seen; re-formed 3 s after them
    assert times["kill"] < left[0]["t_s"] <= times["kill"] + 0.1 + 3.0 + 1e-6
    a = station.arrays()
    t = a["t_s"]
    two = (t > left[0]["t_s"]) & (t < times["restart"])
    assert np.all(np.isnan(a["uav_est"][two, 2, 0]))  # the pipeline had two UAVs only
    err = np.hypot(*(a["target_est"][two, :2] - a["target_true"][two, :2]).T)
    assert two.sum() > 50 and np.all(err <= 6.0), float(np.max(err))
    assert [e for e in events(station, "vehicle_clock_reset") if e["system_id"] == 3]
    joined = [e for e in events(station, "vehicle_joined_formation")
              if e["system_id"] == 3 and e["t_s"] > times["restart"] - 0.5]
    assert joined and joined[0]["members"] == [1, 2, 3]
    offboard = [e for e in events(station, "command_accepted") if e["system_id"] == 3
                and e["action"] == "offboard" and e["t_s"] >= joined[0]["t_s"]]
    assert offboard, "the restarted vehicle was not put back into OFFBOARD"
    slowed = [e for e in events(station, "stream_rate_set") if e["system_id"] == 3]
    assert len(slowed) == 2 * len(QUIET_STREAMS_HZ)  # at the start, and again once restarted
    after = t > joined[0]["t_s"] + 1.0
    assert np.all(np.isfinite(a["uav_est"][after, 2, 0]))
    err_after = np.hypot(*(a["target_est"][after, :2] - a["target_true"][after, :2]).T)
    assert np.all(err_after <= 6.0), float(np.max(err_after))
