"""One emulated UAV: PX4-like state machine, setpoint handling and inner loop (no sockets).

Notation: ENU state ``s = [x, y, z, φ, β]`` (m, m, m, rad, rad; φ flight-path pitch, β yaw
counter-clockwise from east), input ``u = [V, φ̇, β̇]`` (m/s, rad/s, rad/s), the paper's
model (docs/design.md#models, :func:`planner.models.uav_step`). NED appears only in setpoints and
in what
:mod:`vehicle_sim.telemetry` puts on the wire.

Vehicle type: the model has a minimum speed and no hover, i.e. it is a fixed wing, so the
emulator reports ``MAV_TYPE_FIXED_WING`` (what PX4's plane SITL reports).

Start: the scenario starts in flight, so each vehicle starts **armed, airborne, in
AUTO.LOITER** at its scenario state. On the ground (after AUTO.LAND) it only moves again
after arming and MAV_CMD_NAV_TAKEOFF.

Inner loop (every physics step, gains ``K_φ = 2 /s``, ``K_β = 1 /s``, ``K_h = 0.2 /s``):

- OFFBOARD, from the last valid velocity setpoint ``v`` (NED, m/s):
  ``V = clip(|v|, V_min, V_max)``; ``φ_cmd = clip(atan2(−v_d, |v_h|), ±φ_lim)``;
  ``φ̇ = K_φ (φ_cmd − φ)``; ``β̇ = −yaw_rate`` if the setpoint's yaw rate is used (type_mask),
  else ``K_β wrap(χ − β)`` with the course ``χ`` of ``v_h`` (if ``|v_h| ≥ 0.5``), else
  ``K_β wrap(β_yaw − β)`` if yaw is used, else 0. The position part of a setpoint is not
  tracked. Everything is then clipped to the airframe's envelope
  (:func:`vehicle_sim.truth.clip_input`).
- AUTO.LOITER ("hold"): circle clockwise (PX4's default) at ``V_min`` with radius
  NAV_LOITER_RAD around a centre placed abeam to the right on entry (so the entry is
  tangential), holding the entry altitude. A fixed wing cannot stop; this is PX4's Hold.
- POSCTL: with no pilot, hold the entry heading and altitude at trim speed.
- AUTO.RTL: fly at trim speed to the closest of home (at RTL_RETURN_ALT) and the uploaded
  rally points (at theirs; PX4's RTL_TYPE 0), then loiter around it.
- AUTO.LAND: hold heading at ``V_min`` and pitch ``−φ_lim`` until ``z ≤ 0``; then landed and
  disarmed (PX4 auto-disarm).
- AUTO.TAKEOFF: hold heading at trim speed and pitch ``+φ_lim`` up to MIS_TAKEOFF_ALT (or the
  command's altitude), then AUTO.LOITER.

Truth motion: ``s ← uav_step(s, clip(u) + m, Δt)`` with pitch clipped to ``±φ_lim``, exactly
:class:`vehicle_sim.truth.UavTruth`'s step, except that the process noise ``m ~ N(0, Σm)`` is
drawn once per scenario step (0.1 s) and held over its physics sub-steps, so the noise has
the paper's per-ΔT statistics whatever the physics rate.

Offboard loss: in OFFBOARD, if no valid setpoint arrived for longer than COM_OF_LOSS_T (s,
simulation time) the vehicle switches to the COM_OBL_RC_ACT mode (default AUTO.LOITER) and
says so (STATUSTEXT). Switching to OFFBOARD is denied unless the last valid setpoint is
younger than COM_OF_LOSS_T (setpoints are streaming). Invalid setpoints (non-finite or
absurd values, unsupported frame or type_mask) are rejected with a STATUSTEXT and change
nothing.

Reboot (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, disarmed only): silent for REBOOT_S, then back
with its boot clock restarted and its parameters and plans kept.

Obstacles: entering an obstacle cylinder, or reaching the ground outside AUTO.LAND, crashes
the vehicle: it reports it (STATUSTEXT), disarms and stops moving.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from planner.angles import FloatArray, wrap_angle
from planner.config import Scenario
from planner.models import clip_input, uav_step
from swarmlink import px4 as modes
from swarmlink import swarmtrack as mavlink
from vehicle_sim.mission import MissionItem
from vehicle_sim.mission_flight import GEOFENCE_ACTIONS, Geofence, MissionFlight, item_enu
from vehicle_sim.params import OFFBOARD_LOSS_ACTIONS, ParamStore, vehicle_params
from vehicle_sim.truth import NavigationError

K_PITCH_PER_S = 2.0
K_YAW_PER_S = 1.0
K_ALT_PER_S = 0.2
MIN_COURSE_SPEED_MPS = 0.5
MAX_SETPOINT_SPEED_MPS = 200.0
MAX_SETPOINT_YAW_RATE_RADPS = 10.0
MAX_SETPOINT_DISTANCE_M = 1e6
#: How long a rebooting vehicle is silent (PX4 SITL takes a few seconds to come back).
REBOOT_S = 3.0
MIN_ORBIT_RADIUS_M, MAX_ORBIT_RADIUS_M = 25.0, 10_000.0
GRAVITY_MPS2 = 9.80665

# MAV_RESULT
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
# MAV_SEVERITY
EMERGENCY, ALERT, CRITICAL, ERROR, WARNING, NOTICE, INFO = 0, 1, 2, 3, 4, 5, 6

# SET_POSITION_TARGET_*.type_mask bits (POSITION_TARGET_TYPEMASK)
_IGNORE_PX, _IGNORE_PY, _IGNORE_PZ = 1, 2, 4
_IGNORE_VX, _IGNORE_VY, _IGNORE_VZ = 8, 16, 32
_IGNORE_YAW, _IGNORE_YAW_RATE = 1024, 2048
# MAV_FRAME values accepted for velocity setpoints
FRAME_LOCAL_NED, FRAME_LOCAL_OFFSET_NED, FRAME_BODY_NED, FRAME_BODY_OFFSET_NED = 1, 7, 8, 9


class LandedState(IntEnum):
    """MAV_LANDED_STATE."""

    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


@dataclass(frozen=True)
class VelocitySetpoint:
    """A validated offboard setpoint: NED velocity and/or a position (ENU about the origin),
    and optional NED yaw / yaw rate."""

    velocity_ned_mps: tuple[float, float, float] | None
    yaw_ned_rad: float | None
    yaw_rate_ned_radps: float | None
    received_s: float
    position_enu_m: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class VehicleEvent:
    """Something to announce (STATUSTEXT) and log: MAV_SEVERITY and a text ≤ 50 chars."""

    severity: int
    text: str
    t_s: float


@dataclass
class Estimate:
    """The navigation estimate the vehicle reports (truth + navigation error), ENU.

    ``position_m: [3]``, ``velocity_mps: [3]`` (true inertial velocity; the error model has
    no velocity part), ``pitch_rad``, ``yaw_rad`` (ENU), ``roll_rad`` (coordinated-turn bank
    ``atan(V β̇_ned / g)``, right wing down positive).
    """

    position_m: FloatArray
    velocity_mps: FloatArray
    pitch_rad: float
    yaw_rad: float
    roll_rad: float
    yaw_rate_radps: float
    pitch_rate_radps: float
    speed_mps: float


@dataclass
class Vehicle:
    """State machine and dynamics of UAV ``index`` of a scenario (MAVLink system index+1)."""

    scenario: Scenario
    index: int
    rng_process: np.random.Generator
    rng_navigation: np.random.Generator
    params: ParamStore = field(init=False)
    state: FloatArray = field(init=False)
    mode: modes.Px4Mode = field(init=False, default=modes.LOITER)
    armed: bool = True
    landed: LandedState = LandedState.IN_AIR
    crashed: bool = False
    setpoint: VelocitySetpoint | None = None
    events: list[VehicleEvent] = field(default_factory=list)
    rejected_setpoints: int = 0
    #: Simulation time of the last boot: ``time_boot_ms`` and ``time_usec`` count from it.
    boot_s: float = 0.0
    #: The vehicle is off (rebooting) until this time.
    down_until_s: float = -math.inf
    #: Simulation times of the last arming and take-off (None: disarmed, on the ground);
    #: the scenario starts armed and in flight.
    armed_at_s: float | None = 0.0
    took_off_at_s: float | None = 0.0
    landed_at_s: float | None = None
    #: Flights flown: one more at each disarm (FLIGHT_INFORMATION's flight id).
    flights: int = 0

    def __post_init__(self) -> None:
        cfg = self.scenario.uavs[self.index]
        self.system_id = self.index + 1
        self.airframe = self.scenario.airframe
        self.params = vehicle_params(self.scenario, self.index, self.system_id)
        self.boot_s = -cfg.clock_offset_s
        self.state = np.array([*cfg.initial_position_m, cfg.initial_pitch_rad,
                               cfg.initial_yaw_rad], dtype=float)
        self.home_m = np.array([cfg.initial_position_m[0], cfg.initial_position_m[1], 0.0])
        self.nav = NavigationError(self.scenario.navigation, self.rng_navigation)
        self.u_applied = np.array([cfg.initial_speed_mps, 0.0, 0.0])
        self.noise = np.zeros(3)
        self._noise_std = np.array([self.airframe.speed_noise_mps,
                                    self.airframe.pitch_rate_noise_radps,
                                    self.airframe.yaw_rate_noise_radps])
        self._hold_alt_m = float(self.state[2])
        self._hold_yaw_rad = float(self.state[4])
        self._loiter_center_m = np.zeros(2)
        self._takeoff_alt_m = float(self.state[2])
        self._t_s = 0.0
        self._speed_override_mps: float | None = None
        self._loiter_radius_m: float | None = None
        self._loiter_ccw = False
        self._loiter_speed_mps: float | None = None
        self.flight = MissionFlight(self.scenario)
        self.fence = Geofence.from_scenario(self.scenario)
        self.fence_breaches = 0
        self._fence_breached = False
        self.rally_m: list[FloatArray] = []
        self._rtl_target_m = np.array([*self.home_m[:2], self.params.value("RTL_RETURN_ALT")])
        self._enter_loiter(self.state[:2].copy(), abeam=True)

    # ---------------------------------------------------------------- commands
    def _say(self, severity: int, text: str) -> None:
        self.events.append(VehicleEvent(severity, text[:50], self._t_s))

    def set_time(self, t_s: float) -> None:
        """Tell the vehicle the current simulation time (used to stamp setpoints and events)."""
        self._t_s = t_s

    def arm(self, arm: bool, force: bool = False) -> int:
        """MAV_CMD_COMPONENT_ARM_DISARM; idempotent. Returns a MAV_RESULT."""
        if self.crashed:
            return DENIED
        if arm:
            if not self.armed:
                self.armed = True
                self.armed_at_s = self._t_s
                self.took_off_at_s = self.landed_at_s = None
                self._say(INFO, "Armed")
            return ACCEPTED
        if not self.armed:
            return ACCEPTED
        if self.landed == LandedState.ON_GROUND:
            self.armed = False
            self.armed_at_s = None
            self.flights += 1
            self._say(INFO, "Disarmed")
            return ACCEPTED
        if force:
            self._crash("Force-disarmed in air: flight terminated")
            return ACCEPTED
        self._say(WARNING, "Disarming denied: not landed")
        return DENIED

    def set_mode(self, mode: modes.Px4Mode) -> int:
        """DO_SET_MODE / SET_MODE; idempotent. Returns a MAV_RESULT."""
        if self.crashed:
            return DENIED
        if mode == self.mode:
            return ACCEPTED
        if mode not in modes.SUPPORTED_MODES:
            self._say(WARNING, f"Mode {mode.name} not supported")
            return DENIED
        if mode == modes.OFFBOARD and not self.setpoints_streaming():
            self._say(WARNING, "Offboard denied: no setpoints streaming")
            return DENIED
        if mode == modes.MISSION and not self.flight.items:
            self._say(WARNING, "Mission rejected: no mission")
            return DENIED
        if mode == modes.TAKEOFF:
            return self.takeoff(None)
        if self.landed == LandedState.ON_GROUND and mode != modes.LAND:
            # on the ground only take-off moves the vehicle (a mission's first item may be
            # one); keep the mode request
            self.mode = mode
            if mode == modes.MISSION:
                self.flight.start()
            return ACCEPTED
        self._enter(mode)
        return ACCEPTED

    def takeoff(self, altitude_m: float | None) -> int:
        """MAV_CMD_NAV_TAKEOFF (altitude above home, m; NaN/None: MIS_TAKEOFF_ALT)."""
        if self.crashed:
            return DENIED
        if not self.armed:
            self._say(WARNING, "Takeoff denied: disarmed")
            return DENIED
        if altitude_m is not None and math.isfinite(altitude_m) and altitude_m > 0:
            self._takeoff_alt_m = float(altitude_m)
        else:
            self._takeoff_alt_m = self.params.value("MIS_TAKEOFF_ALT")
        if self.mode != modes.TAKEOFF:
            self.mode = modes.TAKEOFF
            self._hold_yaw_rad = float(self.state[4])
            if self.landed == LandedState.ON_GROUND:
                self.landed = LandedState.TAKEOFF
                self.took_off_at_s = self._t_s
                self.u_applied[0] = self._trim_speed()
            self._say(INFO, "Takeoff")
        return ACCEPTED

    def land(self) -> int:
        return self.set_mode(modes.LAND)

    def change_speed(self, speed_mps: float) -> int:
        """MAV_CMD_DO_CHANGE_SPEED: the speed of the automatic modes (−1: unchanged)."""
        a = self.airframe
        if speed_mps == -1.0:
            return ACCEPTED
        if not math.isfinite(speed_mps) or not a.speed_min_mps <= speed_mps <= a.speed_max_mps:
            self._say(WARNING, f"Speed denied: {a.speed_min_mps:g}-{a.speed_max_mps:g} m/s")
            return DENIED
        self._speed_override_mps = float(speed_mps)
        return ACCEPTED

    def reposition(self, center_xy_m: FloatArray, altitude_m: float | None) -> int:
        """MAV_CMD_DO_REPOSITION (go-to): AUTO.LOITER about the point (PX4's fixed wing)."""
        if self.crashed or self.landed != LandedState.IN_AIR:
            return DENIED
        self._enter(modes.LOITER)
        self._loiter_center_m = np.asarray(center_xy_m, dtype=float).copy()
        if altitude_m is not None:
            self._hold_alt_m = float(altitude_m)
        self._say(INFO, "Reposition")
        return ACCEPTED

    def orbit(self, center_xy_m: FloatArray | None, radius_m: float, speed_mps: float | None,
              altitude_m: float | None) -> int:
        """MAV_CMD_DO_ORBIT: circle ``center`` (None: here) at ``|radius_m|``, clockwise when
        positive, at ``speed_mps`` (None: the loiter's); flown as AUTO.LOITER."""
        if self.crashed or self.landed != LandedState.IN_AIR:
            return DENIED
        if not math.isfinite(radius_m) or not MIN_ORBIT_RADIUS_M <= abs(radius_m) \
                <= MAX_ORBIT_RADIUS_M:
            self._say(WARNING, f"Orbit denied: radius {MIN_ORBIT_RADIUS_M:g}-"
                      f"{MAX_ORBIT_RADIUS_M:g} m")
            return DENIED
        a = self.airframe
        if speed_mps is not None and not a.speed_min_mps <= speed_mps <= a.speed_max_mps:
            speed_mps = float(np.clip(speed_mps, a.speed_min_mps, a.speed_max_mps))
        self._enter(modes.LOITER)
        self._loiter_center_m = (self.state[:2].copy() if center_xy_m is None
                                 else np.asarray(center_xy_m, dtype=float).copy())
        self._loiter_radius_m = abs(float(radius_m))
        self._loiter_ccw = radius_m < 0
        self._loiter_speed_mps = speed_mps
        if altitude_m is not None:
            self._hold_alt_m = float(altitude_m)
        self._say(INFO, "Orbit")
        return ACCEPTED

    def return_to_launch(self) -> int:
        return self.set_mode(modes.RTL)

    def reboot(self, action: int) -> int:
        """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN's autopilot action (param1): 1 reboots, only
        disarmed (as PX4: "disarm first"); 0 does nothing; shutdown and bootloader are not
        emulated. The vehicle is silent for :data:`REBOOT_S`, then its boot clock restarts;
        parameters, flight plan, fence and rally points persist (PX4's dataman)."""
        if action == 0:
            return ACCEPTED
        if action != 1:
            return UNSUPPORTED
        if self.crashed:
            return DENIED
        if self.armed:
            self._say(WARNING, "Reboot denied: disarm first")
            return DENIED
        self._say(INFO, "Rebooting")
        self.down_until_s = self._t_s + REBOOT_S
        self.boot_s = self.down_until_s
        self.setpoint = None
        self.mode = modes.LOITER
        return ACCEPTED

    def is_down(self, t_s: float) -> bool:
        return t_s < self.down_until_s

    def offer_setpoint(self, frame: int, type_mask: int, velocity_mps: tuple[float, float, float],
                       yaw_rad: float, yaw_rate_radps: float,
                       position_m: tuple[float, float, float] | None = None,
                       position_is_enu: bool = False) -> str | None:
        """Validate and store a SET_POSITION_TARGET_LOCAL_NED (``position_m`` NED about the
        origin, or about the vehicle in LOCAL_OFFSET_NED) or, with ``position_is_enu``, a
        SET_POSITION_TARGET_GLOBAL_INT already converted; returns an error text or None.
        A setpoint with a position and no velocity is flown to (then circled); one with both
        flies the velocity."""
        uses_position = position_m is not None and not type_mask & (
            _IGNORE_PX | _IGNORE_PY | _IGNORE_PZ)
        error = self._validate_setpoint(frame, type_mask, velocity_mps, yaw_rad, yaw_rate_radps,
                                        position_m if uses_position else None, position_is_enu)
        if error is not None:
            self.rejected_setpoints += 1
            return error
        position_enu = None
        if uses_position:
            assert position_m is not None
            p = np.array(position_m, dtype=float)
            enu = p if position_is_enu else np.array([p[1], p[0], -p[2]])
            if not position_is_enu and frame == FRAME_LOCAL_OFFSET_NED:
                enu = enu + self.estimate().position_m
            position_enu = (float(enu[0]), float(enu[1]), float(enu[2]))
        if type_mask & (_IGNORE_VX | _IGNORE_VY | _IGNORE_VZ):
            self.setpoint = VelocitySetpoint(
                None, None if type_mask & _IGNORE_YAW else float(yaw_rad), None, self._t_s,
                position_enu)
            return None
        v = np.array(velocity_mps, dtype=float)
        if frame in (FRAME_BODY_NED, FRAME_BODY_OFFSET_NED):
            # forward, right, down in the heading-aligned frame -> NED
            psi = float(np.pi / 2 - self.estimate().yaw_rad)
            c, s = math.cos(psi), math.sin(psi)
            v = np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])
        self.setpoint = VelocitySetpoint(
            (float(v[0]), float(v[1]), float(v[2])),
            None if type_mask & _IGNORE_YAW else float(yaw_rad),
            None if type_mask & _IGNORE_YAW_RATE else float(yaw_rate_radps),
            self._t_s, position_enu,
        )
        return None

    @staticmethod
    def _validate_setpoint(frame: int, type_mask: int, v: tuple[float, float, float],
                           yaw: float, yaw_rate: float,
                           position: tuple[float, float, float] | None = None,
                           position_is_enu: bool = False) -> str | None:
        if not position_is_enu and frame not in (FRAME_LOCAL_NED, FRAME_LOCAL_OFFSET_NED,
                                                 FRAME_BODY_NED, FRAME_BODY_OFFSET_NED):
            return f"Setpoint rejected: frame {frame} unsupported"
        if position is not None:
            if frame in (FRAME_BODY_NED, FRAME_BODY_OFFSET_NED) and not position_is_enu:
                return "Setpoint rejected: body-frame position"
            if not all(math.isfinite(c) and abs(c) < MAX_SETPOINT_DISTANCE_M for c in position):
                return "Setpoint rejected: invalid position"
        velocity_ignored = bool(type_mask & (_IGNORE_VX | _IGNORE_VY | _IGNORE_VZ))
        if velocity_ignored and position is None:
            return "Setpoint rejected: position or velocity required"
        if velocity_ignored:
            if not type_mask & _IGNORE_YAW and (not math.isfinite(yaw) or abs(yaw) > 2 * math.pi):
                return "Setpoint rejected: invalid yaw"
            return None
        if not all(math.isfinite(c) for c in v):
            return "Setpoint rejected: non-finite velocity"
        if math.sqrt(sum(c * c for c in v)) > MAX_SETPOINT_SPEED_MPS:
            return "Setpoint rejected: absurd velocity"
        if not type_mask & _IGNORE_YAW and (not math.isfinite(yaw) or abs(yaw) > 2 * math.pi):
            return "Setpoint rejected: invalid yaw"
        if not type_mask & _IGNORE_YAW_RATE and (
            not math.isfinite(yaw_rate) or abs(yaw_rate) > MAX_SETPOINT_YAW_RATE_RADPS
        ):
            return "Setpoint rejected: invalid yaw rate"
        return None

    def setpoints_streaming(self) -> bool:
        """Whether the last valid setpoint is younger than COM_OF_LOSS_T."""
        if self.setpoint is None:
            return False
        return self._t_s - self.setpoint.received_s <= self.params.value("COM_OF_LOSS_T")

    # ---------------------------------------------------------------- modes
    def _trim_speed(self) -> float:
        if self._speed_override_mps is not None:
            return self._speed_override_mps
        return self.params.value("FW_AIRSPD_TRIM")

    def _enter_loiter(self, center_xy_m: FloatArray, abeam: bool) -> None:
        self._loiter_radius_m = None  # NAV_LOITER_RAD, clockwise, at the minimum speed
        self._loiter_ccw = False
        self._loiter_speed_mps = None
        if abeam:
            r = self.params.value("NAV_LOITER_RAD")
            b = float(self.state[4])
            center_xy_m = self.state[:2] + r * np.array([math.sin(b), -math.cos(b)])
        self._loiter_center_m = np.asarray(center_xy_m, dtype=float).copy()

    def _enter(self, mode: modes.Px4Mode) -> None:
        self.mode = mode
        self._hold_alt_m = float(self.state[2])
        self._hold_yaw_rad = float(self.state[4])
        if mode == modes.LOITER:
            self._enter_loiter(self.state[:2], abeam=True)
        elif mode == modes.LAND:
            self.landed = LandedState.LANDING
            self._say(INFO, "Landing")
        elif mode == modes.RTL:
            self._enter_rtl()
        elif mode == modes.MISSION:
            self.flight.start()
            self._say(INFO, f"Mission: item {self.flight.current + 1} of "
                      f"{len(self.flight.items)}")
        if mode != modes.LAND and self.landed == LandedState.LANDING:
            self.landed = LandedState.IN_AIR

    def _enter_rtl(self) -> None:
        """RTL to the closest of home and the rally points (PX4's RTL_TYPE 0), at the rally
        point's altitude or RTL_RETURN_ALT for home."""
        home = np.array([*self.home_m[:2], self.params.value("RTL_RETURN_ALT")])
        here = self.state[:2]
        best = min([home, *self.rally_m], key=lambda p: float(np.hypot(*(p[:2] - here))))
        self._rtl_target_m = best
        self._hold_alt_m = float(best[2])
        if best is home:
            self._say(INFO, "Returning to launch")
        else:
            k = next(i for i, p in enumerate(self.rally_m) if p is best)
            self._say(INFO, f"RTL: rally point {k + 1}")

    def _failsafe(self) -> None:
        action = int(self.params.value("COM_OBL_RC_ACT"))
        name = OFFBOARD_LOSS_ACTIONS.get(action, "AUTO.LOITER")
        target = next(m for m in modes.SUPPORTED_MODES if m.name == name)
        self._enter(target)
        self._say(CRITICAL, f"Failsafe: offboard lost, {name}")

    def _crash(self, text: str) -> None:
        self.crashed = True
        self.armed = False
        self.armed_at_s = None
        self.flights += 1
        self.u_applied = np.zeros(3)
        self._say(EMERGENCY, text)

    # ---------------------------------------------------------------- guidance
    def _altitude_pitch(self, alt_ref_m: float, speed_mps: float) -> float:
        lim = self.airframe.pitch_limit_rad
        climb = K_ALT_PER_S * (alt_ref_m - float(self.state[2]))
        return float(np.clip(math.atan2(climb, max(speed_mps, 1e-3)), -lim, lim))

    def _heading_rate(self, course_rad: float) -> float:
        return K_YAW_PER_S * float(wrap_angle(course_rad - float(self.state[4])))

    def _loiter_guidance(self, center: FloatArray) -> tuple[float, float]:
        """The loiter's orbit (NAV_LOITER_RAD clockwise at the minimum speed, unless an orbit
        or a reposition set another): returns (V, β̇)."""
        return self._loiter_at(center, self._loiter_radius_m or self.params.value(
            "NAV_LOITER_RAD"), self._loiter_ccw, self._loiter_speed_mps)

    def _loiter_at(self, center: FloatArray, radius_m: float, ccw: bool = False,
                   speed_mps: float | None = None) -> tuple[float, float]:
        """An orbit of ``radius_m`` about ``center`` (clockwise unless ``ccw``, at
        ``speed_mps`` or the minimum speed): returns (V, β̇). From afar the course points at
        the centre, so it also flies there."""
        v = speed_mps or self.airframe.speed_min_mps
        sign = -1.0 if ccw else 1.0
        r = self.state[:2] - center
        d = float(np.hypot(r[0], r[1]))
        theta = math.atan2(float(r[1]), float(r[0]))
        course = theta - sign * (math.pi / 2 + math.atan2(d - radius_m, 0.5 * radius_m))
        return v, -sign * v / radius_m + self._heading_rate(course)

    def _mission_speed(self) -> float:
        a = self.airframe
        sp = self.flight.speed_mps
        return float(np.clip(sp, a.speed_min_mps, a.speed_max_mps)) if sp else self._trim_speed()

    def _mission_guidance(self) -> tuple[float, float, float]:
        """(V, φ_cmd, β̇) for the current item (vehicle_sim.mission_flight)."""
        item, target = self.flight.item(), self.flight.target()
        lim = self.airframe.pitch_limit_rad
        if item is None or target is None:  # complete: circle where it finished
            speed, yaw_rate = self._loiter_guidance(self._loiter_center_m)
            return speed, self._altitude_pitch(self._hold_alt_m, speed), yaw_rate
        if item.command == mavlink.MAV_CMD_NAV_TAKEOFF:
            speed = self._trim_speed()
            return speed, lim if self.landed == LandedState.TAKEOFF else \
                self._altitude_pitch(float(target[2]), speed), \
                self._heading_rate(self._hold_yaw_rad)
        speed = self._mission_speed()
        to = target[:2] - self.state[:2]
        if item.command in (mavlink.MAV_CMD_NAV_LOITER_UNLIM, mavlink.MAV_CMD_NAV_LOITER_TIME):
            radius = self.flight.loiter_radius(item, self.params.value("NAV_LOITER_RAD"))
            if float(np.hypot(*to)) <= 2.0 * radius:
                speed, yaw_rate = self._loiter_at(target[:2], radius)
                return speed, self._altitude_pitch(float(target[2]), speed), yaw_rate
        yaw_rate = self._heading_rate(math.atan2(float(to[1]), float(to[0])))
        return speed, self._altitude_pitch(float(target[2]), speed), yaw_rate

    def _advance_mission(self, t_s: float) -> None:
        before = self.flight.complete
        item = self.flight.item()
        if self.landed == LandedState.TAKEOFF and (
                item is None or item.command != mavlink.MAV_CMD_NAV_TAKEOFF):
            self.landed = LandedState.IN_AIR
        leave = self.flight.advance(self.state[:3], t_s, float(self.u_applied[0]),
                                    self.airframe.yaw_rate_limit_radps,
                                    self.params.value("NAV_ACC_RAD"),
                                    self.params.value("NAV_LOITER_RAD"))
        if leave == "land":
            self._enter(modes.LAND)
        elif leave == "rtl":
            self._enter(modes.RTL)
        elif self.flight.complete and not before:
            self._hold_alt_m = float(self.state[2])
            self._enter_loiter(self.state[:2], abeam=True)
            self._say(INFO, "Mission finished, loitering")

    def load_plan(self, mission_type: int, items: list[MissionItem]) -> None:
        """A plan uploaded or cleared (vehicle_sim.mission.MissionProtocol)."""
        if mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
            self.flight.load(items)
            if self.mode == modes.MISSION and not items:
                self._enter(modes.LOITER)
        elif mission_type == mavlink.MAV_MISSION_TYPE_FENCE:
            self.fence = Geofence.from_items(items, self.scenario)
            self._fence_breached = False
        elif mission_type == mavlink.MAV_MISSION_TYPE_RALLY:
            rtl_alt_m = self.params.value("RTL_RETURN_ALT")
            self.rally_m = [np.array([*p[:2], p[2] if p[2] > 0 else rtl_alt_m])
                            for p in (item_enu(it, self.scenario) for it in items)]

    def _check_fence(self) -> None:
        breached = self.fence.breached(self.state[:2])
        if breached and not self._fence_breached:
            self.fence_breaches += 1
            action = int(self.params.value("GF_ACTION"))
            name = GEOFENCE_ACTIONS.get(action, "warning")
            self._say(CRITICAL, f"Geofence breached, {name}")
            target = next((m for m in modes.SUPPORTED_MODES if m.name == name), None)
            if target is not None and target != self.mode:
                self._enter(target)
        self._fence_breached = breached

    def command(self) -> FloatArray:
        """The inner loop's ``u = [V, φ̇, β̇]`` for the current mode (before clipping)."""
        s = self.state
        lim = self.airframe.pitch_limit_rad
        mode = self.mode
        if mode == modes.OFFBOARD and self.setpoint is not None \
                and self.setpoint.velocity_ned_mps is None:
            assert self.setpoint.position_enu_m is not None
            target = np.array(self.setpoint.position_enu_m)
            radius = self.params.value("NAV_LOITER_RAD")
            if float(np.hypot(*(target[:2] - s[:2]))) <= 2.0 * radius:
                speed, yaw_rate = self._loiter_at(target[:2], radius)
            else:
                speed = self._trim_speed()
                to = target[:2] - s[:2]
                yaw_rate = self._heading_rate(math.atan2(float(to[1]), float(to[0])))
            pitch_cmd = self._altitude_pitch(float(target[2]), speed)
        elif mode == modes.OFFBOARD and self.setpoint is not None:
            assert self.setpoint.velocity_ned_mps is not None
            vn, ve, vd = self.setpoint.velocity_ned_mps
            vh = math.hypot(vn, ve)
            speed = math.sqrt(vh * vh + vd * vd)
            pitch_cmd = float(np.clip(math.atan2(-vd, vh), -lim, lim))
            sp = self.setpoint
            if sp.yaw_rate_ned_radps is not None:
                yaw_rate = -sp.yaw_rate_ned_radps
            elif vh >= MIN_COURSE_SPEED_MPS:
                yaw_rate = self._heading_rate(math.atan2(vn, ve))
            elif sp.yaw_ned_rad is not None:
                yaw_rate = self._heading_rate(math.pi / 2 - sp.yaw_ned_rad)
            else:
                yaw_rate = 0.0
        elif mode == modes.RTL:
            goal = self._rtl_target_m[:2]
            to_goal = goal - s[:2]
            if float(np.hypot(*to_goal)) > 2 * self.params.value("NAV_LOITER_RAD"):
                speed = self._trim_speed()
                yaw_rate = self._heading_rate(math.atan2(float(to_goal[1]), float(to_goal[0])))
            else:
                speed, yaw_rate = self._loiter_guidance(goal)
            pitch_cmd = self._altitude_pitch(self._hold_alt_m, speed)
        elif mode == modes.LAND:
            speed, pitch_cmd = self.airframe.speed_min_mps, -lim
            yaw_rate = self._heading_rate(self._hold_yaw_rad)
        elif mode == modes.TAKEOFF:
            speed = self._trim_speed()
            pitch_cmd = self._altitude_pitch(self._takeoff_alt_m, speed)
            if self.landed == LandedState.TAKEOFF:
                pitch_cmd = lim
            yaw_rate = self._heading_rate(self._hold_yaw_rad)
        elif mode == modes.MISSION:
            speed, pitch_cmd, yaw_rate = self._mission_guidance()
        elif mode == modes.POSCTL:
            speed = self._trim_speed()
            pitch_cmd = self._altitude_pitch(self._hold_alt_m, speed)
            yaw_rate = self._heading_rate(self._hold_yaw_rad)
        else:  # AUTO.LOITER, and OFFBOARD without a setpoint (cannot happen: entry denied)
            speed, yaw_rate = self._loiter_guidance(self._loiter_center_m)
            pitch_cmd = self._altitude_pitch(self._hold_alt_m, speed)
        pitch_rate = K_PITCH_PER_S * (pitch_cmd - float(s[3]))
        return np.array([speed, pitch_rate, yaw_rate])

    # ---------------------------------------------------------------- physics
    def draw_process_noise(self) -> None:
        """Draw ``m ~ N(0, Σm)`` for the next scenario step (held over its sub-steps)."""
        self.noise = self.rng_process.normal(0.0, 1.0, 3) * self._noise_std

    def step(self, dt_s: float, t_s: float) -> None:
        """Advance the truth by one physics step ending at ``t_s``."""
        self._t_s = t_s
        if self.crashed:
            return
        if self.mode == modes.OFFBOARD and not self.setpoints_streaming():
            self._failsafe()
        if self.landed == LandedState.ON_GROUND and self.mode == modes.MISSION and self.armed:
            item = self.flight.item()
            if item is not None and item.command == mavlink.MAV_CMD_NAV_TAKEOFF:
                self.landed = LandedState.TAKEOFF  # a mission that starts with its take-off
                self.took_off_at_s = self._t_s
                self.u_applied[0] = self._trim_speed()
        if self.landed == LandedState.ON_GROUND:
            self.u_applied = np.zeros(3)
            return
        a = self.airframe
        u = clip_input(self.command(), a) + self.noise
        self.u_applied = u
        s = uav_step(self.state, u, dt_s)
        s[3] = float(np.clip(s[3], -a.pitch_limit_rad, a.pitch_limit_rad))
        self.state = s
        self._check_contacts()
        if self.mode == modes.MISSION and not self.crashed:
            self._advance_mission(t_s)
        if self.fence.active and not self.crashed:
            self._check_fence()
        if self.mode == modes.TAKEOFF and s[2] >= self._takeoff_alt_m - 1.0:
            self.landed = LandedState.IN_AIR
            self._enter(modes.LOITER)
            self._say(INFO, "Takeoff complete, loitering")

    def _check_contacts(self) -> None:
        x, y, z = (float(c) for c in self.state[:3])
        for i, ob in enumerate(self.scenario.obstacles):
            if z < ob.height_m and math.hypot(x - ob.center_xy_m[0],
                                              y - ob.center_xy_m[1]) < ob.radius_m:
                self._crash(f"Crashed into obstacle {i + 1}")
                return
        if z <= 0.0:
            if self.mode == modes.LAND:
                self.state[2] = 0.0
                self.state[3] = 0.0
                self.landed = LandedState.ON_GROUND
                self.armed = False
                self.armed_at_s = None
                self.landed_at_s = self._t_s
                self.flights += 1
                self.u_applied = np.zeros(3)
                self._say(INFO, "Landing detected, disarmed")
            elif self.landed != LandedState.TAKEOFF:
                self._crash("Crashed into the ground")

    def step_navigation(self, dt_s: float) -> None:
        """Advance the navigation error (first-order Gauss–Markov, exact for any step)."""
        self.nav.step(dt_s)

    # ---------------------------------------------------------------- outputs
    def true_velocity_enu(self) -> FloatArray:
        v = float(self.u_applied[0])
        phi, beta = float(self.state[3]), float(self.state[4])
        return np.array([v * math.cos(phi) * math.cos(beta), v * math.cos(phi) * math.sin(beta),
                         v * math.sin(phi)])

    def estimate(self) -> Estimate:
        """Truth plus navigation error: what the vehicle reports."""
        e = self.nav.error
        s = self.state
        v = float(self.u_applied[0])
        yaw_rate = float(self.u_applied[2])
        roll = math.atan(v * -yaw_rate / GRAVITY_MPS2)
        return Estimate(
            position_m=s[:3] + e[:3],
            velocity_mps=self.true_velocity_enu(),
            pitch_rad=float(s[3] + e[3]),
            yaw_rad=float(wrap_angle(s[4] + e[4])),
            roll_rad=roll,
            yaw_rate_radps=yaw_rate,
            pitch_rate_radps=float(self.u_applied[1]),
            speed_mps=v,
        )
