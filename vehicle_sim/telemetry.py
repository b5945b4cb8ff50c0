"""MAVLink messages built from a :class:`vehicle_sim.vehicle.Vehicle`: the one ENU→NED boundary.

Every time field is simulation time since the vehicle's boot (``time_boot_ms`` = ms since the
start of the run or the last reboot, ``time_usec`` = µs). Reported states are the navigation
estimate (truth + navigation error), never the truth. ODOMETRY carries the navigation unit's
covariance: ``pose_covariance`` is the upper triangle (row-major, 21 floats) of the 6×6
covariance of ``[x, y, z, roll, pitch, yaw]`` (NED, m², rad²), ``velocity_covariance`` that of
``[vx, vy, vz, p, q, r]`` in the body FRD frame (speed noise variance on the linear part,
yaw/pitch-rate noise on the angular part).
"""

from __future__ import annotations

import math
import time

import numpy as np

from planner.angles import FloatArray
from planner.config import Scenario
from planner.frames import GeodeticOrigin, enu_to_ned, yaw_enu_to_ned
from planner.models import navigation_sigma
from swarmlink import px4 as modes
from swarmlink import swarmtrack as mavlink
from vehicle_sim.component_metadata import GENERAL_URI
from vehicle_sim.params import BATTERY_CELLS, CELL_V_EMPTY, CELL_V_FULL
from vehicle_sim.vehicle import LandedState, Vehicle

MAV_TYPE_FIXED_WING = mavlink.MAV_TYPE_FIXED_WING
MAV_AUTOPILOT_PX4 = mavlink.MAV_AUTOPILOT_PX4

#: Sensors the emulated autopilot has (SYS_STATUS bits); all present, enabled and healthy.
SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
)
#: Sensors reported unhealthy once the vehicle has crashed.
CRASH_UNHEALTHY = (mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_AHRS
                   | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL)
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
    | mavlink.MAV_PROTOCOL_CAPABILITY_FTP
)
#: PX4 v1.15.0 release, encoded as PX4 does (major << 24 | minor << 16 | patch << 8 | 0xFF).
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 0xFF
FLIGHT_SW_NAME = "1.15.0"
BATTERY_ENDURANCE_S = 3600.0


GNSS_SATELLITES = 12


def _upper_triangle(cov: FloatArray) -> list[float]:
    """Row-major upper triangle of a 6×6 matrix (21 values), MAVLink's covariance layout."""
    return [float(cov[i, j]) for i in range(6) for j in range(i, 6)]


