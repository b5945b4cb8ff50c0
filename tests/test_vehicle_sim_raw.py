"""End to end over UDP with a raw pymavlink client: protocol, hostile input, failsafe, signing."""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from swarmlink import px4 as modes
from swarmlink import swarmtrack as mavlink
from swarmtrack.launch import MavClient, SimProcess, free_base_port, launch_sim
from vehicle_sim.signing import wall_timestamp

pytestmark = pytest.mark.integration

M = mavlink
IGNORE_POS_ACC_YAWRATE = 1 | 2 | 4 | 64 | 128 | 256 | 2048


@pytest.fixture
def sim(tmp_path: Path) -> Iterator[SimProcess]:
    with launch_sim("paper", free_base_port(3), ["--duration", "0", "--out", str(tmp_path)]) as s:
        yield s


@pytest.fixture
def api(sim: SimProcess) -> Iterator[MavClient]:
    with MavClient(sim.ports.api_port) as c:  # vehicle 0 (system 1)
        assert c.recv_match("HEARTBEAT", 5.0) is not None
        yield c


def _command(c: MavClient, cmd: int, *params: float, target: int = 1,
             timeout_s: float = 2.0) -> int | None:
    p = list(params) + [0.0] * (7 - len(params))
    c.mav.command_long_send(target, 1, cmd, 0, *p)
    ack = c.recv_match("COMMAND_ACK", timeout_s, lambda m: m.command == cmd)
    if ack is None:
        return None
    assert (ack.get_srcSystem(), ack.get_srcComponent()) == (target, 1)
    assert (ack.target_system, ack.target_component) == (255, 190)
    return int(ack.result)


def _heartbeat(c: MavClient, sysid: int = 1) -> object:
    hb = c.recv_match("HEARTBEAT", 3.0, lambda m: m.get_srcSystem() == sysid)
    assert hb is not None
    return hb


def _mode(c: MavClient) -> modes.Px4Mode:
    return modes.Px4Mode.from_custom_mode(_heartbeat(c).custom_mode)  # type: ignore[attr-defined]


def _setpoint(c: MavClient, vn: float, ve: float, vd: float = 0.0, target: int = 1,
              frame: int = 1) -> None:
    c.mav.set_position_target_local_ned_send(0, target, 1, frame, IGNORE_POS_ACC_YAWRATE,
                                             0, 0, 0, vn, ve, vd, 0, 0, 0, 0.0, 0.0)


def test_heartbeat_and_telemetry_look_like_px4(api: MavClient) -> None:
    hb = _heartbeat(api)
    assert hb.type == M.MAV_TYPE_FIXED_WING and hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert modes.Px4Mode.from_custom_mode(hb.custom_mode) == modes.LOITER
    seen = {m.get_type() for m in api.drain(2.5)}
    for name in ("ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ODOMETRY",
                 "SYS_STATUS", "EXTENDED_SYS_STATE", "HOME_POSITION", "BATTERY_STATUS",
                 "SWARMTRACK_RADAR", "SWARMTRACK_SIM_STEP"):
        assert name in seen, name
    odo = api.recv_match("ODOMETRY", 2.0)
    assert odo.frame_id == M.MAV_FRAME_LOCAL_NED and odo.child_frame_id == M.MAV_FRAME_BODY_FRD
    assert odo.pose_covariance[0] == pytest.approx(1.0)  # σ_h² (row 0 of the upper triangle)
    assert odo.pose_covariance[6] == pytest.approx(1.0)  # (1, 1)
    assert odo.pose_covariance[11] == pytest.approx(1.5**2)  # (2, 2)
    assert odo.pose_covariance[1] == 0.0
    radar = api.recv_match("SWARMTRACK_RADAR", 2.0)
    assert radar.range_var_m2 == pytest.approx(0.01)
    assert abs(radar.azimuth_rad - math.pi / 2) <= math.pi / 6 + 0.1


