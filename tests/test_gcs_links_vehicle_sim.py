"""The links against the project's own vehicle emulators (vehicle_sim) over real UDP."""

from __future__ import annotations

import asyncio
import random
import time

import numpy as np
import pytest

from gcs.links import GcsLink, odometry_to_enu, send_velocity_enu
from planner.config import load_scenario, resolve_scenario_path
from swarmlink import swarmtrack
from vehicle_sim.ports import PortLayout
from vehicle_sim.server import SimOptions, SimServer

pytestmark = pytest.mark.integration


def test_discovers_and_reads_the_emulated_swarm() -> None:
    scenario = load_scenario(resolve_scenario_path("paper"))
    base = 30000 + 100 * random.Random().randrange(200)
    ports = PortLayout.from_base(base)
    server = SimServer(scenario, SimOptions(seed=1, duration_s=20.0, ports=ports))
    thread = server.start_thread()

    async def run() -> None:
        # as in PX4 SITL, vehicle k talks to its own API port: one link per vehicle
        links = [await GcsLink.open(f"udpin://127.0.0.1:{ports.api_port + k}",
                                    clock=time.monotonic, dialect=swarmtrack,
                                    expected_systems={k + 1}, command_timeout_s=0.3)
                 for k in range(3)]
        link = links[0]
        try:
            for k, other in enumerate(links):
                await other.wait_vehicle(k + 1, timeout_s=5.0)
            uav = link.vehicles[1]
            async with uav.subscribe("ODOMETRY", "SWARMTRACK_RADAR") as stream:
                types: set[str] = set()
                while types != {"ODOMETRY", "SWARMTRACK_RADAR"}:
                    msg = await stream.get(timeout_s=3.0)
                    types.add(msg.get_type())
            pose = odometry_to_enu(uav.telemetry.odometry)
            assert pose.position_m[:2] == pytest.approx([-50.0, -86.6], abs=30.0)
            assert pose.position_m[2] == pytest.approx(300.0, abs=5.0)
            await uav.send_timesync()
            for _ in range(100):
                if uav.health().rtt_s is not None:
                    break
                await asyncio.sleep(0.01)
            health = uav.health()
            assert health.rtt_s is not None and health.rtt_s < 0.5
            assert health.heartbeat_age_s is not None and health.heartbeat_age_s < 2.0
            await asyncio.wait_for(uav.request_message_interval("ODOMETRY", 20.0), 5.0)
            await send_velocity_enu(uav, np.array([20.0, 0.0, 0.0]), 0.0)
            assert link.conflict_count() == 0 and link.rejections().total == 0
        finally:
            for other in links:
                await other.close()

    try:
        asyncio.run(run())
    finally:
        server.stop()
        thread.join(timeout=10)
        server.close()
