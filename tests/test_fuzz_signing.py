"""Signing under attack, end to end over UDP (real time, every link signed):

- a genuine signed setpoint the station sent, taken from its own tlog and replayed to the
  vehicle, is rejected (signature counters of the emulator's API link);
- a second system claiming vehicle 2's id — signed with the right key (a misconfigured
  vehicle), and unsigned (a rogue) — is detected: the station keeps vehicle 2 at its address,
  counts the ``address`` conflict in the link and in vehicle 2's ``health()`` and the store's
  link figures, and counts the unsigned frames as rejections;
- the key appears nowhere: not in the logs (DEBUG), the tlog, the SQLite store, the
  emulators' output files or JSON lines, nor the station's summary (raw, hex, base64).

And, without sockets, that a forged far-future timestamp does not silence a signed stream."""

from __future__ import annotations

import asyncio
import base64
import json
import logging
import socket
from pathlib import Path
from typing import Any

import pytest

from gcs.links.codec import MavCodec, SigningConfig
from gcs.records import read_tlog_records, rows
from gcs.station import GroundStation
from swarmlink import swarmtrack as mavlink
from swarmtrack.launch import free_base_port, launch_sim
from tests.support.station import events, run_station
from vehicle_sim.signing import wall_timestamp

pytestmark = pytest.mark.integration

KEY = bytes.fromhex("c0ffee00" * 4 + "0badf00d" * 4)
DURATION_S = 10.0
REPLAYS = 20


class _Buf:
    def __init__(self) -> None:
        self.data = b""

    def write(self, b: bytes) -> None:
        self.data = bytes(b)


def _signed_mav(sysid: int, compid: int, link_id: int) -> tuple[Any, _Buf]:
    out = _Buf()
    mav = mavlink.MAVLink(out, sysid, compid)
    mav.signing.secret_key = KEY
    mav.signing.sign_outgoing = True
    mav.signing.link_id = link_id
    mav.signing.timestamp = wall_timestamp()
    return mav, out


