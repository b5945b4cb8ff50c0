"""Speed of the emulators: vehicles per core in real time, and lockstep steps per second.

:func:`bench_sim` runs the real :class:`~vehicle_sim.server.SimServer` (sockets, telemetry at
the default rates on both links, radar at the scenario's rate, 50 Hz physics) unpaced, with
1 and with ``n_vehicles`` UAVs, and measures the process CPU time per simulated second. The
per-vehicle cost is the slope between the two runs; ``vehicles_per_core_realtime`` is
``(1 − fixed cost) / per-vehicle cost``. The lockstep rate is measured with 3 vehicles and a
client in another thread that acknowledges every step on the simulator channel.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

from planner.config import Scenario, UavConfig, load_scenario, resolve_scenario_path
from swarmlink import swarmtrack as mavlink
from swarmtrack import output
from swarmtrack.launch import MavClient, free_base_port
from vehicle_sim.ports import PortLayout
from vehicle_sim.server import SimOptions, SimServer


def swarm_scenario(base: Scenario, n_vehicles: int, spacing_m: float = 40.0) -> Scenario:
    """``base`` with ``n_vehicles`` UAVs in a line abeam of the first one's position."""
    u0 = base.uavs[0]
    x, y, z = u0.initial_position_m
    uavs = [UavConfig(initial_position_m=(x, y - i * spacing_m, z + i),
                      initial_speed_mps=u0.initial_speed_mps, initial_yaw_rad=u0.initial_yaw_rad)
            for i in range(n_vehicles)]
    return base.model_copy(update={"uavs": uavs})


def _cpu_per_sim_second(scenario: Scenario, sim_s: float) -> float:
    n = len(scenario.uavs)
    ports = PortLayout.for_swarm(n, free_base_port(n))
    options = SimOptions(seed=1, duration_s=sim_s, speed=1e9, ports=ports)
    server = SimServer(scenario, options)
    try:
        cpu0 = time.process_time()
        server.run()
        return (time.process_time() - cpu0) / sim_s
    finally:
        server.close()


def lockstep_rate(scenario: Scenario, n_steps: int = 300) -> float:
    """Lockstep steps per second of wall time with a client acknowledging every step."""
    n = len(scenario.uavs)
    ports = PortLayout.for_swarm(n, free_base_port(n))
    client = MavClient(ports.sim_port)
    options = SimOptions(seed=1, duration_s=n_steps * scenario.scenario.dt_s, lockstep=True,
                         lockstep_timeout_s=5.0, ports=ports)
    server = SimServer(scenario, options)
    stop = threading.Event()

    def acker() -> None:
        while not stop.is_set():
            m = client.recv_match("SWARMTRACK_SIM_STEP", 0.2)
            if m is not None:
                client.mav.send(mavlink.MAVLink_swarmtrack_sim_step_ack_message(m.step, 0))

    thread = threading.Thread(target=acker, daemon=True)
    thread.start()
    try:
        t0 = time.perf_counter()
        stats = server.run()
        wall = time.perf_counter() - t0
    finally:
        stop.set()
        thread.join(timeout=2)
        server.close()
        client.close()
    return stats.steps / wall if wall > 0 else math.inf


def bench_sim(scenario: str = "paper", n_vehicles: int = 20, sim_s: float = 5.0) -> dict[str, Any]:
    """Vehicles one process emulates in real time, and the lockstep step rate of 3 vehicles."""
    base = load_scenario(resolve_scenario_path(scenario))
    one = _cpu_per_sim_second(swarm_scenario(base, 1), sim_s)
    many = _cpu_per_sim_second(swarm_scenario(base, n_vehicles), sim_s)
    per_vehicle = max((many - one) / (n_vehicles - 1), 1e-9)
    fixed = max(one - per_vehicle, 0.0)
    return {
        "physics_hz": 1.0 / 0.02,
        "radar_hz": base.radar.rate_hz,
        "telemetry_hz": 10.0,
        "cpu_s_per_sim_s_1_vehicle": one,
        f"cpu_s_per_sim_s_{n_vehicles}_vehicles": many,
        "cpu_s_per_vehicle_sim_s": per_vehicle,
        "vehicles_per_core_realtime": int((1.0 - fixed) / per_vehicle),
        "lockstep_steps_per_s_3_vehicles": lockstep_rate(swarm_scenario(base, 3)),
    }


if __name__ == "__main__":
    output.json_line(bench_sim())
