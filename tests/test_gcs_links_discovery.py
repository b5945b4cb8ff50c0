"""Discovery by HEARTBEAT, conflicts, telemetry, subscriptions and health figures."""

from __future__ import annotations

import asyncio

import pytest
from pymavlink.dialects.v20 import common as dialect

from gcs.links import GcsLink, MockTransport, SigningConfig, VehicleNotFound, px4_custom_mode
from gcs.links.health import SequenceTracker, TimesyncRtt
from swarmlink import swarmtrack
from tests.support.links import KEY, FakeClock, FakeVehicle, attach

pytestmark = pytest.mark.unit


def _link(transport: MockTransport, clock: FakeClock | None = None, **kw: object) -> GcsLink:
    kw.setdefault("dialect", dialect)
    kw.setdefault("heartbeat_period_s", None)
    link = GcsLink(transport, clock=clock or FakeClock(), **kw)  # type: ignore[arg-type]
    link.start()
    return link


async def _settle() -> None:
    for _ in range(5):
        await asyncio.sleep(0)


def test_discovers_vehicles_and_reports_conflicts() -> None:
    async def run() -> None:
        transport = MockTransport()
        link = _link(transport, expected_systems={1, 2})
        a, b = FakeVehicle(1, address=("10.0.0.1", 1)), FakeVehicle(2, address=("10.0.0.2", 2))
        transport.inject(a.heartbeat(), a.address)
        transport.inject(b.heartbeat(), b.address)
        uavs = await link.wait_vehicles([1, 2], timeout_s=1.0)
        assert [u.address for u in uavs] == [a.address, b.address]
        # a second source claiming system 1 from another address
        impostor = FakeVehicle(1, address=("10.6.6.6", 6))
        for _ in range(3):
            transport.inject(impostor.heartbeat(), impostor.address)
        # a vehicle nobody expected, and someone using the GCS's own id
        stranger = FakeVehicle(7, address=("10.0.0.7", 7))
        transport.inject(stranger.heartbeat(), stranger.address)
        twin = FakeVehicle(255, address=("10.0.0.8", 8))
        transport.inject(twin.heartbeat(), twin.address)
        # telemetry from a system that never sent a HEARTBEAT
        ghost = FakeVehicle(9, address=("10.0.0.9", 9))
        transport.inject(ghost.packet(ghost.codec.factory.attitude_encode(0, 0, 0, 0, 0, 0, 0)),
                         ghost.address)
        await _settle()
        assert set(link.vehicles) == {1, 2}
        assert link.vehicles[1].address == a.address
        assert link.conflict_count("address") == 3
        assert link.vehicles[1].health().conflicts == 3
        assert link.conflict_count("unexpected_system") == 1
        assert link.conflict_count("own_system_id") == 1
        assert link.undiscovered_messages == 1
        conflict = link.conflicts[("address", 1, impostor.address)]
        assert conflict.known_address == a.address and conflict.count == 3
        with pytest.raises(VehicleNotFound):
            await link.wait_vehicle(3, timeout_s=0.02)
        await link.close()

    asyncio.run(run())


def test_the_simulators_system_is_passed_on_unrouted_not_reported() -> None:
    """The truth channel's link expects no vehicle; the simulator's own HEARTBEAT and messages
    there are no conflict and no undiscovered traffic (every e2e run warned of one)."""
    async def run() -> None:
        transport = MockTransport()
        link = _link(transport, expected_systems=(), unrouted_systems=(250,))
        unrouted = link.subscribe_unrouted("HEARTBEAT", "ATTITUDE")
        sim = FakeVehicle(250, address=("10.0.0.5", 5))
        transport.inject(sim.heartbeat(), sim.address)
        transport.inject(sim.packet(sim.codec.factory.attitude_encode(0, 0, 0, 0, 0, 0, 0)),
                         sim.address)
        stranger = FakeVehicle(7, address=("10.0.0.7", 7))
        transport.inject(stranger.heartbeat(), stranger.address)
        await _settle()
        assert not link.vehicles
        assert link.conflict_count("unexpected_system") == 1  # the stranger only
        assert link.undiscovered_messages == 0
        got = [(await unrouted.get(timeout_s=1.0)).get_type() for _ in range(2)]
        assert got == ["HEARTBEAT", "ATTITUDE"]
        await link.close()

    asyncio.run(run())


