"""COMMAND_LONG retries and COMMAND_ACK matching over the in-memory transport."""

from __future__ import annotations

import asyncio

import pytest
from pymavlink.dialects.v20 import common as dialect

from gcs.links import CommandDenied, CommandTimeout, GcsLink, Px4MainMode, VehicleLink
from tests.support.links import FakeClock, FakeVehicle, attach

pytestmark = pytest.mark.unit

TIMEOUT_S = 0.05


async def _connected(vehicle: FakeVehicle) -> tuple[GcsLink, VehicleLink]:
    transport = attach(vehicle)
    link = GcsLink(transport, clock=FakeClock(), dialect=dialect, heartbeat_period_s=None,
                   command_timeout_s=TIMEOUT_S, command_retries=3)
    link.start()
    transport.inject(vehicle.heartbeat(), vehicle.address)
    uav = await link.wait_vehicle(vehicle.codec.system_id, timeout_s=1.0)
    return link, uav


def test_retries_until_ack_after_dropped_commands() -> None:
    async def run() -> None:
        fake = FakeVehicle(drop_first=2)
        link, uav = await _connected(fake)
        ack = await asyncio.wait_for(uav.arm(), 2.0)
        assert ack.attempts == 3 and ack.result_name == "MAV_RESULT_ACCEPTED"
        assert [c.confirmation for c in fake.commands] == [0, 1, 2]
        c = fake.commands[-1]
        assert (c.target_system, c.target_component) == (1, 1)
        assert c.command == dialect.MAV_CMD_COMPONENT_ARM_DISARM and c.param1 == 1.0
        assert (c.get_srcSystem(), c.get_srcComponent()) == (255, 190)
        await link.close()

    asyncio.run(run())


def test_denied_raises_with_result() -> None:
    async def run() -> None:
        link, uav = await _connected(FakeVehicle(result=dialect.MAV_RESULT_DENIED))
        with pytest.raises(CommandDenied) as info:
            await asyncio.wait_for(uav.disarm(), 2.0)
        err = info.value
        assert err.result == dialect.MAV_RESULT_DENIED
        assert err.result_name == "MAV_RESULT_DENIED"
        assert err.command == dialect.MAV_CMD_COMPONENT_ARM_DISARM and err.system_id == 1
        await link.close()

    asyncio.run(run())


def test_timeout_after_every_retry() -> None:
    async def run() -> None:
        fake = FakeVehicle(silent=True)
        link, uav = await _connected(fake)
        with pytest.raises(CommandTimeout) as info:
            await asyncio.wait_for(uav.arm(retries=2, timeout_s=0.02), 2.0)
        assert info.value.attempts == 3 and len(fake.commands) == 3
        await link.close()

    asyncio.run(run())


def test_in_progress_keeps_waiting_without_resend() -> None:
    async def run() -> None:
        fake = FakeVehicle(in_progress_first=True)
        link, uav = await _connected(fake)
        ack = await asyncio.wait_for(uav.set_px4_mode(Px4MainMode.OFFBOARD), 2.0)
        assert ack.attempts == 1 and len(fake.commands) == 1
        c = fake.commands[0]
        assert c.command == dialect.MAV_CMD_DO_SET_MODE
        assert (c.param1, c.param2, c.param3) == (1.0, 6.0, 0.0)
        await link.close()

    asyncio.run(run())


def test_ack_for_other_command_or_other_gcs_is_not_matched() -> None:
    async def run() -> None:
        fake = FakeVehicle(silent=True)
        transport = attach(fake)
        link = GcsLink(transport, clock=FakeClock(), dialect=dialect, heartbeat_period_s=None,
                       command_timeout_s=0.05, command_retries=0)
        link.start()
        transport.inject(fake.heartbeat(), fake.address)
        uav = await link.wait_vehicle(1, timeout_s=1.0)
        f = fake.codec.factory
        task = asyncio.create_task(uav.arm())
        await asyncio.sleep(0)
        wrong_cmd = f.command_ack_encode(dialect.MAV_CMD_DO_SET_MODE, 0, 0, 0, 255, 190)
        other_gcs = f.command_ack_encode(dialect.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 254, 190)
        for msg in (wrong_cmd, other_gcs):
            transport.inject(fake.packet(msg), fake.address)
        # an ACK claiming to come from our vehicle's id but from another address
        spoof = FakeVehicle(address=("10.9.9.9", 1))
        transport.inject(spoof.packet(spoof.codec.factory.command_ack_encode(
            dialect.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 255, 190)), spoof.address)
        with pytest.raises(CommandTimeout):
            await asyncio.wait_for(task, 2.0)
        assert link.conflict_count("address") == 1
        await link.close()

    asyncio.run(run())


def test_message_interval_and_setpoint_encoding() -> None:
    async def run() -> None:
        fake = FakeVehicle()
        link, uav = await _connected(fake)
        await asyncio.wait_for(uav.request_message_interval("ODOMETRY", 50.0), 2.0)
        c = fake.commands[-1]
        assert c.command == dialect.MAV_CMD_SET_MESSAGE_INTERVAL
        assert c.param1 == dialect.MAVLINK_MSG_ID_ODOMETRY and c.param2 == pytest.approx(20000)
        await uav.send_velocity_ned(1.5, -2.0, 0.25, 0.1)
        sp = [m for m in fake.received if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"][-1]
        assert sp.coordinate_frame == dialect.MAV_FRAME_LOCAL_NED
        assert (sp.target_system, sp.target_component) == (1, 1)
        assert (sp.vx, sp.vy, sp.vz) == pytest.approx((1.5, -2.0, 0.25))
        assert sp.yaw_rate == pytest.approx(0.1)
        used = {dialect.POSITION_TARGET_TYPEMASK_VX_IGNORE,
                dialect.POSITION_TARGET_TYPEMASK_VY_IGNORE,
                dialect.POSITION_TARGET_TYPEMASK_VZ_IGNORE,
                dialect.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE}
        ignored = {1, 2, 4, 64, 128, 256, 1024}
        assert all(sp.type_mask & bit == 0 for bit in used)
        assert all(sp.type_mask & bit for bit in ignored)
        await link.close()

    asyncio.run(run())
