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
from mavsdk.asyncio.plugins.info import InfoAsync  # noqa: E402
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
                # ...and flight information (FLIGHT_INFORMATION, which MAVSDK's Info asks for)
                info = InfoAsync(system)
                flight = await asyncio.wait_for(_first(info.subscribe_flight_information()), 10)
                assert flight.flight_uid == 0  # the first flight: never disarmed yet
                # armed and in flight since the start (boot): durations all but the boot time
                since_boot_ms = flight.time_boot_ms
                assert since_boot_ms > 1000
                assert flight.duration_since_arming_ms == pytest.approx(since_boot_ms, abs=2)
                assert flight.duration_since_takeoff_ms == pytest.approx(since_boot_ms, abs=2)
                version = await info.get_version()
                assert (version.flight_sw_major, version.flight_sw_minor) == (1, 15)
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


def _offset(lat: float, lon: float, east_m: float, north_m: float) -> tuple[float, float]:
    return (lat + north_m / 111_320.0,
            lon + east_m / (111_320.0 * math.cos(math.radians(lat))))


def test_mavsdk_mission_upload_download_and_fly(sim: SimProcess) -> None:
    """Issue 18: mission upload timed out and Start mission was denied. Five waypoints
    uploaded, downloaded back, flown in AUTO.MISSION; ``mission_progress`` reaches 5/5."""
    from mavsdk.asyncio.plugins.mission import MissionAsync
    from mavsdk.plugins.mission import MissionItem, MissionPlan

    async def main() -> None:
        async with await _connect([sim.ports.api_port]) as m:
            system = await m.first_autopilot(timeout_s=15.0)
            assert system is not None
            tel, mission = TelemetryAsync(system), MissionAsync(system)
            pos = await _first(tel.subscribe_position())
            head = await _first(tel.subscribe_heading())
            h = math.radians(head.heading_deg)
            legs = [(350.0, 0.0), (650.0, 250.0), (650.0, -250.0), (350.0, -400.0),
                    (150.0, -200.0)]  # (ahead, right) of the vehicle, metres
            items = []
            for ahead, right in legs:
                east = ahead * math.sin(h) + right * math.cos(h)
                north = ahead * math.cos(h) - right * math.sin(h)
                lat, lon = _offset(pos.latitude_deg, pos.longitude_deg, east, north)
                items.append(MissionItem(
                    latitude_deg=lat, longitude_deg=lon,
                    relative_altitude_m=pos.relative_altitude_m, is_fly_through=True,
                    camera_action=MissionItem.CameraAction.NONE,
                    vehicle_action=MissionItem.VehicleAction.NONE))
            await mission.upload_mission(MissionPlan(items))
            back = await mission.download_mission()
            assert len(back.mission_items) == 5
            assert back.mission_items[2].latitude_deg == pytest.approx(items[2].latitude_deg,
                                                                       abs=1e-6)
            await mission.start_mission()
            assert await _first(tel.subscribe_flight_mode(),
                                lambda f: f == FlightMode.MISSION, 10.0)
            progress = await _first(mission.subscribe_mission_progress(),
                                    lambda p: p.current == 5 and p.total == 5, 75.0)
            assert progress is not None, "the mission did not reach 5/5"
            assert await mission.is_mission_finished()

    _run(main())


def test_mavsdk_goto_orbit_speed_and_offboard_position(sim: SimProcess) -> None:
    """Issue 18: Go-to, Orbit and Change speed were unsupported, offboard position setpoints
    rejected. Each is now flown as PX4's fixed wing flies it, checked against the emulator's
    own telemetry on its GCS link."""
    from mavsdk.plugins.action import OrbitYawBehavior
    from mavsdk.plugins.offboard import PositionNedYaw

    def distance_m(a: Any, lat: float, lon: float) -> float:
        dn = (a.latitude_deg - lat) * 111_320.0
        de = (a.longitude_deg - lon) * 111_320.0 * math.cos(math.radians(lat))
        return math.hypot(dn, de)

    async def main() -> None:
        async with await _connect([sim.ports.api_port]) as m:
            system = await m.first_autopilot(timeout_s=15.0)
            assert system is not None
            tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
            pos = await _first(tel.subscribe_position())
            amsl = pos.absolute_altitude_m
            await act.set_current_speed(35.0)  # the automatic modes' speed
            # go-to 800 m north: it flies there and circles the point (Hold)
            lat, lon = _offset(pos.latitude_deg, pos.longitude_deg, 0.0, 800.0)
            await act.goto_location(lat, lon, amsl + 20.0, 0.0)
            near = await _first(tel.subscribe_position(),
                                lambda p: distance_m(p, lat, lon) < 200.0, 60.0)
            assert near is not None, "go-to not flown"
            assert await _first(tel.subscribe_flight_mode(), lambda f: f == FlightMode.HOLD)
            # orbit of 300 m about the same point: the distance settles near the radius
            await act.do_orbit(300.0, 20.0, OrbitYawBehavior.HOLD_FRONT_TO_CIRCLE_CENTER,
                               lat, lon, amsl)
            on_circle = await _first(tel.subscribe_position(),
                                     lambda p: abs(distance_m(p, lat, lon) - 300.0) < 40.0,
                                     60.0)
            assert on_circle is not None, "orbit not flown"
            # offboard position: a point 600 m east of the vehicle, in the local NED frame
            ned = await _first(tel.subscribe_position_velocity_ned())
            goal = PositionNedYaw(ned.position.north_m, ned.position.east_m + 600.0,
                                  ned.position.down_m, 90.0)
            await off.set_position_ned(goal)
            await off.start()
            assert await _first(tel.subscribe_flight_mode(),
                                lambda f: f == FlightMode.OFFBOARD)
            arrived = await _first(
                tel.subscribe_position_velocity_ned(),
                lambda p: math.hypot(p.position.north_m - goal.north_m,
                                     p.position.east_m - goal.east_m) < 200.0, 60.0)
            assert arrived is not None, "offboard position not flown"
            await off.stop()

    _run(main())


