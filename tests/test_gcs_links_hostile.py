"""Hostile senders on a vehicle's link (issue 14, "What broke" 3, 5, 8): what anyone can
send is bounded in memory, counted per reason and reported in the vehicle's health, and a
signed frame replayed from another address is still a replay."""

from __future__ import annotations

import asyncio
import gc
import tracemalloc

import pytest
from pymavlink.dialects.v20 import common as dialect

from gcs.links import GcsLink
from gcs.links.codec import MAX_PEERS, MavCodec, SigningConfig
from gcs.links.fake import MockTransport
from tests.support.links import KEY, FakeClock, FakeVehicle

pytestmark = pytest.mark.unit


def _hb(codec: MavCodec) -> bytes:
    return codec.pack(codec.factory.heartbeat_encode(2, 12, 0, 0, 4))


def test_a_signed_frame_replayed_from_another_address_is_rejected() -> None:
    rx = MavCodec(dialect, signing=SigningConfig(KEY))
    tx = MavCodec(dialect, system_id=1, component_id=1, signing=SigningConfig(KEY, link_id=1))
    frame = _hb(tx)
    assert len(rx.unpack(frame, ("10.0.0.2", 14580))) == 1
    assert rx.unpack(frame, ("10.9.9.9", 18570)) == []  # the same frame, another port
    assert rx.rejections().replay == 1 and rx.rejections().bad_signature == 0
    assert len(rx.unpack(_hb(tx), ("10.9.9.9", 18570))) == 1  # a fresh frame is fine


def test_sixty_thousand_senders_keep_the_codec_bounded() -> None:
    codec = MavCodec(dialect)
    vehicle = MavCodec(dialect, system_id=1, component_id=1)
    for k in range(2000):  # warm up: the allocator's first growth is not the codec's
        codec.unpack(b"garbage", ("10.1.0.0", k))
    gc.collect()
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    for k in range(60_000):
        codec.unpack(b"garbage", (f"10.{k // 65536 + 2}.{k // 256 % 256}.{k % 256}", 9999))
        if k % 100 == 0:
            assert len(codec.unpack(_hb(vehicle), ("10.0.0.2", 14580))) == 1
    gc.collect()
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    # what the codec and its pymavlink parsers hold (other tests' threads may allocate too)
    mine = [tracemalloc.Filter(True, "*pymavlink*"), tracemalloc.Filter(True, "*gcs/links*")]
    grown = sum(s.size_diff for s in after.filter_traces(mine).compare_to(
        before.filter_traces(mine), "filename"))
    assert codec.peers_tracked <= MAX_PEERS
    assert codec.rejections().garbage == 62_000  # every one counted, evicted senders too
    assert grown < 10 * 2**20, f"{grown / 2**20:.1f} MiB"


def test_rejections_from_any_sender_are_in_the_vehicles_health() -> None:
    async def run() -> None:
        transport = MockTransport()
        link = GcsLink(transport, clock=FakeClock(), dialect=dialect, heartbeat_period_s=None,
                       signing=SigningConfig(KEY))
        link.start()
        signed = FakeVehicle(1, address=("10.0.0.1", 1), signing=SigningConfig(KEY, link_id=1))
        transport.inject(signed.heartbeat(), signed.address)
        uav = await link.wait_vehicle(1, timeout_s=1.0)
        attacker = ("10.6.6.6", 6)
        for _ in range(5):
            transport.inject(b"\x00garbage", attacker)
        transport.inject(FakeVehicle(1).heartbeat(), attacker)  # unsigned
        forged = FakeVehicle(1, signing=SigningConfig(bytes(32), link_id=1))
        transport.inject(forged.heartbeat(), attacker)
        for _ in range(10):
            await asyncio.sleep(0)
        health = uav.health()
        reasons = dict(health.rejected_by_reason)
        assert reasons["garbage"] == 5 and reasons["unsigned"] == 1
        assert reasons["bad_signature"] == 1
        assert health.rejected_frames == sum(reasons.values()) == 7
        await link.close()

    asyncio.run(run())


