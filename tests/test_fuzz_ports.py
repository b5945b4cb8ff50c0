"""Hostile datagrams on every UDP port the ground station and the emulators listen on.

A signed, real-time session (emulators → impairment proxy → station) runs in a thread while
hypothesis sends random and mutated MAVLink frames — bytes flipped,
truncated, wrong CRC, other system/component/message ids with the CRC recomputed, absurd field
values (NaN, ±inf, 1e38, huge integers), v1 frames, random bytes, several frames glued — to
the station's vehicle ports ``B+k`` and simulator port ``B−20`` and to the emulators' API
``B+40+k``, GCS ``B+4030+k`` and simulator ``B−19`` listen ports.

Nothing may crash or change: the mission runs to its end with all three vehicles, the same
vehicle addresses, no conflict on them, no target loss, no failsafe, a normal estimation
error; every port counted what it threw away (station: ``Rejections`` per link; emulators:
the link counters in ``summary.json``). Rejections from a vehicle's own address show in its
``health()`` (``tests/test_faults_cut.py`` corrupts one vehicle's datagrams at the proxy).

Not done here: corrupting the vehicles' *signed* datagrams in flight. pymavlink's
``check_signature`` stores a frame's timestamp before it checks the signature, so one frame
with a forged high timestamp makes every later genuine frame of that stream "old" — see
``tests/test_fuzz_signing.py::test_forged_timestamp_does_not_poison_the_stream``."""

from __future__ import annotations

import asyncio
import json
import math
import socket
import struct
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs.station import GroundStation
from swarmlink import swarmtrack as mavlink
from swarmtrack.impair import CLEAN, ImpairmentProxy
from tests.support.faults import PROXY_OFFSET, launch_proxied_sim, proxied_base_port
from tests.support.station import events, run_station

pytestmark = pytest.mark.integration

KEY = bytes(range(100, 132))
DURATION_S = 24.0
EXAMPLES = 300


class _Buf:
    def __init__(self) -> None:
        self.data = b""

    def write(self, b: bytes) -> None:
        self.data = bytes(b)


def _frame(sysid: int, compid: int, build: Any, v1: bool = False) -> bytes:
    out = _Buf()
    build(mavlink.MAVLink(out, sysid, compid), v1)
    return out.data


floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32),
                   st.sampled_from([math.nan, math.inf, -math.inf, 1e38, -1e38, 0.0]))
u8 = st.integers(0, 255)


@st.composite
def valid_frames(draw: st.DrawFn) -> bytes:
    """A well-formed (unsigned) frame of a message the peers care about, absurd values."""
    sysid = draw(st.sampled_from([1, 2, 3, 250, 255, 0, draw(u8)]))
    compid = draw(st.sampled_from([1, 190, 25, draw(u8)]))
    f = [draw(floats) for _ in range(12)]
    kind = draw(st.integers(0, 8))
    builders = [
        lambda m, v1: m.heartbeat_send(draw(u8), draw(u8), draw(u8),
                                       draw(st.integers(0, 2**32 - 1)), draw(u8),
                                       force_mavlink1=v1),
        lambda m, v1: m.set_position_target_local_ned_send(
            0, draw(u8), 1, 1, 0b0000_1111_1100_0111, *f[:9], f[9], f[10], force_mavlink1=v1),
        lambda m, v1: m.command_long_send(draw(u8), 1, draw(st.sampled_from(
            [mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_DO_SET_MODE,
             mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
             draw(st.integers(0, 65535))])), 0, *f[:7], force_mavlink1=v1),
        lambda m, v1: m.odometry_send(draw(st.integers(0, 2**64 - 1)), 1, 8, *f[:3],
                                  [f[3], f[4], f[5], f[6]], *f[7:10], *f[:3],
                                  [f[11]] * 21, [f[10]] * 21),
        lambda m, v1: m.swarmtrack_sim_step_send(draw(st.integers(0, 2**64 - 1)),
                                                 draw(st.integers(0, 2**32 - 1)),
                                                 draw(st.integers(0, 2**32 - 1)), draw(u8)),
        lambda m, v1: m.swarmtrack_sim_step_ack_send(draw(st.integers(0, 2**32 - 1)),
                                                     draw(u8)),
        lambda m, v1: m.param_set_send(draw(u8), 1, b"COM_OF_LOSS_T", f[0], 9),
        lambda m, v1: m.timesync_send(draw(st.integers(-2**63, 2**63 - 1)),
                                      draw(st.integers(-2**63, 2**63 - 1))),
        lambda m, v1: m.swarmtrack_target_truth_send(draw(st.integers(0, 2**64 - 1)), 0,
                                                     *f[:8]),
    ]
    return _frame(sysid, compid, builders[kind], v1=draw(st.booleans()) and kind in (0, 1, 2))


def _with_crc(frame: bytearray, crc_extra: int) -> bytes:
    """``frame`` (v2, unsigned) with its checksum recomputed for ``crc_extra``."""
    from pymavlink.generator.mavcrc import x25crc

    body = bytes(frame[1:10 + frame[1]])
    crc = x25crc(body)
    crc.accumulate(bytes([crc_extra]))
    return bytes(frame[:10 + frame[1]]) + struct.pack("<H", crc.crc)