def test_mavsdk_sees_a_refused_parameter_as_a_refusal(sim: SimProcess) -> None:
    """Issue 18: an out-of-range parameter set showed as TIMEOUT; PARAM_ERROR now tells
    MAVSDK why, at once."""
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.plugins.param import ParamError

    async def main() -> None:
        async with await _connect([sim.ports.api_port]) as m:
            system = await m.first_autopilot(timeout_s=15.0)
            assert system is not None
            param = ParamAsync(system)
            t0 = time.monotonic()
            with pytest.raises(ParamError, match="VALUE_OUT_OF_RANGE"):
                await param.set_param_float("COM_OF_LOSS_T", 500.0)
            assert time.monotonic() - t0 < 2.0  # not a timeout
            await param.set_param_float("COM_OF_LOSS_T", 2.0)
            assert await param.get_param_float("COM_OF_LOSS_T") == pytest.approx(2.0)

    _run(main())


def test_mavsdk_reboot_is_answered_not_unsupported(sim: SimProcess) -> None:
    """Issue 18: Reboot was unsupported. In the air PX4 denies it ("disarm first"); MAVSDK
    gets that refusal at once. (The accepted path, disarmed on the ground, is in
    tests/test_vehicle_sim_ftp.py: landing from 300 m takes minutes of flight.)"""
    from mavsdk.plugins.action import ActionError

    async def main() -> None:
        async with await _connect([sim.ports.api_port]) as m:
            system = await m.first_autopilot(timeout_s=15.0)
            assert system is not None
            t0 = time.monotonic()
            with pytest.raises(ActionError, match="COMMAND_DENIED"):
                await ActionAsync(system).reboot()
            assert time.monotonic() - t0 < 2.0

    _run(main())


def test_mavsdk_geofence_and_rally_points_with_mission_raw(sim: SimProcess) -> None:
    """Issue 18: geofence and rally upload (mission types FENCE, RALLY), the geofence
    enforced. A fence the vehicle is outside of, with GF_ACTION 3, sends it home (RTL);
    rally points go up and come back down through MissionRaw."""
    from mavsdk.asyncio.plugins.geofence import GeofenceAsync
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.plugins.geofence import Circle, FenceType, GeofenceData, Point, Polygon
    from mavsdk.plugins.mission_raw import MissionItem as RawItem

    async def main() -> None:
        async with await _connect([sim.ports.api_port]) as m:
            system = await m.first_autopilot(timeout_s=15.0)
            assert system is not None
            tel, fence, raw = TelemetryAsync(system), GeofenceAsync(system), MissionRawAsync(system)
            pos = await _first(tel.subscribe_position())
            lat, lon = pos.latitude_deg, pos.longitude_deg
            rally = [RawItem(k, 6, 5100, 0, 1, 0.0, 0.0, 0.0, 0.0,
                             int(round((lat + 0.001 * k) * 1e7)), int(round(lon * 1e7)), 100.0,
                             2) for k in range(2)]
            await raw.upload_rally_points(rally)
            back = await raw.download_rallypoints()
            assert [r.x for r in back] == [r.x for r in rally]
            await ParamAsync(system).set_param_int("GF_ACTION", 3)  # return on a breach
            far = [Point(*_offset(lat, lon, e, n)) for e, n in
                   ((3000.0, 3000.0), (4000.0, 3000.0), (4000.0, 4000.0), (3000.0, 4000.0))]
            await fence.upload_geofence(GeofenceData(
                [Polygon(far, FenceType.INCLUSION)],
                [Circle(Point(*_offset(lat, lon, 3500.0, 3500.0)), 200.0,
                        FenceType.EXCLUSION)]))
            assert await _first(tel.subscribe_flight_mode(),
                                lambda f: f == FlightMode.RETURN_TO_LAUNCH, 10.0)
            down = await fence.download_geofence()
            assert len(down.polygons) == 1 and len(down.polygons[0].points) == 4
            assert len(down.circles) == 1 and down.circles[0].radius == pytest.approx(200.0)
            await fence.clear_geofence()

    _run(main())