def test_an_emulators_links_share_their_signing_timestamps() -> None:
    from swarmlink import swarmtrack as mavlink
    from swarmlink.signing import harden
    from vehicle_sim.signing import Signing

    signing = Signing(KEY)
    api, gcs_link = (harden(mavlink.MAVLink(None, 1, 1)) for _ in range(2))
    for link_id, mav in enumerate((api, gcs_link)):
        signing.setup(mav, link_id, signing.initial_timestamp())
        mav.robust_parsing = True
    station = MavCodec(mavlink, signing=SigningConfig(KEY, link_id=0))
    frame = station.pack(station.factory.command_long_encode(1, 1, 176, 0, 1, 0, 0, 0, 0, 0, 0))
    assert [m.get_type() for m in api.parse_buffer(frame) or []] == ["COMMAND_LONG"]
    replayed = gcs_link.parse_buffer(frame) or []
    assert [m.get_type() for m in replayed] == ["BAD_DATA"]  # DO_SET_MODE again: refused


class WallClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _linked(signing: SigningConfig | None) -> tuple[GcsLink, MockTransport, WallClock]:
    transport = MockTransport()
    wall = WallClock()
    link = GcsLink(transport, clock=FakeClock(), dialect=dialect, heartbeat_period_s=None,
                   signing=signing, wall_clock=wall)
    link.start()
    return link, transport, wall


def test_a_signed_vehicle_is_rebound_once_its_old_address_is_silent() -> None:
    async def run() -> None:
        link, transport, _wall = _linked(SigningConfig(KEY))
        v = FakeVehicle(1, address=("10.0.0.1", 1000), signing=SigningConfig(KEY, link_id=1))
        transport.inject(v.heartbeat(), v.address)
        uav = await link.wait_vehicle(1, timeout_s=1.0)
        moved = ("10.0.0.1", 2000)  # the proxy in between restarted on a new port
        transport.inject(v.heartbeat(), moved)  # the old address spoke just now: a duplicate
        for _ in range(5):
            await asyncio.sleep(0)
        assert uav.address == v.address and link.conflict_count("address") == 1
        _wall.t += 1.6  # the old address fell silent; signed frames need only 1.5 s of it
        transport.inject(v.heartbeat(), moved)
        for _ in range(5):
            await asyncio.sleep(0)
        assert uav.address == moved and [r.reason for r in link.rebinds] == ["signed"]
        await uav.send_velocity_ned(1, 0, 0, 0)
        assert transport.sent[-1].peer == moved
        await link.close()

    asyncio.run(run())


def test_an_unsigned_vehicle_is_rebound_only_after_its_address_fell_silent() -> None:
    async def run() -> None:
        link, transport, wall = _linked(None)
        v = FakeVehicle(1, address=("10.0.0.1", 1000))
        transport.inject(v.heartbeat(), v.address)
        uav = await link.wait_vehicle(1, timeout_s=1.0)
        other = ("10.6.6.6", 6666)
        wall.t += 1.0
        transport.inject(FakeVehicle(1).heartbeat(), other)  # the old address spoke 1 s ago
        for _ in range(5):
            await asyncio.sleep(0)
        assert uav.address == v.address and link.conflict_count("address") == 1
        wall.t += 3.0  # silent for 4 s: the heartbeat timeout has passed
        transport.inject(FakeVehicle(1).heartbeat(), other)
        for _ in range(5):
            await asyncio.sleep(0)
        assert uav.address == other and [r.reason for r in link.rebinds] == ["silent"]
        await link.close()

    asyncio.run(run())


def test_the_station_reports_each_rebinding_once() -> None:
    from gcs.links.link import Rebind
    from gcs.station import GroundStation, StationConfig
    from planner.config import load_scenario

    station = GroundStation(load_scenario("scenarios/paper.toml"), StationConfig.local(3))

    class Link:
        rebinds = [Rebind(2, ("a", 1), ("a", 2), 5.0, "signed")]

    station.links = {1: Link()}  # type: ignore[dict-item]
    station.report_rebinds()
    station.report_rebinds()
    events = [e for e in station._pending_events if e[1] == "vehicle_rebound"]
    assert len(events) == 1 and events[0][2]["system_id"] == 2