@st.composite
def hostile(draw: st.DrawFn) -> bytes:
    """Random bytes, or a valid frame mutated one of several ways, or several glued."""
    how = draw(st.sampled_from(["valid", "flip", "truncate", "crc", "ids", "msgid", "random",
                                "glued"]))
    if how == "random":
        return draw(st.binary(min_size=0, max_size=300))
    data = bytearray(draw(valid_frames()))
    v2 = data[0] == 0xFD
    if how == "flip":
        for _ in range(draw(st.integers(1, 4))):
            data[draw(st.integers(0, len(data) - 1))] ^= draw(st.integers(1, 255))
    elif how == "truncate":
        data = data[:draw(st.integers(0, len(data) - 1))]
    elif how == "crc":
        data[-1] ^= draw(st.integers(1, 255))
    elif how == "ids" and v2:
        data[5], data[6] = draw(u8), draw(u8)  # another system / component, CRC still right
        data = bytearray(_with_crc(data, _crc_extra(data)))
    elif how == "msgid" and v2:
        msgid = draw(st.integers(0, 2**24 - 1))
        data[7:10] = msgid.to_bytes(3, "little")
        data = bytearray(_with_crc(data, draw(u8)))
    elif how == "glued":
        data += draw(st.binary(max_size=20)) + draw(valid_frames())
    return bytes(data)


def _crc_extra(frame: bytearray) -> int:
    msgid = int.from_bytes(frame[7:10], "little")
    return int(mavlink.mavlink_map[msgid].crc_extra)


@pytest.mark.slow
def test_fuzz_every_port(tmp_path: Path) -> None:
    key_file = tmp_path / "key"
    key_file.write_text(KEY.hex())
    base = proxied_base_port()
    station_ports = [base + k for k in range(3)] + [base - 20]
    sim_ports = ([base + 40 + k for k in range(3)] + [base + 4030 + k for k in range(3)]
                 + [base - 19])
    proxy = ImpairmentProxy.for_vehicles([base + PROXY_OFFSET + k for k in range(3)],
                                         [base + k for k in range(3)],
                                         CLEAN, seed=11)
    holder: dict[str, Any] = {}
    ready = threading.Event()

    async def side(station: GroundStation) -> None:
        holder["station"], holder["loop"] = station, asyncio.get_running_loop()
        async with proxy:
            while (station.fusion.now_s or 0.0) < 6.0 or len(station.members) < 3:
                await asyncio.sleep(0.05)
            holder["addresses"] = {i: station.uav(i).address for i in range(3)}  # type: ignore[union-attr]
            ready.set()
            await asyncio.Event().wait()

    def run() -> None:
        try:
            holder["result"] = run_station(base, DURATION_S, tmp_path / "mission", side=side,
                                           signing_key=KEY, discover_timeout_s=20.0)
        finally:
            ready.set()

    sim_out = tmp_path / "sim"
    sent = {"datagrams": 0}
    with launch_proxied_sim(base, ["--signing-key", str(key_file), "--out", str(sim_out)]) as sim:
        thread = threading.Thread(target=run, daemon=True)
        thread.start()
        assert ready.wait(60) and "addresses" in holder, "the station did not start"
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

        @settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize=True,
                  suppress_health_check=list(HealthCheck))
        @given(hostile())
        def fuzz(data: bytes) -> None:
            for port in station_ports + sim_ports:
                sock.sendto(data, ("127.0.0.1", port))
            sent["datagrams"] += 1
            time.sleep(0.003)

        try:
            fuzz()
        finally:
            sock.close()
        thread.join(120)
        assert not thread.is_alive()
        alive = sim.proc.poll() is None
        statustexts = [e for e in list(sim.events.queue) if e.get("event") == "statustext"]
    assert alive, "an emulator process died"
    station, summary = holder["result"]
    assert sent["datagrams"] == EXAMPLES
    # no crash, no state change
    assert summary["end_reason"] == "duration"
    assert not events(station, "vehicle_left_formation")
    assert not events(station, "target_lost")
    assert not [e for e in statustexts if "Failsafe" in e["text"]], statustexts
    assert sorted(station.links) == [0, 1, 2]
    for i, link in station.links.items():
        assert sorted(link.vehicles) == [i + 1]
        assert link.vehicles[i + 1].address == holder["addresses"][i]
        assert link.vehicles[i + 1].conflicts == 0
        assert link.handler_errors == 0
    assert summary["estimation_error_rms_m"] <= 3.0
    # every station port counted what it rejected; the fuzzer's frames are all unsigned
    for link in [*station.links.values(), station.sim_link]:
        assert link is not None
        r = link.rejections()
        assert r.total >= EXAMPLES * 0.9, r
        assert r.unsigned > EXAMPLES * 0.2 and r.bad_crc > 0 and r.garbage > 0, r
    for i in range(3):
        uav = station.uav(i)
        assert uav is not None
        health = uav.health()
        # nothing of the vehicle's own was refused; the fuzzer's frames are in its link's
        # figures, whoever sent them (they used to be left out)
        assert station.links[i].codec.rejections(uav.address).total == 0
        assert health.conflicts == 0, health
        assert health.rejected_frames == station.links[i].rejections().total > 0, health
    # every emulator port counted its rejections too (signature: unsigned protected messages)
    links = json.loads((sim_out / "summary.json").read_text())["links"]
    for name in ["api1", "api2", "api3", "gcs1", "gcs2", "gcs3", "sim"]:
        s = links[name]
        assert s["rx_bad_frames"] + s["rx_garbage_bytes"] > EXAMPLES * 0.3, (name, s)
        assert s["rx_signature_rejects"] > 10, (name, s)