def euler_to_quaternion(roll: float, pitch: float, yaw: float) -> list[float]:
    """NED/FRD Euler angles (ZYX) to a quaternion ``[w, x, y, z]``."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]


class TelemetryBuilder:
    """Builds the telemetry messages of one vehicle (and its radar) for a given sim time."""

    def __init__(self, scenario: Scenario, vehicle: Vehicle) -> None:
        self.scenario = scenario
        self.vehicle = vehicle
        o = scenario.origin
        self._geodetic = GeodeticOrigin(o.lat_deg, o.lon_deg, o.alt_m)
        sig = navigation_sigma(scenario.navigation)
        a = scenario.airframe
        # [x, y, z, roll, pitch, yaw] in NED; ENU->NED swaps the equal horizontal sigmas
        pose_var = np.array([sig[1], sig[0], sig[2], sig[3], sig[3], sig[4]]) ** 2
        vel_var = np.array([a.speed_noise_mps, a.speed_noise_mps, a.speed_noise_mps,
                            a.pitch_rate_noise_radps, a.pitch_rate_noise_radps,
                            a.yaw_rate_noise_radps]) ** 2
        self._gnss_sigma_m = (float(sig[0]), float(sig[2]))
        self._pose_cov = _upper_triangle(np.diag(pose_var))
        self._vel_cov = _upper_triangle(np.diag(vel_var))
        home = vehicle.home_m
        lat, lon, alt = self._geodetic.to_geodetic(home)
        self._home_geo = (int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)))

    def heartbeat(self) -> mavlink.MAVLink_message:
        v = self.vehicle
        if v.crashed:
            status = mavlink.MAV_STATE_FLIGHT_TERMINATION
        elif v.armed:
            status = mavlink.MAV_STATE_ACTIVE
        else:
            status = mavlink.MAV_STATE_STANDBY
        return mavlink.MAVLink_heartbeat_message(
            MAV_TYPE_FIXED_WING, MAV_AUTOPILOT_PX4, modes.base_mode(v.mode, v.armed),
            v.mode.custom_mode, status, 3)

    def attitude(self, t_s: float) -> mavlink.MAVLink_message:
        e = self.vehicle.estimate()
        return mavlink.MAVLink_attitude_message(
            self._ms(t_s), e.roll_rad, e.pitch_rad, float(yaw_enu_to_ned(e.yaw_rad)), 0.0,
            e.pitch_rate_radps, -e.yaw_rate_radps)

    def local_position_ned(self, t_s: float) -> mavlink.MAVLink_message:
        e = self.vehicle.estimate()
        p = enu_to_ned(e.position_m)
        vel = enu_to_ned(e.velocity_mps)
        return mavlink.MAVLink_local_position_ned_message(
            self._ms(t_s), float(p[0]), float(p[1]), float(p[2]),
            float(vel[0]), float(vel[1]), float(vel[2]))

    def global_position_int(self, t_s: float) -> mavlink.MAVLink_message:
        e = self.vehicle.estimate()
        lat, lon, alt = self._geodetic.to_geodetic(e.position_m)
        vel = enu_to_ned(e.velocity_mps)
        hdg = math.degrees(float(yaw_enu_to_ned(e.yaw_rad))) % 360.0
        return mavlink.MAVLink_global_position_int_message(
            self._ms(t_s), int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
            int(round(float(e.position_m[2]) * 1000)), _clip16(vel[0] * 100),
            _clip16(vel[1] * 100), _clip16(vel[2] * 100), int(round(hdg * 100)) % 36000)

    def odometry(self, t_s: float) -> mavlink.MAVLink_message:
        e = self.vehicle.estimate()
        p = enu_to_ned(e.position_m)
        yaw = float(yaw_enu_to_ned(e.yaw_rad))
        q = euler_to_quaternion(e.roll_rad, e.pitch_rad, yaw)
        # body FRD velocity of the true velocity, rotated with the estimated attitude (ZYX)
        v_ned = enu_to_ned(e.velocity_mps)
        v_frd = _ned_to_frd(v_ned, e.roll_rad, e.pitch_rad, yaw)
        return mavlink.MAVLink_odometry_message(
            self._us(t_s), mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
            float(p[0]), float(p[1]), float(p[2]), q,
            float(v_frd[0]), float(v_frd[1]), float(v_frd[2]),
            0.0, e.pitch_rate_radps, -e.yaw_rate_radps, self._pose_cov, self._vel_cov,
            0, mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100)

    def sys_status(self, t_s: float) -> mavlink.MAVLink_message:
        health = SENSORS & ~CRASH_UNHEALTHY if self.vehicle.crashed else SENSORS
        # no geofence, hence never breached (MAVProxy reads a missing health bit as a breach)
        health |= mavlink.MAV_SYS_STATUS_GEOFENCE
        remaining = self._battery_remaining(t_s)
        return mavlink.MAVLink_sys_status_message(
            SENSORS, SENSORS, health, 100, self._battery_mv(remaining), 1500, int(remaining),
            0, 0, 0, 0, 0, 0)

    def extended_sys_state(self) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_extended_sys_state_message(
            mavlink.MAV_VTOL_STATE_UNDEFINED, int(self.vehicle.landed))

    def home_position(self, t_s: float) -> mavlink.MAVLink_message:
        h = enu_to_ned(self.vehicle.home_m)
        lat, lon, alt = self._home_geo
        return mavlink.MAVLink_home_position_message(
            lat, lon, alt, float(h[0]), float(h[1]), float(h[2]), [1.0, 0.0, 0.0, 0.0],
            0.0, 0.0, 0.0, self._us(t_s))

    def battery_status(self, t_s: float) -> mavlink.MAVLink_message:
        remaining = self._battery_remaining(t_s)
        cell_mv = self._battery_mv(remaining) // BATTERY_CELLS
        voltages = [cell_mv] * BATTERY_CELLS + [65535] * (10 - BATTERY_CELLS)
        consumed_mah = int(5000 * (100.0 - remaining) / 100.0)
        return mavlink.MAVLink_battery_status_message(
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 2500, voltages,
            1500, consumed_mah, -1, int(remaining),
            int(max(0.0, BATTERY_ENDURANCE_S - t_s)), mavlink.MAV_BATTERY_CHARGE_STATE_OK)

    def autopilot_version(self) -> mavlink.MAVLink_message:
        sysid = self.vehicle.system_id
        return mavlink.MAVLink_autopilot_version_message(
            CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
            0x5357_0000_0000 + sysid)

    def flight_information(self, t_s: float) -> mavlink.MAVLink_message:
        """Upstream's reading (the fields are "misnamed UTC"): arming and take-off times in µs
        since boot (0: not armed / not taken off; at least 1 ms for the scenario's start,
        armed and flying at boot), the landing time in ms since boot, and the flight counter
        (one more at each disarm) as the flight id."""
        v = self.vehicle

        def since_boot_us(at_s: float | None) -> int:
            return 0 if at_s is None else max(1000, self._us(at_s))

        landed_ms = 0 if v.landed_at_s is None else self._ms(v.landed_at_s)
        return mavlink.MAVLink_flight_information_message(
            self._ms(t_s), since_boot_us(v.armed_at_s), since_boot_us(v.took_off_at_s),
            v.flights, landed_ms)

    def protocol_version(self) -> mavlink.MAVLink_message:
        """MAVLink 2 only (PX4 answers the handshake with 200, 100, 200)."""
        return mavlink.MAVLink_protocol_version_message(200, 100, 200, [0] * 8, [0] * 8)

    def component_metadata(self, t_s: float, general_crc: int) -> mavlink.MAVLink_message:
        """Where the general metadata file is (MAVLink FTP) and its CRC."""
        return mavlink.MAVLink_component_metadata_message(self._ms(t_s), general_crc,
                                                          GENERAL_URI.encode())

    def gps_raw_int(self, t_s: float) -> mavlink.MAVLink_message:
        """What PX4's GNSS driver reports: a 3D fix at the navigation estimate, with the
        navigation unit's horizontal and vertical σ as accuracies (MAVSDK's GPS info)."""
        e = self.vehicle.estimate()
        lat, lon, alt = self._geodetic.to_geodetic(e.position_m)
        ground = float(np.hypot(e.velocity_mps[0], e.velocity_mps[1]))
        cog = math.degrees(float(yaw_enu_to_ned(math.atan2(e.velocity_mps[1],
                                                           e.velocity_mps[0])))) % 360.0
        h_acc_mm, v_acc_mm = (int(round(1000 * s)) for s in self._gnss_sigma_m)
        return mavlink.MAVLink_gps_raw_int_message(
            self._us(t_s), mavlink.GPS_FIX_TYPE_3D_FIX, int(round(lat * 1e7)),
            int(round(lon * 1e7)), int(round(alt * 1000)), 80, 120, int(round(ground * 100)),
            int(round(cog * 100)) % 36000, GNSS_SATELLITES, int(round(alt * 1000)),
            h_acc_mm, v_acc_mm, int(round(1000 * self.scenario.airframe.speed_noise_mps)), 0, 0)

    def system_time(self, t_s: float) -> mavlink.MAVLink_message:
        """The host's UTC (as PX4 SITL reports it) and the time since boot (sim time)."""
        return mavlink.MAVLink_system_time_message(int(time.time() * 1e6), self._ms(t_s))

    def vfr_hud(self) -> mavlink.MAVLink_message:
        e = self.vehicle.estimate()
        hdg = int(round(math.degrees(float(yaw_enu_to_ned(e.yaw_rad))))) % 360
        ground = float(np.hypot(e.velocity_mps[0], e.velocity_mps[1]))
        throttle = 0 if not self.vehicle.armed else 50
        return mavlink.MAVLink_vfr_hud_message(
            e.speed_mps, ground, hdg, throttle, float(e.position_m[2]) + self._geodetic.alt_m,
            float(e.velocity_mps[2]))

    def radar(self, t_s: float, measurement: FloatArray) -> mavlink.MAVLink_message:
        r = self.scenario.radar
        return mavlink.MAVLink_swarmtrack_radar_message(
            self._us(t_s), 0, float(measurement[0]), float(measurement[1]), float(measurement[2]),
            r.range_var_m2, r.angle_var_rad2, r.angle_var_rad2)

    def _ms(self, t_s: float) -> int:
        """``time_boot_ms``: from the vehicle's last boot (the run's start, or a reboot)."""
        return _ms(t_s - self.vehicle.boot_s)

    def _us(self, t_s: float) -> int:
        return _us(t_s - self.vehicle.boot_s)

    def _battery_remaining(self, t_s: float) -> float:
        return max(0.0, 100.0 * (1.0 - t_s / BATTERY_ENDURANCE_S))

    @staticmethod
    def _battery_mv(remaining: float) -> int:
        span_mv = 1000 * (CELL_V_FULL - CELL_V_EMPTY)
        return int(BATTERY_CELLS * (1000 * CELL_V_EMPTY + span_mv * remaining / 100.0))

    @property
    def landed_state(self) -> LandedState:
        return self.vehicle.landed


def sim_step(step: int, t_s: float, dt_s: float, lockstep: bool) -> mavlink.MAVLink_message:
    """SWARMTRACK_SIM_STEP for the end of step ``step`` (send from component SIM_COMPONENT_ID)."""
    return mavlink.MAVLink_swarmtrack_sim_step_message(_us(t_s), step, int(round(dt_s * 1e6)),
                                                       int(lockstep))


def _ned_to_frd(v: FloatArray, roll: float, pitch: float, yaw: float) -> FloatArray:
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    r = np.array([
        [cp * cy, cp * sy, -sp],
        [sr * sp * cy - cr * sy, sr * sp * sy + cr * cy, sr * cp],
        [cr * sp * cy + sr * sy, cr * sp * sy - sr * cy, cr * cp],
    ])
    out: FloatArray = r @ np.asarray(v, dtype=float)
    return out


def _ms(t_s: float) -> int:
    return int(round(t_s * 1000.0)) & 0xFFFFFFFF


def _us(t_s: float) -> int:
    return int(round(t_s * 1e6))


def _clip16(x: float) -> int:
    return int(max(-32768, min(32767, round(float(x)))))
