"""The tlog writer: pymavlink reads back every packet, both directions, with timestamps."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as dialect

from gcs.links import GcsLink, MavCodec
from gcs.records import TlogWriter, read_tlog_records
from tests.support.links import FakeClock, FakeVehicle, attach

pytestmark = pytest.mark.unit


def _read_with_mavutil(path: Path, monkeypatch: pytest.MonkeyPatch) -> list:  # type: ignore[type-arg]
    monkeypatch.setenv("MAVLINK20", "1")
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path), dialect="common")
    msgs = []
    try:
        while (m := log.recv_match()) is not None:
            if m.get_type() != "BAD_DATA":
                msgs.append(m)
    finally:
        log.close()
    return msgs


def test_round_trip_through_pymavlink(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    gcs = MavCodec(dialect)
    uav = MavCodec(dialect, system_id=1, component_id=1)
    path = tmp_path / "run.tlog"
    sent = []
    with TlogWriter(path) as tlog:
        for i in range(200):
            a = gcs.pack(gcs.factory.heartbeat_encode(6, 8, 0, 0, 4))
            b = uav.pack(uav.factory.attitude_encode(i, 0.1, 0.2, 0.3, 0, 0, 0))
            tlog.write(a, t_us=1_700_000_000_000_000 + 1000 * i)
            tlog.write(b, t_us=1_700_000_000_000_500 + 1000 * i)
            sent += [a, b]
    msgs = _read_with_mavutil(path, monkeypatch)
    assert len(msgs) == 400
    assert [bytes(m.get_msgbuf()) for m in msgs] == sent
    assert msgs[1].get_type() == "ATTITUDE" and msgs[1].get_srcSystem() == 1
    assert msgs[0]._timestamp == pytest.approx(1_700_000_000.0)
    assert [p for _t, p in read_tlog_records(path)] == sent


def test_link_records_both_directions(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    async def run(path: Path) -> None:
        fake = FakeVehicle()
        transport = attach(fake)
        link = GcsLink(transport, clock=FakeClock(), dialect=dialect, heartbeat_period_s=None)
        with TlogWriter(path) as tlog:
            link.add_packet_sink(tlog)
            link.start()
            transport.inject(fake.heartbeat(), fake.address)
            uav = await link.wait_vehicle(1, timeout_s=1.0)
            await asyncio.wait_for(uav.arm(), 2.0)
            await link.close()

    path = tmp_path / "link.tlog"
    asyncio.run(run(path))
    types = [(m.get_type(), m.get_srcSystem()) for m in _read_with_mavutil(path, monkeypatch)]
    assert types == [("HEARTBEAT", 1), ("COMMAND_LONG", 255), ("COMMAND_ACK", 1)]