def _setpoints_to(tlog: Path, system_id: int) -> list[bytes]:
    """Signed SET_POSITION_TARGET_LOCAL_NED packets the station sent to ``system_id``."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    out = []
    for _t, packet in read_tlog_records(tlog):
        for m in parser.parse_buffer(packet) or []:
            if (m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and m.get_srcSystem() == 255
                    and m.target_system == system_id and packet[2] & 0x01):
                out.append(packet)
    return out


@pytest.fixture(scope="module")
def attacked(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    tmp = tmp_path_factory.mktemp("signed_attack")
    key_file = tmp / "key"
    key_file.write_text(KEY.hex())
    base = free_base_port(3)
    found: dict[str, Any] = {}
    log_file = tmp / "station.log"
    handler = logging.FileHandler(log_file)
    handler.setLevel(logging.DEBUG)
    root = logging.getLogger()
    old_level = root.level
    root.addHandler(handler)
    root.setLevel(logging.DEBUG)

    async def side(station: GroundStation) -> None:
        assert station.config.mission_dir is not None
        tlog = station.config.mission_dir / "mission.tlog"
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        insider, ibuf = _signed_mav(2, 1, link_id=9)
        rogue = mavlink.MAVLink(_Buf(), 2, 1)
        try:
            while (station.fusion.now_s or 0.0) < 4.0 or len(station.members) < 3:
                await asyncio.sleep(0.05)
            assert station.tlog is not None
            station.tlog.flush()
            found["replayed"] = old = _setpoints_to(tlog, 1)[-1]
            await asyncio.sleep(0.5)  # newer setpoints have reached the vehicle since
            for _ in range(REPLAYS):
                sock.sendto(old, ("127.0.0.1", base + 40))  # vehicle 1's API listen port
                await asyncio.sleep(0.01)
            # a second system claiming system 2, to the station's port for vehicle 2
            while True:
                insider.heartbeat_send(2, 12, 0, 0, 4)
                sock.sendto(ibuf.data, ("127.0.0.1", base + 1))
                rogue.heartbeat_send(2, 12, 0, 0, 4)
                sock.sendto(rogue.file.data, ("127.0.0.1", base + 1))
                await asyncio.sleep(0.1)
        finally:
            sock.close()

    sim_out = tmp / "sim"
    try:
        with launch_sim("paper", base, ["--duration", "0", "--signing-key", str(key_file),
                                        "--out", str(sim_out)]) as sim:
            station, summary = run_station(base, DURATION_S, tmp / "mission", side=side,
                                           signing_key=KEY, discover_timeout_s=20.0)
        lines = list(sim.events.queue)
    finally:
        root.removeHandler(handler)
        root.setLevel(old_level)
        handler.close()
    return {"station": station, "summary": summary, "sim_out": sim_out, "tmp": tmp,
            "mission": tmp / "mission", "log": log_file, "sim_lines": lines, **found}


@pytest.mark.slow
def test_replayed_signed_setpoint_rejected(attacked: dict[str, Any]) -> None:
    assert attacked["summary"]["end_reason"] == "duration"
    links = json.loads((attacked["sim_out"] / "summary.json").read_text())["links"]
    # every replay rejected (timestamp not newer than the stream's); the others saw none
    assert links["api1"]["rx_signature_rejects"] >= REPLAYS
    assert links["api2"]["rx_signature_rejects"] == 0
    assert links["api3"]["rx_signature_rejects"] == 0
    assert not events(attacked["station"], "vehicle_left_formation")


@pytest.mark.slow
def test_second_system_with_same_id_detected(attacked: dict[str, Any]) -> None:
    station = attacked["station"]
    link = station.links[1]
    vehicle = link.vehicles[2]
    assert sorted(link.vehicles) == [2]
    assert vehicle.address[1] != 0 and link.conflict_count("address") >= 20
    conflict = next(c for c in link.conflicts.values() if c.kind == "address")
    assert conflict.system_id == 2 and conflict.known_address == vehicle.address
    assert vehicle.health().conflicts >= 20
    assert link.rejections().unsigned >= 20  # the rogue that cannot sign
    figures = rows(attacked["mission"] / "mission.sqlite", "link_figures", 1)
    assert max(r["conflicts"] for r in figures if r["vehicle_id"] == 2) > 0
    assert max(r["conflicts"] for r in figures if r["vehicle_id"] != 2) == 0
    assert not events(station, "vehicle_left_formation")
    assert not events(station, "target_lost")


@pytest.mark.slow
def test_key_in_no_log(attacked: dict[str, Any]) -> None:
    needles = {KEY, KEY.hex().encode(), KEY.hex().upper().encode(), base64.b64encode(KEY),
               base64.urlsafe_b64encode(KEY), base64.b64encode(KEY).rstrip(b"=")}
    files = [attacked["log"], *attacked["mission"].iterdir(), *attacked["sim_out"].iterdir()]
    assert any(f.name == "mission.tlog" for f in files)
    assert attacked["log"].stat().st_size > 0
    blobs = [f.read_bytes() for f in files if f.is_file()]
    blobs.append(json.dumps(attacked["sim_lines"]).encode())
    blobs.append(json.dumps(attacked["summary"]).encode())
    for blob in blobs:
        for needle in needles:
            assert needle not in blob


def test_forged_timestamp_does_not_poison_the_stream() -> None:
    """pymavlink's own check records a frame's timestamp before it checks the signature;
    ``swarmlink.signing`` verifies the HMAC first, for the station and the emulators."""
    codec = MavCodec(signing=SigningConfig(KEY, link_id=0))
    vehicle, out = _signed_mav(1, 1, link_id=3)
    peer = ("127.0.0.1", 5000)

    def genuine() -> bytes:
        vehicle.heartbeat_send(2, 12, 0, 0, 4)
        return out.data

    assert len(codec.unpack(genuine(), peer)) == 1
    forged = bytearray(genuine())
    forged[-12:-6] = (2**48 - 1).to_bytes(6, "little")  # far-future timestamp, bad signature
    assert codec.unpack(bytes(forged), peer) == []
    assert len(codec.unpack(genuine(), peer)) == 1