def test_reported_state_is_the_estimate_not_the_truth(sim: SimProcess, api: MavClient) -> None:
    with MavClient(sim.ports.sim_port) as truth_rx:
        diffs = []
        for _ in range(10):
            tr = truth_rx.recv_match("SWARMTRACK_UAV_TRUTH", 2.0,
                                     lambda m: m.vehicle_system_id == 1)
            est = api.recv_match("LOCAL_POSITION_NED", 2.0,
                                 lambda m, t=tr: m.time_boot_ms == t.time_usec // 1000)
            if est is not None:
                diffs.append(math.dist((est.x, est.y, est.z), (tr.x_m, tr.y_m, tr.z_m)))
        assert truth_rx.recv_match("SWARMTRACK_TARGET_TRUTH", 2.0) is not None
    assert diffs, "no matching estimate/truth pairs"
    assert all(0.0 < d < 10.0 for d in diffs)  # navigation error: σ 1 m / 1.5 m


def test_commands_are_acked_and_idempotent(api: MavClient) -> None:
    assert _command(api, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert _command(api, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert _command(api, M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_DENIED  # in air
    assert _command(api, M.MAV_CMD_DO_SET_SERVO, 1, 1500) == M.MAV_RESULT_UNSUPPORTED
    # OFFBOARD without streaming setpoints is denied, with a STATUSTEXT
    assert _command(api, M.MAV_CMD_DO_SET_MODE, 1, 6) == M.MAV_RESULT_DENIED
    assert api.recv_match("STATUSTEXT", 2.0, lambda m: "Offboard denied" in m.text) is not None
    for _ in range(2):  # retries
        assert _command(api, M.MAV_CMD_DO_SET_MODE, 1, 3) == M.MAV_RESULT_ACCEPTED
    assert _mode(api) == modes.POSCTL
    assert _command(api, M.MAV_CMD_NAV_RETURN_TO_LAUNCH) == M.MAV_RESULT_ACCEPTED
    assert _mode(api) == modes.RTL
    assert _command(api, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    av = api.recv_match("AUTOPILOT_VERSION", 2.0)
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert _command(api, M.MAV_CMD_REQUEST_MESSAGE, 395) == M.MAV_RESULT_UNSUPPORTED
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_FTP


def test_mavlink2_handshake_and_component_metadata_over_udp(api: MavClient) -> None:
    """Issue 18: PROTOCOL_VERSION and component metadata were missing. The handshake QGC
    does (REQUEST_PROTOCOL_VERSION, answered in MAVLink 2), then COMPONENT_METADATA."""
    assert _command(api, M.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1) == M.MAV_RESULT_ACCEPTED
    pv = api.recv_match("PROTOCOL_VERSION", 2.0)
    assert pv is not None and (pv.version, pv.min_version, pv.max_version) == (200, 100, 200)
    assert _command(api, M.MAV_CMD_REQUEST_MESSAGE,
                    M.MAVLINK_MSG_ID_COMPONENT_METADATA) == M.MAV_RESULT_ACCEPTED
    meta = api.recv_match("COMPONENT_METADATA", 2.0)
    assert meta is not None and meta.uri == "mftp:///general.json" and meta.file_crc != 0
    # a reboot in the air is refused at once, as PX4 refuses it
    assert _command(api, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1) == M.MAV_RESULT_DENIED
    assert api.recv_match("STATUSTEXT", 2.0, lambda m: "disarm first" in m.text) is not None


def test_message_interval_and_ping_and_timesync(api: MavClient) -> None:
    assert _command(api, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 20000) == 0
    n = sum(m.get_type() == "ATTITUDE" for m in api.drain(1.0))
    assert n >= 35  # 50 Hz
    assert _command(api, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1) == 0
    api.drain(0.2)
    assert not any(m.get_type() == "ATTITUDE" for m in api.drain(0.5))
    api.mav.ping_send(4242, 17, 0, 0)
    pong = api.recv_match("PING", 2.0, lambda m: m.seq == 17)
    assert pong.time_usec == 4242 and pong.target_system == 255
    api.mav.timesync_send(0, 99)
    ts = api.recv_match("TIMESYNC", 2.0, lambda m: m.ts1 == 99)
    assert ts.tc1 > 0


def test_parameter_protocol_px4_encoding(api: MavClient) -> None:
    api.mav.param_request_list_send(1, 1)
    values = {}
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        m = api.recv_match("PARAM_VALUE", 1.0)
        if m is None:
            break
        values[m.param_id] = m
        if len(values) == m.param_count:
            break
    assert {"COM_OF_LOSS_T", "COM_OBL_RC_ACT", "RDR_HFOV", "RDR_MOUNT_YAW",
            "RDR_RNG_VAR", "NAV_ERR_SIG_H"} <= set(values)
    assert values["RDR_HFOV"].param_value == pytest.approx(math.pi / 3, rel=1e-6)
    act = values["COM_OBL_RC_ACT"]
    assert act.param_type == M.MAV_PARAM_TYPE_INT32
    raw = int.from_bytes(__import__("struct").pack("<f", act.param_value), "little")
    assert raw == 5  # bytewise
    api.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", 2.5, M.MAV_PARAM_TYPE_REAL32)
    echo = api.recv_match("PARAM_VALUE", 2.0, lambda m: m.param_id == "COM_OF_LOSS_T")
    assert echo.param_value == pytest.approx(2.5)
    # issue 18: a refused set looked like a timeout; now PARAM_ERROR says why, then the
    # unchanged value follows (for clients that do not read PARAM_ERROR)
    api.mav.param_set_send(1, 1, b"RDR_HFOV", 3.0, M.MAV_PARAM_TYPE_REAL32)
    err = api.recv_match("PARAM_ERROR", 2.0, lambda m: m.param_id == "RDR_HFOV")
    assert err is not None and err.error == M.MAV_PARAM_ERROR_READ_ONLY
    echo = api.recv_match("PARAM_VALUE", 2.0, lambda m: m.param_id == "RDR_HFOV")
    assert echo.param_value == pytest.approx(math.pi / 3, rel=1e-6)  # read-only
    api.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", 500.0, M.MAV_PARAM_TYPE_REAL32)
    err = api.recv_match("PARAM_ERROR", 2.0, lambda m: m.param_id == "COM_OF_LOSS_T")
    assert err is not None and err.error == M.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
    for send in (lambda: api.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0,
                                                M.MAV_PARAM_TYPE_REAL32),
                 lambda: api.mav.param_request_read_send(1, 1, b"NO_SUCH_PARAM", -1)):
        send()
        err = api.recv_match("PARAM_ERROR", 2.0, lambda m: m.param_id == "NO_SUCH_PARAM")
        assert err is not None and err.error == M.MAV_PARAM_ERROR_DOES_NOT_EXIST


def test_offboard_flight_and_loss_failsafe(api: MavClient) -> None:
    for _ in range(3):
        _setpoint(api, 25.0, 0.0)  # north
        time.sleep(0.05)
    assert _command(api, M.MAV_CMD_DO_SET_MODE, 1, 6) == M.MAV_RESULT_ACCEPTED
    deadline = time.monotonic() + 20
    ok = False
    while time.monotonic() < deadline and not ok:
        _setpoint(api, 25.0, 0.0)
        m = api.recv_match(("LOCAL_POSITION_NED", "HEARTBEAT"), 0.2)
        if m is not None and m.get_type() == "HEARTBEAT":
            assert modes.Px4Mode.from_custom_mode(m.custom_mode) == modes.OFFBOARD
        ok = m is not None and m.get_type() == "LOCAL_POSITION_NED" and m.vx > 22.0 and (
            abs(m.vy) < 2.0)
    assert ok, "vehicle did not turn north at the commanded speed"
    # stop streaming: the failsafe fires after COM_OF_LOSS_T (1 s)
    _setpoint(api, 25.0, 0.0)
    t0 = time.monotonic()
    st = api.recv_match("STATUSTEXT", 5.0, lambda m: "Failsafe" in m.text)
    assert st is not None and st.severity == M.MAV_SEVERITY_CRITICAL
    assert 0.8 < time.monotonic() - t0 < 3.0
    assert _mode(api) == modes.LOITER


def test_hostile_input_leaves_the_vehicle_flying(sim: SimProcess, api: MavClient) -> None:
    before = _mode(api)
    pos0 = api.recv_match("LOCAL_POSITION_NED", 2.0)
    # garbage, truncated and corrupted frames
    good = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 3, 0, 0, 0, 0, 0
                                          ).pack(M.MAVLink(None, 255, 190))
    bad_crc = bytearray(good)
    bad_crc[-2] ^= 0x55
    for payload in (os.urandom(300), good[:7], good[:-3], bytes(bad_crc), b"\xfd\xff\x00",
                    b"\xfe" * 50, b""):
        api.send_raw(payload)
    # commands and setpoints addressed to other systems or components
    api.mav.command_long_send(2, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 3, 0, 0, 0, 0, 0)
    api.mav.command_long_send(1, 154, M.MAV_CMD_DO_SET_MODE, 0, 1, 3, 0, 0, 0, 0, 0)
    _setpoint(api, 10.0, 0.0, target=9)
    assert api.recv_match("COMMAND_ACK", 1.0) is None
    # NaN and absurd setpoints are rejected with a STATUSTEXT
    _setpoint(api, math.nan, 0.0)
    assert api.recv_match("STATUSTEXT", 2.0, lambda m: "rejected" in m.text) is not None
    _setpoint(api, 1e9, 0.0)
    _setpoint(api, 10.0, 0.0, frame=11)
    assert _command(api, M.MAV_CMD_DO_SET_MODE, 1, 6) == M.MAV_RESULT_DENIED  # none valid
    # a flood of valid and invalid packets
    hb = M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(M.MAVLink(None, 255, 190))
    for i in range(3000):
        api.send_raw(hb if i % 2 else os.urandom(64))
    assert _mode(api) == before
    pos1 = api.recv_match("LOCAL_POSITION_NED", 2.0, lambda m: m.time_boot_ms > pos0.time_boot_ms)
    assert pos1 is not None
    moved = math.hypot(pos1.x - pos0.x, pos1.y - pos0.y)
    dt = (pos1.time_boot_ms - pos0.time_boot_ms) / 1000
    assert moved > 5.0 * dt  # still flying
    assert _command(api, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert sim.proc.poll() is None


def test_signing_rejects_unsigned_commands(tmp_path: Path) -> None:
    key_file = tmp_path / "key"
    key_file.write_text("a" * 64)
    key = bytes.fromhex("a" * 64)
    base = free_base_port(3)
    args = ["--duration", "0", "--signing-key", str(key_file), "--out", str(tmp_path / "out")]
    with launch_sim("paper", base, args) as sim, MavClient(sim.ports.api_port) as c:
        hb = c.recv_match("HEARTBEAT", 5.0)
        assert hb is not None and hb.get_header().incompat_flags & 1  # signed
        assert _command(c, M.MAV_CMD_DO_SET_MODE, 1, 3, timeout_s=1.0) is None  # unsigned
        c.mav.signing.secret_key = bytes(16) * 2  # wrong key
        c.mav.signing.sign_outgoing = True
        c.mav.signing.timestamp = hb_timestamp = wall_timestamp()
        assert _command(c, M.MAV_CMD_DO_SET_MODE, 1, 3, timeout_s=1.0) is None
        c.mav.signing.secret_key = key
        c.mav.signing.timestamp = hb_timestamp + 100
        # our receiver must accept the vehicle's signed replies too
        assert _command(c, M.MAV_CMD_DO_SET_MODE, 1, 3) == M.MAV_RESULT_ACCEPTED
        assert _mode(c) == modes.POSCTL
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["links"]["api1"]["rx_signature_rejects"] >= 2
    stamp = int((tmp_path / "key.timestamp").read_text())
    assert stamp > 0


def test_signed_frames_carry_the_wall_clock_with_nobody_talking(tmp_path: Path) -> None:
    """A signed vehicle's outgoing timestamp follows the wall clock (MAVLink's recommendation),
    not one 10 µs unit a frame from its start: behind, it jumped ahead when a station's first
    frame pulled it up, and the frames sent just before, overtaken by jitter, were older than
    the station's replay window (docs/station.md#start)."""
    key_file = tmp_path / "key"
    key_file.write_text("b" * 64)
    base = free_base_port(3)
    args = ["--duration", "0", "--signing-key", str(key_file), "--out", str(tmp_path / "out")]
    with launch_sim("paper", base, args) as sim, MavClient(sim.ports.api_port) as c:
        lags_s = []
        end = time.monotonic() + 4.0
        while time.monotonic() < end:
            msg = c.recv_match("ODOMETRY", 1.0)
            if msg is None or not msg.get_header().incompat_flags & 1:
                continue
            stamp = int.from_bytes(bytes(msg.get_msgbuf()[-12:-6]), "little")
            lags_s.append((wall_timestamp() - stamp) * 1e-5)
    late = lags_s[len(lags_s) // 2:]  # the last two seconds or so, 2 s after the start
    assert len(late) >= 10
    assert max(late) < 0.5, max(late)