def test_telemetry_heartbeat_age_and_mode() -> None:
    async def run() -> None:
        clock = FakeClock(10.0)
        fake = FakeVehicle()
        transport = attach(fake)
        link = _link(transport, clock)
        transport.inject(fake.heartbeat(custom_mode=px4_custom_mode(6), base_mode=128 | 1),
                         fake.address)
        uav = await link.wait_vehicle(1, timeout_s=1.0)
        clock.t_s = 12.5
        assert uav.heartbeat_age_s == pytest.approx(2.5)
        assert uav.telemetry.armed is True and uav.telemetry.px4_mode == (6, 0)
        f = fake.codec.factory
        transport.inject(fake.packet(f.local_position_ned_encode(5, 1, 2, -3, 4, 5, 6)),
                         fake.address)
        await _settle()
        assert uav.telemetry.local_position_ned.x == 1
        assert uav.telemetry.received_at_s("LOCAL_POSITION_NED") == 12.5
        await link.close()

    asyncio.run(run())


def test_subscriptions_stream_radar_and_odometry_and_clean_up() -> None:
    async def run() -> None:
        transport = MockTransport()
        link = _link(transport, dialect=swarmtrack)
        fake = FakeVehicle()
        fake.codec = type(fake.codec)(swarmtrack, system_id=1, component_id=1)
        transport.inject(fake.heartbeat(), fake.address)
        uav = await link.wait_vehicle(1, timeout_s=1.0)
        f = fake.codec.factory
        radar = f.swarmtrack_radar_encode(1000, 0, 120.0, 0.5, -0.7, 0.01, 3e-4, 3e-4)
        odo = f.odometry_encode(1000, 1, 12, 1, 2, -300, [1, 0, 0, 0], 20, 0, 0, 0, 0, 0,
                                [float("nan")] * 21, [float("nan")] * 21)
        async with link.subscribe("SWARMTRACK_RADAR", "ODOMETRY") as all_stream:
            stream = uav.messages("SWARMTRACK_RADAR")
            # an async generator subscribes when first iterated: start it before the traffic
            pending = asyncio.ensure_future(stream.__anext__())
            await _settle()
            for msg in (radar, odo, f.attitude_encode(0, 0, 0, 0, 0, 0, 0), radar):
                transport.inject(fake.packet(msg), fake.address)
            first = await asyncio.wait_for(pending, 1.0)
            assert first.get_type() == "SWARMTRACK_RADAR" and first.range_m == 120.0
            got = [await all_stream.get(timeout_s=1.0) for _ in range(3)]
            assert [m.get_type() for m in got] == ["SWARMTRACK_RADAR", "ODOMETRY",
                                                  "SWARMTRACK_RADAR"]
            await stream.aclose()
        assert len(uav._subscribers) == 0 and len(link._subscribers) == 0
        await link.close()

    asyncio.run(run())


def test_gcs_heartbeat_sent_periodically_to_vehicles() -> None:
    async def run() -> None:
        fake = FakeVehicle()
        transport = attach(fake)
        link = _link(transport, heartbeat_period_s=0.01)
        await asyncio.sleep(0.05)
        assert link.heartbeats_sent >= 3
        beats = [m for m in fake.received if m.get_type() == "HEARTBEAT"]
        assert beats and beats[0].type == dialect.MAV_TYPE_GCS
        await link.close()

    asyncio.run(run())


def test_loss_from_sequence_gaps_with_wraparound() -> None:
    tracker = SequenceTracker()
    for seq in [250, 251, 253, 254, 255, 0, 3, 3, 4]:  # lost 252, 1, 2; one duplicate
        tracker.observe(1, 1, seq)
    for seq in [10, 11, 12]:
        tracker.observe(1, 25, seq)
    s = tracker.sources[(1, 1)]
    assert (s.received, s.lost, s.duplicates) == (8, 3, 1)
    assert s.loss_fraction == pytest.approx(3 / 11)
    assert tracker.totals(1).received == 11 and tracker.totals(1).lost == 3
    tracker.observe(1, 1, 200)  # a jump of 195: restart, not 195 losses
    assert tracker.sources[(1, 1)].restarts == 1 and tracker.sources[(1, 1)].lost == 3


