"""A vehicle on the wire: answers MAVLink requests and streams telemetry on its two links.

:class:`VehicleNode` joins a :class:`~vehicle_sim.vehicle.Vehicle` (domain), its
:class:`~vehicle_sim.telemetry.TelemetryBuilder` (messages) and its API and GCS
:class:`~vehicle_sim.link.Endpoint` s (transport). Both links accept the same commands, as
in PX4. Messages addressed to another system (``target_system`` not 0 and not ours) or to a
component other than the autopilot (1, or 0 = broadcast) are ignored and counted.

Commands (COMMAND_LONG and COMMAND_INT), answered with COMMAND_ACK from (sysid, 1) to the
sender, idempotent under retries: COMPONENT_ARM_DISARM, DO_SET_MODE, NAV_TAKEOFF (param7
altitude AMSL, as MAVSDK sends it), NAV_LAND, NAV_RETURN_TO_LAUNCH, REQUEST_MESSAGE,
SET_MESSAGE_INTERVAL, REQUEST_AUTOPILOT_CAPABILITIES (the deprecated form of
REQUEST_MESSAGE(AUTOPILOT_VERSION)), DO_CHANGE_SPEED, DO_REPOSITION (go-to: AUTO.LOITER about
the point), DO_ORBIT (AUTO.LOITER of the radius, direction and speed asked),
DO_SET_MISSION_CURRENT, MISSION_START, REQUEST_PROTOCOL_VERSION (the MAVLink 2 handshake:
the ACK, then PROTOCOL_VERSION), PREFLIGHT_REBOOT_SHUTDOWN (disarmed: silent for
``vehicle.REBOOT_S``, back with the boot clock and default streams restarted); anything else
is MAV_RESULT_UNSUPPORTED. REQUEST_MESSAGE serves every stream plus AUTOPILOT_VERSION,
PROTOCOL_VERSION and COMPONENT_METADATA, whose files MAVLink FTP serves
(:mod:`vehicle_sim.ftp`, :mod:`vehicle_sim.component_metadata`). Also
handled: SET_MODE; SET_POSITION_TARGET_LOCAL_NED and SET_POSITION_TARGET_GLOBAL_INT
(velocity, position, or both); the parameter protocol (PX4 bytewise encoding); PING;
TIMESYNC (``tc1`` = simulation time in ns); the mission protocol for the flight plan, the
geofence and the rally points (:mod:`vehicle_sim.mission`, and MISSION_SET_CURRENT), flown
in AUTO.MISSION (:mod:`vehicle_sim.mission_flight`), with MISSION_CURRENT at 1 Hz and on
each change and MISSION_ITEM_REACHED per item done.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.frames import geodetic_to_enu
from swarmlink import SIM_COMPONENT_ID
from swarmlink import px4 as modes
from swarmlink import swarmtrack as mavlink
from vehicle_sim.component_metadata import GENERAL_PATH, metadata_files
from vehicle_sim.ftp import FtpOp, FtpServer
from vehicle_sim.link import Endpoint
from vehicle_sim.mission import MissionProtocol
from vehicle_sim.params import PARAM_ERROR_DOES_NOT_EXIST, Param, encode_value
from vehicle_sim.telemetry import FLIGHT_SW_NAME, TelemetryBuilder, sim_step
from vehicle_sim.vehicle import ACCEPTED, DENIED, UNSUPPORTED, WARNING, Vehicle

AUTOPILOT_COMPONENT_ID = 1
SETPOINT_WARNING_INTERVAL_S = 1.0

M = mavlink
#: Telemetry streams and their default rates (Hz) on each link; SET_MESSAGE_INTERVAL changes
#: them per link. ``telemetry_hz`` sets the fast ones but ODOMETRY, the navigation unit's
#: reports, whose rate is the scenario's ``navigation.report_rate_hz``.
SLOW_STREAMS_HZ = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0, M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0, M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5, M.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0, M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    M.MAVLINK_MSG_ID_FLIGHT_INFORMATION: 0.0,  # off until asked (MAVSDK's Info asks 1 Hz)
}
FAST_STREAMS = (M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_ODOMETRY)


MISSION_MESSAGES = frozenset({
    M.MAVLINK_MSG_ID_MISSION_COUNT, M.MAVLINK_MSG_ID_MISSION_ITEM_INT,
    M.MAVLINK_MSG_ID_MISSION_ITEM, M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST,
    M.MAVLINK_MSG_ID_MISSION_REQUEST_INT, M.MAVLINK_MSG_ID_MISSION_REQUEST,
    M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL, M.MAVLINK_MSG_ID_MISSION_SET_CURRENT,
    M.MAVLINK_MSG_ID_MISSION_ACK})


def default_streams_hz(telemetry_hz: float, odometry_hz: float | None = None) -> dict[int, float]:
    rates = dict(SLOW_STREAMS_HZ)
    rates.update({m: telemetry_hz for m in FAST_STREAMS})
    if odometry_hz is not None:
        rates[M.MAVLINK_MSG_ID_ODOMETRY] = odometry_hz
    return rates


@dataclass
class NodeStats:
    ignored_foreign: int = 0
    commands: int = 0
    setpoints: int = 0
    setpoints_rejected: int = 0
    ignored_while_down: int = 0


class VehicleNode:
    """One vehicle with its API and GCS links."""

    def __init__(self, vehicle: Vehicle, builder: TelemetryBuilder, api: Endpoint,
                 gcs: Endpoint, telemetry_hz: float = 10.0,
                 on_event: Callable[[Vehicle, int, str], None] | None = None) -> None:
        self.vehicle = vehicle
        self.builder = builder
        self.api = api
        self.gcs = gcs
        self.links = (api, gcs)
        self._odometry_hz = vehicle.scenario.navigation.report_rate_hz
        for ep in self.links:
            ep.streams.configure(default_streams_hz(telemetry_hz, self._odometry_hz))
        self.stats = NodeStats()
        self.on_event = on_event
        self._last_setpoint_warning_s = -math.inf
        self._t_s = 0.0
        self.missions = MissionProtocol(on_plan=vehicle.load_plan)
        self.ftp = FtpServer(metadata_files(vehicle.params, FLIGHT_SW_NAME))
        self._general_crc = zlib.crc32(self.ftp.files[GENERAL_PATH]) & 0xFFFFFFFF
        self._telemetry_hz = telemetry_hz
        self._was_down = False

    @property
    def system_id(self) -> int:
        return self.vehicle.system_id

    # ------------------------------------------------------------------ output
    def publish(self, t_s: float) -> None:
        """Send the telemetry due at ``t_s`` on each link and any pending STATUSTEXT."""
        self._t_s = t_s
        if self.vehicle.is_down(t_s):
            self._was_down = True
            return
        if self._was_down:  # back from a reboot: PX4's default streams again
            self._was_down = False
            for ep in self.links:
                ep.streams.configure(default_streams_hz(self._telemetry_hz, self._odometry_hz))
        self.flush_events()
        self._mission_news(t_s)
        built: dict[int, mavlink.MAVLink_message | None] = {}  # once for all links
        for ep in self.links:
            for msg_id in ep.streams.due(t_s):
                if msg_id not in built:
                    built[msg_id] = self.build(msg_id, t_s)
                msg = built[msg_id]
                if msg is not None:
                    ep.send(msg)

    def build(self, msg_id: int, t_s: float) -> mavlink.MAVLink_message | None:
        b = self.builder
        if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
            return b.heartbeat()
        if msg_id == M.MAVLINK_MSG_ID_ATTITUDE:
            return b.attitude(t_s)
        if msg_id == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return b.local_position_ned(t_s)
        if msg_id == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            return b.global_position_int(t_s)
        if msg_id == M.MAVLINK_MSG_ID_ODOMETRY:
            return b.odometry(t_s)
        if msg_id == M.MAVLINK_MSG_ID_SYS_STATUS:
            return b.sys_status(t_s)
        if msg_id == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return b.extended_sys_state()
        if msg_id == M.MAVLINK_MSG_ID_HOME_POSITION:
            return b.home_position(t_s)
        if msg_id == M.MAVLINK_MSG_ID_BATTERY_STATUS:
            return b.battery_status(t_s)
        if msg_id == M.MAVLINK_MSG_ID_VFR_HUD:
            return b.vfr_hud()
        if msg_id == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return b.autopilot_version()
        if msg_id == M.MAVLINK_MSG_ID_GPS_RAW_INT:
            return b.gps_raw_int(t_s)
        if msg_id == M.MAVLINK_MSG_ID_SYSTEM_TIME:
            return b.system_time(t_s)
        if msg_id == M.MAVLINK_MSG_ID_MISSION_CURRENT:
            return self._mission_current()
        if msg_id == M.MAVLINK_MSG_ID_FLIGHT_INFORMATION:
            return b.flight_information(t_s)
        if msg_id == M.MAVLINK_MSG_ID_PROTOCOL_VERSION:
            return b.protocol_version()
        if msg_id == M.MAVLINK_MSG_ID_COMPONENT_METADATA:
            return b.component_metadata(t_s, self._general_crc)
        return None

    def _mission_current(self) -> mavlink.MAVLink_message:
        f = self.vehicle.flight
        total = len(f.items) if f.items else 0xFFFF  # UINT16_MAX: no mission on the vehicle
        seq = min(f.current, max(len(f.items) - 1, 0))
        in_mission = 1 if self.vehicle.mode == modes.MISSION else 2
        return M.MAVLink_mission_current_message(seq, total, f.state, in_mission)

    def _mission_news(self, t_s: float) -> None:
        """MISSION_ITEM_REACHED per item done, MISSION_CURRENT when it changed, and the
        re-requests of a stalled upload."""
        f = self.vehicle.flight
        reached, f.reached = f.reached, []
        for seq in reached:
            self._to_all(M.MAVLink_mission_item_reached_message(seq))
        if f.changed:
            f.changed = False
            self._to_all(self._mission_current())
        for ep, msg in self.missions.poll(t_s):
            ep.send(msg)

    def flush_events(self) -> None:
        events, self.vehicle.events = self.vehicle.events, []
        for ev in events:
            self.statustext(ev.severity, ev.text)
            if self.on_event is not None:
                self.on_event(self.vehicle, ev.severity, ev.text)

    def _to_all(self, msg: mavlink.MAVLink_message) -> None:
        """``msg`` on both of the vehicle's links."""
        for ep in self.links:
            ep.send(msg)

    def statustext(self, severity: int, text: str) -> None:
        self._to_all(M.MAVLink_statustext_message(severity, text.encode()[:50]))

    def send_radar(self, t_s: float, measurement: object) -> None:
        if self.vehicle.is_down(t_s):
            return
        self._to_all(self.builder.radar(t_s, measurement))  # type: ignore[arg-type]

    def send_sim_step(self, step: int, t_s: float, dt_s: float, lockstep: bool) -> None:
        """SWARMTRACK_SIM_STEP on the API link, from the vehicle's simulator component, its
        time on the vehicle's clock (as every message of the vehicle): the step number with
        ``dt`` gives the world's time, so the station maps this clock exactly."""
        self.api.send(sim_step(step, t_s - self.vehicle.boot_s, dt_s, lockstep),
                      src_component=SIM_COMPONENT_ID)

    # ------------------------------------------------------------------ input
    def _for_us(self, msg: Any) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        if ts not in (0, self.system_id) or tc not in (0, AUTOPILOT_COMPONENT_ID):
            self.stats.ignored_foreign += 1
            return False
        return True

    def handle(self, ep: Endpoint, msg: Any, t_s: float) -> None:
        """Act on one message received on ``ep`` at simulation time ``t_s``."""
        self._t_s = t_s
        if self.vehicle.is_down(t_s):
            self.stats.ignored_while_down += 1
            return
        self.vehicle.set_time(t_s)
        mid = msg.get_msgId()
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            return
        if mid == M.MAVLINK_MSG_ID_PING:
            if msg.target_system == 0:
                ep.send(M.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                               msg.get_srcComponent()))
            return
        if mid == M.MAVLINK_MSG_ID_TIMESYNC:
            if msg.tc1 == 0:
                # tc1 on the vehicle's own clock, as its time_usec fields
                ep.send(M.MAVLink_timesync_message(
                    int(round((t_s - self.vehicle.boot_s) * 1e9)), msg.ts1))
            return
        if not self._for_us(msg):
            return
        if mid in (M.MAVLINK_MSG_ID_COMMAND_LONG, M.MAVLINK_MSG_ID_COMMAND_INT):
            self._command(ep, msg)
        elif mid == M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
            self._setpoint(msg)
        elif mid == M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT:
            self._setpoint_global(msg)
        elif mid == M.MAVLINK_MSG_ID_SET_MODE:
            mode = modes.mode_from_set_mode(msg.base_mode, (msg.custom_mode >> 16) & 0xFF,
                                            (msg.custom_mode >> 24) & 0xFF)
            if mode is not None:
                self.vehicle.set_mode(mode)
        elif mid == M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            for i, p in enumerate(self.vehicle.params.params):
                ep.send(self._param_value(p, i))
        elif mid == M.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
            self._param_read(ep, msg)
        elif mid == M.MAVLINK_MSG_ID_PARAM_SET:
            self._param_set(ep, msg)
        elif mid in MISSION_MESSAGES:
            self._mission(ep, mid, msg, t_s)
        elif mid == M.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL:
            for reply in self.ftp.handle(FtpOp.unpack(msg.payload)):
                ep.send(M.MAVLink_file_transfer_protocol_message(
                    0, msg.get_srcSystem(), msg.get_srcComponent(), reply.pack()))
        self.flush_events()

    def _mission(self, ep: Endpoint, mid: int, msg: Any, t_s: float) -> None:
        p = self.missions
        if mid == M.MAVLINK_MSG_ID_MISSION_COUNT:
            replies = p.on_count(ep, msg, t_s)
        elif mid in (M.MAVLINK_MSG_ID_MISSION_ITEM_INT, M.MAVLINK_MSG_ID_MISSION_ITEM):
            replies = p.on_item(ep, msg, t_s)
        elif mid == M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST:
            replies = p.on_request_list(ep, msg)
        elif mid in (M.MAVLINK_MSG_ID_MISSION_REQUEST_INT, M.MAVLINK_MSG_ID_MISSION_REQUEST):
            replies = p.on_request(ep, msg)
        elif mid == M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL:
            replies = p.on_clear_all(ep, msg)
        elif mid == M.MAVLINK_MSG_ID_MISSION_SET_CURRENT:
            # PX4 answers with MISSION_CURRENT, the new one or, refused, the old one
            self.vehicle.flight.set_current(int(msg.seq))
            replies = [(ep, self._mission_current())]
        else:  # MISSION_ACK: the end of a download
            replies = []
        for out_ep, out in replies:
            out_ep.send(out)

    def _setpoint(self, msg: Any) -> None:
        self.stats.setpoints += 1
        err = self.vehicle.offer_setpoint(msg.coordinate_frame, msg.type_mask,
                                          (msg.vx, msg.vy, msg.vz), msg.yaw, msg.yaw_rate,
                                          (msg.x, msg.y, msg.z))
        self._setpoint_result(err)

    def _setpoint_global(self, msg: Any) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT: latitude and longitude (degrees × 1e7) and an
        altitude above mean sea level (GLOBAL_INT) or home (GLOBAL_RELATIVE_ALT_INT)."""
        self.stats.setpoints += 1
        frame = int(msg.coordinate_frame)
        if frame not in (M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            self._setpoint_result(f"Setpoint rejected: frame {frame} unsupported")
            return
        position = self._enu_of(msg.lat_int * 1e-7, msg.lon_int * 1e-7, float(msg.alt),
                                frame == M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
        err = self.vehicle.offer_setpoint(1, msg.type_mask, (msg.vx, msg.vy, msg.vz), msg.yaw,
                                          msg.yaw_rate, position, position_is_enu=True)
        self._setpoint_result(err)

    def _enu_of(self, lat_deg: float, lon_deg: float, alt_m: float,
                relative: bool) -> tuple[float, float, float]:
        """A global position as ENU about the scenario's origin (NaN when it is not one)."""
        o = self.builder.scenario.origin
        if not (math.isfinite(lat_deg) and math.isfinite(lon_deg) and math.isfinite(alt_m)
                and abs(lat_deg) <= 90.0 and abs(lon_deg) <= 180.0):
            return (math.nan, math.nan, math.nan)
        enu = geodetic_to_enu(lat_deg, lon_deg, alt_m + (o.alt_m if relative else 0.0),
                              o.lat_deg, o.lon_deg, o.alt_m)
        return (float(enu[0]), float(enu[1]), float(enu[2]))

    def _command_target(self, msg: Any) -> tuple[Any, float | None]:
        """A command's (x, y) position in ENU, or None (unset: NaN, or 0, 0 in COMMAND_INT),
        and its altitude (None: unchanged). COMMAND_LONG carries degrees and an altitude above
        mean sea level (as PX4 reads it); COMMAND_INT its frame's."""
        if msg.get_msgId() == M.MAVLINK_MSG_ID_COMMAND_INT:
            lat, lon, alt = msg.x * 1e-7, msg.y * 1e-7, float(msg.z)
            relative = int(msg.frame) in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                          M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
            unset = msg.x == 0 and msg.y == 0
        else:
            lat, lon, alt = float(msg.param5), float(msg.param6), float(msg.param7)
            relative, unset = False, not (math.isfinite(lat) and math.isfinite(lon))
        xy = None
        if not unset:
            e, n, _ = self._enu_of(lat, lon, 0.0, True)
            xy = None if not math.isfinite(e) else np.array([e, n])
        altitude = None
        if math.isfinite(alt):
            altitude = alt if relative else alt - self.builder.scenario.origin.alt_m
        return xy, altitude

    def _setpoint_result(self, err: str | None) -> None:
        if err is not None:
            self.stats.setpoints_rejected += 1
            if self._t_s - self._last_setpoint_warning_s >= SETPOINT_WARNING_INTERVAL_S:
                self._last_setpoint_warning_s = self._t_s
                self.statustext(WARNING, err)

    def _command(self, ep: Endpoint, msg: Any) -> None:
        self.stats.commands += 1
        cmd = msg.command
        p1, p2, p3 = float(msg.param1), float(msg.param2), float(msg.param3)
        p7 = float(msg.param7) if hasattr(msg, "param7") else float(msg.z)
        v = self.vehicle
        after: mavlink.MAVLink_message | None = None
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            result = v.arm(p1 > 0.5, force=_int(p2) == modes.ARM_FORCE_MAGIC)
        elif cmd == M.MAV_CMD_DO_SET_MODE:
            mode = modes.mode_from_set_mode(_int(p1), _int(p2), _int(p3))
            result = DENIED if mode is None else v.set_mode(mode)
        elif cmd == M.MAV_CMD_NAV_TAKEOFF:
            alt = p7 - self.builder.scenario.origin.alt_m if math.isfinite(p7) else None
            result = v.takeoff(alt)
        elif cmd == M.MAV_CMD_NAV_LAND:
            result = v.land()
        elif cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = v.return_to_launch()
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            ok = math.isfinite(p2) and ep.streams.set_interval(_int(p1), p2, self._t_s)
            result = ACCEPTED if ok else DENIED
        elif cmd == M.MAV_CMD_DO_CHANGE_SPEED:
            result = v.change_speed(p2)
        elif cmd == M.MAV_CMD_DO_REPOSITION:
            xy, alt = self._command_target(msg)
            result = DENIED if xy is None else v.reposition(xy, alt)
            if result == ACCEPTED and math.isfinite(p1) and p1 > 0:
                v.change_speed(p1)
        elif cmd == M.MAV_CMD_DO_ORBIT:
            xy, alt = self._command_target(msg)
            speed = p2 if math.isfinite(p2) and p2 > 0 else None
            result = v.orbit(xy, p1, speed, alt)
        elif cmd == M.MAV_CMD_DO_SET_MISSION_CURRENT:
            result = ACCEPTED if v.flight.set_current(_int(p1)) else DENIED
        elif cmd == M.MAV_CMD_MISSION_START:
            first = _int(p1, 0)
            if not v.flight.items or (first != 0 and not v.flight.set_current(first)):
                result = DENIED
            else:
                if first == 0 and v.flight.complete:
                    v.flight.set_current(0)
                result = v.set_mode(modes.MISSION)
        elif cmd == M.MAV_CMD_REQUEST_PROTOCOL_VERSION:
            after = self.builder.protocol_version()
            result = ACCEPTED
        elif cmd == M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            result = v.reboot(_int(p1, 0))
        elif cmd in (M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            msg_id = _int(p1) if cmd == M.MAV_CMD_REQUEST_MESSAGE else (
                M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            after = self.build(msg_id, self._t_s)
            result = ACCEPTED if after is not None else UNSUPPORTED
        else:
            result = UNSUPPORTED
        ep.send(M.MAVLink_command_ack_message(cmd, result, 0, 0, msg.get_srcSystem(),
                                              msg.get_srcComponent()))
        if after is not None:
            ep.send(after)

    def _param_value(self, p: Param, index: int) -> mavlink.MAVLink_message:
        return M.MAVLink_param_value_message(p.name.encode(), encode_value(p), p.param_type,
                                             len(self.vehicle.params), index)

    def _param_error(self, ep: Endpoint, msg: Any, name: str, index: int, code: int) -> None:
        """PARAM_ERROR to the requester (the parameter protocol's refusal, never silence)."""
        ep.send(M.MAVLink_param_error_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                              name.encode()[:16], index, code))

    def _param_read(self, ep: Endpoint, msg: Any) -> None:
        store = self.vehicle.params
        if 0 <= msg.param_index < len(store):
            p = store.params[msg.param_index]
        else:
            name = _param_name(msg.param_id)
            found = store.get(name)
            if found is None:
                self._param_error(ep, msg, name, int(msg.param_index),
                                  PARAM_ERROR_DOES_NOT_EXIST)
                return
            p = found
        ep.send(self._param_value(p, store.index(p.name)))

    def _param_set(self, ep: Endpoint, msg: Any) -> None:
        """PARAM_SET: the new value echoed (PARAM_VALUE); refused, PARAM_ERROR and then the
        unchanged value (what a client that does not read PARAM_ERROR waits for)."""
        store = self.vehicle.params
        name = _param_name(msg.param_id)
        p, error, code = store.set(name, msg.param_type, msg.param_value)
        if error:
            self.statustext(WARNING, f"Param {error}")
            self._param_error(ep, msg, name, -1 if p is None else store.index(p.name), code)
        if p is not None:
            ep.send(self._param_value(p, store.index(p.name)))


def _int(x: float, default: int = -1) -> int:
    """A command parameter as an integer (NaN, the "unused" marker, gives ``default``)."""
    return int(round(x)) if math.isfinite(x) and abs(x) < 2**31 else default


def _param_name(raw: object) -> str:
    if isinstance(raw, bytes):
        return raw.split(b"\x00", 1)[0].decode(errors="replace")
    return str(raw).split("\x00", 1)[0]
