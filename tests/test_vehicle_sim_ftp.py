"""Issue 18, without sockets: MAVLink FTP and component metadata, the MAVLink 2 handshake
(PROTOCOL_VERSION), reboot, flight information, and RTL to the closest rally point
(``vehicle_sim/ftp.py``, ``vehicle_sim/component_metadata.py``, ``vehicle_sim/protocol.py``,
``vehicle_sim/vehicle.py``).
"""

from __future__ import annotations

import json
import struct
import zlib
from typing import Any

import numpy as np
import pytest

from planner.config import load_scenario
from planner.frames import enu_to_geodetic
from swarmlink import px4 as modes
from swarmlink import swarmtrack as M
from vehicle_sim import ftp
from vehicle_sim.component_metadata import GENERAL_PATH, PARAMETERS_PATH
from vehicle_sim.link import StreamSchedule
from vehicle_sim.mission import MissionItem
from vehicle_sim.protocol import VehicleNode
from vehicle_sim.telemetry import TelemetryBuilder
from vehicle_sim.vehicle import ACCEPTED, DENIED, REBOOT_S, UNSUPPORTED, Vehicle

pytestmark = pytest.mark.unit

SC = load_scenario("scenarios/paper.toml")
GCS = (245, 190)


class _Endpoint:
    """What VehicleNode needs of a link: ``send`` (recorded) and its stream schedule."""

    def __init__(self) -> None:
        self.sent: list[Any] = []
        self.streams = StreamSchedule()

    def send(self, msg: Any, src_component: int | None = None) -> None:
        self.sent.append(msg)

    def take(self, kind: str | None = None) -> list[Any]:
        out, self.sent = self.sent, []
        return [m for m in out if kind is None or m.get_type() == kind]


def _node(scenario: Any = SC) -> tuple[VehicleNode, _Endpoint]:
    v = Vehicle(scenario, 0, np.random.default_rng(0), np.random.default_rng(1))
    v.noise = np.zeros(3)
    api, gcs = _Endpoint(), _Endpoint()
    node = VehicleNode(v, TelemetryBuilder(scenario, v), api, gcs)  # type: ignore[arg-type]
    return node, api


def _from_gcs(msg: Any) -> Any:
    msg._header.srcSystem, msg._header.srcComponent = GCS
    return msg


def _command(node: VehicleNode, ep: _Endpoint, cmd: int, *params: float,
             t_s: float = 0.0) -> tuple[int, list[Any]]:
    p = list(params) + [0.0] * (7 - len(params))
    node.handle(ep, _from_gcs(M.MAVLink_command_long_message(1, 1, cmd, 0, *p)), t_s)  # type: ignore[arg-type]
    sent = ep.take()
    acks = [m for m in sent if m.get_type() == "COMMAND_ACK" and m.command == cmd]
    assert len(acks) == 1, sent
    return int(acks[0].result), [m for m in sent if m.get_type() != "COMMAND_ACK"]


def _op(opcode: int, data: bytes = b"", session: int = 0, offset: int = 0, size: int | None = None,
        seq: int = 7) -> ftp.FtpOp:
    return ftp.FtpOp(seq, session, opcode, len(data) if size is None else size, 0, 0, offset,
                     data)


# ---------------------------------------------------------------- FTP, pure
FILES = {"/a.txt": bytes(range(256)) * 3 + b"tail", "/dir/b.json": b"{}", "/dir/sub/c": b"c"}


def test_ftp_lists_directories_page_by_page_and_ends_with_eof() -> None:
    s = ftp.FtpServer(dict(FILES))
    r = s.handle(_op(ftp.OP_LIST, b"/"))[0]
    assert (r.opcode, r.req_opcode, r.seq) == (ftp.OP_ACK, ftp.OP_LIST, 8)
    assert r.data.split(b"\x00")[:-1] == [b"Fa.txt\t772", b"Ddir"]
    assert s.handle(_op(ftp.OP_LIST, b"/", offset=2))[0].data == bytes([ftp.ERR_EOF])
    timed = s.handle(_op(ftp.OP_LIST_WITH_TIME, b"/dir"))[0]
    assert timed.data.split(b"\x00")[:-1] == [b"Fb.json\t2\t0", b"Dsub\t0"]
    missing = s.handle(_op(ftp.OP_LIST, b"/nope"))[0]
    assert missing.opcode == ftp.OP_NAK and missing.data == bytes([ftp.ERR_NOT_FOUND])