def test_loss_seen_by_the_link_when_packets_are_dropped() -> None:
    async def run() -> None:
        transport = MockTransport()
        link = _link(transport)
        fake = FakeVehicle()
        frames = [fake.heartbeat() for _ in range(300)]
        for i, frame in enumerate(frames):
            if i % 10 != 5:
                transport.inject(frame, fake.address)
        await link.wait_vehicle(1, timeout_s=1.0)
        for _ in range(50):
            await asyncio.sleep(0)
        h = link.vehicles[1].health()
        assert h.packets_received == 270 and h.packets_lost == 30
        assert h.loss_fraction == pytest.approx(0.1)
        await link.close()

    asyncio.run(run())


def test_rtt_from_timesync() -> None:
    rtt = TimesyncRtt()
    ts1 = rtt.request(1_000_000_000)
    assert rtt.response(999, 1_000_000_500) is None  # not ours
    assert rtt.response(ts1, 1_020_000_000) == pytest.approx(0.02)

    async def run() -> None:
        clock = FakeClock(50.0)
        fake = FakeVehicle()
        transport = attach(fake)

        def delayed(datagram):  # type: ignore[no-untyped-def]
            clock.t_s += 0.03  # the round trip takes 30 ms by the link's clock
            return fake.handler(datagram)

        transport._handler = delayed
        link = _link(transport, clock)
        transport.inject(fake.heartbeat(), fake.address)
        uav = await link.wait_vehicle(1, timeout_s=1.0)
        await uav.send_timesync()
        await _settle()
        assert uav.health().rtt_s == pytest.approx(0.03, abs=1e-6)
        # the vehicle asks: the GCS answers with its clock and the vehicle's ts1
        transport.inject(fake.packet(fake.codec.factory.timesync_encode(0, 777)), fake.address)
        await _settle()
        answer = [m for m in fake.received if m.get_type() == "TIMESYNC" and m.tc1 != 0]
        assert answer and answer[-1].ts1 == 777
        await link.close()

    asyncio.run(run())


def test_link_with_signing_required_counts_unsigned() -> None:
    async def run() -> None:
        transport = MockTransport()
        link = _link(transport, signing=SigningConfig(KEY))
        plain = FakeVehicle(2, address=("10.0.0.2", 2))
        signed = FakeVehicle(1, address=("10.0.0.1", 1), signing=SigningConfig(KEY, link_id=1))
        transport.inject(plain.heartbeat(), plain.address)
        transport.inject(signed.heartbeat(), signed.address)
        uav = await link.wait_vehicle(1, timeout_s=1.0)
        await _settle()
        assert set(link.vehicles) == {1}
        assert link.rejections().unsigned == 1
        await uav.send_velocity_ned(1, 0, 0, 0)
        assert transport.sent[-1].data[2] & 0x01  # outgoing signed
        await link.close()

    asyncio.run(run())


def test_garbage_on_the_link_is_counted_and_link_survives() -> None:
    async def run() -> None:
        transport = MockTransport()
        link = _link(transport)
        fake = FakeVehicle()
        transport.inject(b"\xfd\x09\x00", fake.address)  # truncated
        transport.inject(b"hello world", fake.address)
        bad = bytearray(fake.heartbeat())
        bad[12] ^= 0x55
        transport.inject(bytes(bad), fake.address)
        transport.inject(fake.heartbeat(), fake.address)
        uav = await link.wait_vehicle(1, timeout_s=1.0)
        await _settle()
        r = link.rejections()
        assert r.truncated == 1 and r.garbage == 1 and r.bad_crc == 1
        assert uav.health().rejected_frames == 3 and link.handler_errors == 0
        await link.close()

    asyncio.run(run())
