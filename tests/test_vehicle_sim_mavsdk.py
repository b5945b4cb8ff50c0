"""MAVSDK (native v4 binding, which embeds the C++ core via libcmavsdk) as an independent client."""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import AsyncIterator, Callable, Iterator
from typing import Any

import pytest

pytestmark = pytest.mark.integration

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.offboard import OffboardError, VelocityNedYaw  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode  # noqa: E402

from swarmtrack.launch import MavClient, SimProcess, free_base_port, launch_sim  # noqa: E402


@pytest.fixture
def sim() -> Iterator[SimProcess]:
    with launch_sim("paper", free_base_port(3), ["--duration", "0", "--speed", "2"]) as s:
        yield s


async def _first(gen: AsyncIterator[Any], pred: Callable[[Any], bool] = lambda _: True,
                 timeout_s: float = 10.0) -> Any:
    async def inner() -> Any:
        async for x in gen:
            if pred(x):
                return x
        return None

    try:
        return await asyncio.wait_for(inner(), timeout_s)
    finally:
        await gen.aclose()


def _latest(client: MavClient, msg_type: str, sysid: int) -> Any:
    """The newest ``msg_type`` from ``sysid`` (skipping what queued up in the socket)."""
    found = [m for m in client.drain(0.15)
             if m.get_type() == msg_type and m.get_srcSystem() == sysid]
    assert found, msg_type
    return found[-1]


def _run(coro: Any) -> Any:
    return asyncio.run(asyncio.wait_for(coro, 90))


async def _connect(ports: list[int]) -> Mavsdk:
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    for p in ports:
        await m.add_any_connection(f"udpin://127.0.0.1:{p}")
    return m


async def _fly_offboard(system: Any, vn: float, ve: float) -> tuple[float, float]:
    """Arm, start offboard with a velocity setpoint, wait until it is tracked, stop."""
    tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
    await act.arm()
    assert await _first(tel.subscribe_armed(), bool)
    with pytest.raises(OffboardError):  # MAVSDK refuses to start without a setpoint
        await off.start()
    yaw_deg = math.degrees(math.atan2(ve, vn))
    await off.set_velocity_ned(VelocityNedYaw(vn, ve, 0.0, yaw_deg))
    await off.start()
    assert await off.is_active()
    assert await _first(tel.subscribe_flight_mode(), lambda f: f == FlightMode.OFFBOARD)
    v = await _first(tel.subscribe_velocity_ned(),
                     lambda v: math.hypot(v.north_m_s - vn, v.east_m_s - ve) < 3.0, 30.0)
    assert v is not None, "velocity setpoint not tracked"
    await off.stop()
    assert await _first(tel.subscribe_flight_mode(), lambda f: f == FlightMode.HOLD)
    return v.north_m_s, v.east_m_s


def test_mavsdk_single_vehicle(sim: SimProcess) -> None:
    async def main() -> None:
        with MavClient(sim.ports.gcs_port) as gcs:  # the emulator's own view, GCS link
            async with await _connect([sim.ports.api_port]) as m:
                system = await m.first_autopilot(timeout_s=15.0)
                assert system is not None
                assert await system.get_system_id() == 1
                tel = TelemetryAsync(system)
                pos = await _first(tel.subscribe_position())
                ref = _latest(gcs, "GLOBAL_POSITION_INT", 1)
                assert pos.latitude_deg == pytest.approx(ref.lat * 1e-7, abs=2e-4)  # ~20 m
                assert pos.longitude_deg == pytest.approx(ref.lon * 1e-7, abs=3e-4)
                assert pos.relative_altitude_m == pytest.approx(ref.relative_alt / 1000, abs=3)
                att = await _first(tel.subscribe_attitude_euler())
                ref = _latest(gcs, "ATTITUDE", 1)
                dyaw = (att.yaw_deg - math.degrees(ref.yaw) + 180) % 360 - 180
                assert abs(dyaw) < 5.0
                assert att.pitch_deg == pytest.approx(math.degrees(ref.pitch), abs=2.0)
                fm = await _first(tel.subscribe_flight_mode())
                assert fm == FlightMode.HOLD  # AUTO.LOITER
                # issue 18: GPS info and system time never arrived (no GPS_RAW_INT, SYSTEM_TIME)
                gps = await asyncio.wait_for(_first(tel.subscribe_gps_info()), 10)
                assert gps.num_satellites >= 6 and gps.fix_type.name == "FIX_3D"
                raw = await asyncio.wait_for(_first(tel.subscribe_raw_gps()), 10)
                assert raw.latitude_deg == pytest.approx(pos.latitude_deg, abs=2e-3)
                epoch_us = await asyncio.wait_for(_first(tel.subscribe_unix_epoch_time()), 10)
                assert abs(epoch_us * 1e-6 - time.time()) < 60
                vn, ve = await _fly_offboard(system, 0.0, -22.0)  # west: a U-turn
                assert ve < -19.0 and abs(vn) < 3.0

    t0 = time.monotonic()
    _run(main())
    assert time.monotonic() - t0 < 90


def test_mavsdk_three_vehicles(sim: SimProcess) -> None:
    async def main() -> None:
        ports = [sim.ports.api_port + k for k in range(3)]
        async with await _connect(ports) as m:
            deadline = time.monotonic() + 20
            systems: list[Any] = []
            while time.monotonic() < deadline:
                systems = await m.get_systems()
                if len(systems) == 3 and all([await s.has_autopilot() for s in systems]):
                    break
                await asyncio.sleep(0.2)
            ids = sorted([await s.get_system_id() for s in systems])
            assert ids == [1, 2, 3]
            commands = {1: (20.0, 0.0), 2: (0.0, 25.0), 3: (-15.0, -15.0)}
            by_id = {await s.get_system_id(): s for s in systems}
            results = await asyncio.gather(*(
                _fly_offboard(by_id[i], *commands[i]) for i in (1, 2, 3)))
            for i, (vn, ve) in zip((1, 2, 3), results, strict=True):
                assert math.hypot(vn - commands[i][0], ve - commands[i][1]) < 3.0

    _run(main())