def test_ftp_burst_and_plain_reads_return_the_file_and_its_crc() -> None:
    s = ftp.FtpServer(dict(FILES))
    opened = s.handle(_op(ftp.OP_OPEN_RO, b"/a.txt", session=3))[0]
    assert opened.session == 3 and opened.opcode == ftp.OP_ACK
    assert struct.unpack("<I", opened.data)[0] == 772
    session = opened.session
    got = b""
    offset = 0
    while True:
        burst = s.handle(_op(ftp.OP_BURST_READ, session=session, offset=offset, size=100))
        if burst[0].opcode == ftp.OP_NAK:
            assert burst[0].data == bytes([ftp.ERR_EOF])
            break
        assert [b.burst_complete for b in burst] == [0] * (len(burst) - 1) + [1]
        assert [b.seq for b in burst] == list(range(8, 8 + len(burst)))
        for b in burst:
            assert b.offset == len(got)
            got += b.data
        offset = len(got)
    assert got == FILES["/a.txt"]
    plain = s.handle(_op(ftp.OP_READ, session=session, offset=770, size=239))[0]
    assert plain.data == b"il" and plain.offset == 770
    crc = s.handle(_op(ftp.OP_CRC32, b"/a.txt"))[0]
    assert struct.unpack("<I", crc.data)[0] == zlib.crc32(FILES["/a.txt"])
    assert s.handle(_op(ftp.OP_TERMINATE, session=session))[0].opcode == ftp.OP_ACK
    stale = s.handle(_op(ftp.OP_READ, session=session, size=10))[0]
    assert stale.opcode == ftp.OP_NAK and stale.data == bytes([ftp.ERR_INVALID_SESSION])


def test_ftp_refuses_writes_unknown_opcodes_and_too_many_sessions_never_silently() -> None:
    s = ftp.FtpServer(dict(FILES))
    for op in sorted(ftp.WRITE_OPS):
        r = s.handle(_op(op, b"/x"))
        assert len(r) == 1 and r[0].opcode == ftp.OP_NAK and r[0].data == bytes([ftp.ERR_PROTECTED])
    r = s.handle(_op(99))
    assert r[0].opcode == ftp.OP_NAK and r[0].data == bytes([ftp.ERR_UNKNOWN_COMMAND])
    for k in range(ftp.MAX_SESSIONS):
        opened = s.handle(_op(ftp.OP_OPEN_RO, b"/dir/b.json", session=10 + k, seq=k))
        assert opened[0].opcode == ftp.OP_ACK and opened[0].session == 10 + k
    again = s.handle(_op(ftp.OP_OPEN_RO, b"/dir/b.json", session=13, seq=3))  # a retry
    assert again[0].opcode == ftp.OP_ACK and s.stats.repeats == 1
    full = s.handle(_op(ftp.OP_OPEN_RO, b"/dir/b.json", session=20))[0]
    assert full.data == bytes([ftp.ERR_NO_SESSIONS])
    assert s.handle(_op(ftp.OP_RESET))[0].opcode == ftp.OP_ACK and not s.sessions
    garbage = ftp.FtpOp.unpack(bytes(range(251)))  # any payload parses; the reply is a NAK
    assert s.handle(garbage)[0].opcode == ftp.OP_NAK
    assert s.stats.requests > 0 and s.stats.naks >= len(ftp.WRITE_OPS) + 3


def test_ftp_payload_round_trips_through_the_wire_message() -> None:
    op = ftp.FtpOp(65535, 2, ftp.OP_ACK, 3, ftp.OP_READ, 1, 123456, b"abc")
    msg = M.MAVLink_file_transfer_protocol_message(0, 245, 190, op.pack())
    buf = msg.pack(M.MAVLink(None, 1, 1))
    back = M.MAVLink(None, 245, 190).decode(bytearray(buf))
    assert ftp.FtpOp.unpack(back.payload) == op


# ---------------------------------------------------------------- the node
def test_the_mavlink2_handshake_answers_with_protocol_version() -> None:
    node, ep = _node()
    result, after = _command(node, ep, M.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1.0)
    assert result == ACCEPTED and [m.get_type() for m in after] == ["PROTOCOL_VERSION"]
    assert (after[0].version, after[0].min_version, after[0].max_version) == (200, 100, 200)
    result, after = _command(node, ep, M.MAV_CMD_REQUEST_MESSAGE,
                             float(M.MAVLINK_MSG_ID_PROTOCOL_VERSION))
    assert result == ACCEPTED and after[0].get_type() == "PROTOCOL_VERSION"


def test_component_metadata_points_at_files_served_over_ftp() -> None:
    node, ep = _node()
    result, after = _command(node, ep, M.MAV_CMD_REQUEST_MESSAGE,
                             float(M.MAVLINK_MSG_ID_COMPONENT_METADATA))
    assert result == ACCEPTED
    meta = after[0]
    uri = meta.uri if isinstance(meta.uri, str) else meta.uri.decode()
    assert uri == "mftp://" + GENERAL_PATH

    def fetch(path: str) -> bytes:
        msg = M.MAVLink_file_transfer_protocol_message(
            0, 1, 1, ftp.FtpOp(1, 0, ftp.OP_OPEN_RO, len(path), 0, 0, 0, path.encode()).pack())
        node.handle(ep, _from_gcs(msg), 1.0)  # type: ignore[arg-type]
        opened = ftp.FtpOp.unpack(ep.take("FILE_TRANSFER_PROTOCOL")[0].payload)
        assert opened.opcode == ftp.OP_ACK
        read = M.MAVLink_file_transfer_protocol_message(
            0, 1, 1, ftp.FtpOp(2, opened.session, ftp.OP_BURST_READ, 239, 0, 0, 0, b"").pack())
        node.handle(ep, _from_gcs(read), 1.0)  # type: ignore[arg-type]
        replies = [ftp.FtpOp.unpack(m.payload) for m in ep.take("FILE_TRANSFER_PROTOCOL")]
        return b"".join(r.data for r in replies)

    general = fetch(GENERAL_PATH)
    assert zlib.crc32(general) == meta.file_crc
    entry = json.loads(general)["metadataTypes"][0]
    assert entry["uri"] == "mftp://" + PARAMETERS_PATH
    parameters = node.ftp.files[PARAMETERS_PATH]
    assert zlib.crc32(parameters) == entry["fileCrc"]
    rows = {p["name"]: p for p in json.loads(parameters)["parameters"]}
    assert set(rows) == {p.name for p in node.vehicle.params.params}
    assert rows["NAV_LOITER_RAD"]["min"] == 25.0 and rows["FW_AIRSPD_MIN"]["readOnly"]
    assert [v["value"] for v in rows["GF_ACTION"]["values"]] == [0, 1, 2, 3, 5]


def test_reboot_is_denied_armed_and_silences_then_restarts_the_vehicle_disarmed() -> None:
    uav = SC.uavs[0].model_copy(update={"initial_position_m": (0.0, 0.0, 20.0)})
    node, ep = _node(SC.model_copy(update={"uavs": [uav]}))
    v = node.vehicle
    result, said = _command(node, ep, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1.0)
    assert result == DENIED and any(b"disarm first" in m.text.encode()
                                    if isinstance(m.text, str) else b"disarm first" in m.text
                                    for m in said if m.get_type() == "STATUSTEXT")
    assert _command(node, ep, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 2.0)[0] == UNSUPPORTED
    v.params.set("NAV_LOITER_RAD", 9, 150.0)
    assert v.land() == ACCEPTED
    t = 0.0
    while v.armed and t < 60.0:
        t += 0.02
        v.step(0.02, t)
    assert not v.armed and not v.crashed
    info = node.build(M.MAVLINK_MSG_ID_FLIGHT_INFORMATION, t)  # upstream's since-boot reading
    assert info is not None and (info.arming_time_utc, info.flight_uuid) == (0, 1)
    assert 0 < info.landing_time <= info.time_boot_ms
    result, _ = _command(node, ep, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1.0, t_s=t)
    assert result == ACCEPTED
    node.publish(t + 0.5 * REBOOT_S)
    assert ep.take() == []  # off: no telemetry
    node.handle(ep, _from_gcs(M.MAVLink_command_long_message(  # type: ignore[arg-type]
        1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 0, 0, 0, 0, 0, 0, 0)), t + 0.5 * REBOOT_S)
    assert ep.take() == [] and node.stats.ignored_while_down == 1
    node.publish(t + REBOOT_S + 0.05)
    back = ep.take()
    attitude = [m for m in back if m.get_type() == "ATTITUDE"]
    assert attitude and attitude[0].time_boot_ms < 200  # the boot clock restarted
    assert v.params.value("NAV_LOITER_RAD") == 150.0  # parameters persist
    assert not v.armed


def _rally_item(seq: int, e_m: float, n_m: float, alt_m: float) -> Any:
    o = SC.origin
    lat, lon, _ = enu_to_geodetic([e_m, n_m, 0.0], o.lat_deg, o.lon_deg, o.alt_m)
    return M.MAVLink_mission_item_int_message(
        1, 1, seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_RALLY_POINT, 0, 1,
        0, 0, 0, 0, int(round(lat * 1e7)), int(round(lon * 1e7)), alt_m,
        M.MAV_MISSION_TYPE_RALLY)


def test_rtl_goes_to_the_closest_of_home_and_the_rally_points() -> None:
    node, _ = _node()
    v = node.vehicle
    v.state[0] += 3000.0  # 3 km from home
    x0, y0 = float(v.state[0]), float(v.state[1])
    near = (x0 + 600.0, y0 + 300.0)
    v.load_plan(M.MAV_MISSION_TYPE_RALLY, [
        MissionItem.from_message(_rally_item(0, x0 + 9000.0, y0, 250.0)),
        MissionItem.from_message(_rally_item(1, *near, 250.0))])
    assert v.return_to_launch() == ACCEPTED
    assert any("rally point 2" in e.text for e in v.events)
    t = 0.0
    for _ in range(int(120 / 0.05)):
        t += 0.05
        v.step(0.05, t)
    assert float(np.hypot(v.state[0] - near[0], v.state[1] - near[1])) < 3 * 80.0
    assert abs(float(v.state[2]) - 250.0) < 10.0
    v.load_plan(M.MAV_MISSION_TYPE_RALLY, [])
    v.set_mode(modes.LOITER)
    v.return_to_launch()  # no rally point left: home
    assert any(e.text == "Returning to launch" for e in v.events)
