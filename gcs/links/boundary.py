"""The link boundary: MAVLink NED messages ⇄ the planner's ENU quantities.

Everything inside :mod:`gcs.links` stays in NED; this module is the only place the GCS turns
ODOMETRY / LOCAL_POSITION_NED / ATTITUDE into ENU position, velocity, yaw, pitch and covariance,
and ENU velocity / yaw-rate commands into NED setpoints. The frame swap itself is
:mod:`planner.frames` (``ned_to_enu``, ``yaw_ned_to_enu``, ...); this module only applies it.

Conventions (docs/design.md#frames): ENU yaw β is counter-clockwise from east, NED yaw ψ clockwise
from
north, ``β = π/2 − ψ``; hence yaw *rates* and yaw covariance terms change sign
(``dβ/dψ = −1``). Pitch φ is nose-up positive in both the planner (``ż = V sin φ``) and MAVLink
(FRD body in NED), so it passes unchanged.

Covariance: the planner's UAV state is ``s = [x, y, z, φ, β]`` (ENU). From ODOMETRY's 6×6 pose
covariance over NED ``(x, y, z, roll, pitch, yaw)`` the ``[x, y, z, pitch, yaw]`` block ``C`` is
taken and mapped as ``J C Jᵀ`` with ``J = diag(J_pos, 1, −1)``, ``J_pos`` the Jacobian of
``planner.frames.ned_to_enu``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from gcs.links.errors import BoundaryError
from gcs.links.vehicle import VehicleLink
from planner.angles import FloatArray
from planner.frames import enu_to_ned, ned_to_enu, yaw_ned_to_enu
from planner.models import uav_input_matrix

MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_FRD = 12

# Jacobians of the planner.frames maps (they are linear, so the Jacobian is the map of I).
_J_POS_NED_TO_ENU: FloatArray = ned_to_enu(np.eye(3)).T
_DYAW_ENU_DYAW_NED = -1.0  # d/dψ of yaw_ned_to_enu(ψ) = π/2 − ψ
_STATE_JACOBIAN = np.zeros((5, 5))
_STATE_JACOBIAN[:3, :3] = _J_POS_NED_TO_ENU
_STATE_JACOBIAN[3, 3] = 1.0
_STATE_JACOBIAN[4, 4] = _DYAW_ENU_DYAW_NED
_POSE_TO_STATE = [0, 1, 2, 4, 5]  # (x, y, z, roll, pitch, yaw) -> (x, y, z, pitch, yaw)
# where each entry of the [5, 5] block sits among the 21 upper-triangular entries (row-major)
_UPPER_INDEX = np.zeros((6, 6), int)
_UPPER_INDEX[np.triu_indices(6)] = np.arange(21)
_UPPER_INDEX = np.maximum(_UPPER_INDEX, _UPPER_INDEX.T)
_BLOCK_GATHER = _UPPER_INDEX[np.ix_(_POSE_TO_STATE, _POSE_TO_STATE)]
# pymavlink's QuaternionBase accepts quaternions this close to unit norm
_UNIT_NORM_TOL = 1e-5 + 1e-8


@dataclass(frozen=True)
class UavPoseEnu:
    """A vehicle's navigation solution in the planner's ENU frame.

    ``position_m``: [3] ENU; ``velocity_mps``: [3] ENU or None; ``yaw_rad`` CCW from east;
    ``pitch_rad`` nose-up; ``yaw_rate_rad_s`` (ENU sense) or None; ``covariance``: [5, 5] over
    ``[x, y, z, φ, β]`` or None when the message says it is unknown; ``time_s``: the vehicle's
    own timestamp of the message.
    """

    time_s: float
    position_m: FloatArray
    velocity_mps: FloatArray | None
    yaw_rad: float
    pitch_rad: float
    yaw_rate_rad_s: float | None
    covariance: FloatArray | None

    @property
    def state(self) -> FloatArray:
        """The planner's UAV state ``s = [x, y, z, φ, β]`` ([5])."""
        return np.array([*self.position_m, self.pitch_rad, self.yaw_rad])


@dataclass(frozen=True)
class NedVelocitySetpoint:
    """What SET_POSITION_TARGET_LOCAL_NED carries for a velocity + yaw-rate command."""

    vn_mps: float
    ve_mps: float
    vd_mps: float
    yaw_rate_rad_s: float


def _euler_yaw_rate(roll: float, pitch: float, q_rad_s: float, r_rad_s: float) -> float:
    """NED Euler yaw rate from body rates: ``ψ̇ = (q sin φ + r cos φ) / cos θ``."""
    return (q_rad_s * math.sin(roll) + r_rad_s * math.cos(roll)) / math.cos(pitch)


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def pose_covariance_to_enu(pose_covariance: ArrayLike) -> FloatArray | None:
    """ODOMETRY ``pose_covariance`` (21 upper-triangular entries, NED ``x y z roll pitch yaw``)
    to the [5, 5] covariance of the ENU state ``[x, y, z, φ, β]``; None if marked unknown."""
    upper = np.asarray(pose_covariance, dtype=float)
    if upper.shape != (21,):
        raise BoundaryError(f"pose_covariance needs 21 entries, got shape {upper.shape}")
    if not np.isfinite(upper[0]):
        return None
    out: FloatArray = _STATE_JACOBIAN @ upper[_BLOCK_GATHER] @ _STATE_JACOBIAN.T
    return out


def quaternion_to_euler_dcm(q: Any) -> tuple[float, float, float, FloatArray]:
    """A unit quaternion ``[w, x, y, z]`` (body FRD to NED) to Tait–Bryan ZY'X'' ``(roll,
    pitch, yaw)`` (rad) and its rotation matrix ``[3, 3]``: pymavlink's ``QuaternionBase``
    formulas, gimbal-lock branches included, without its per-call array machinery."""
    a, b, c, d = (float(v) for v in q)
    norm = math.sqrt(a * a + b * b + c * c + d * d)
    if not abs(norm - 1.0) <= _UNIT_NORM_TOL:
        raise BoundaryError(f"quaternion {[a, b, c, d]} is not of unit norm ({norm})")
    a2, b2, c2, d2 = a * a, b * b, c * c, d * d
    dcm = np.array([[a2 + b2 - c2 - d2, 2 * (b * c - a * d), 2 * (a * c + b * d)],
                    [2 * (b * c + a * d), a2 - b2 + c2 - d2, 2 * (c * d - a * b)],
                    [2 * (b * d - a * c), 2 * (a * b + c * d), a2 - b2 - c2 + d2]])
    theta = math.asin(min(1.0, max(-1.0, -float(dcm[2, 0]))))
    if abs(theta - math.pi / 2) < 1.0e-3 or abs(theta + math.pi / 2) < 1.0e-3:
        phi = 0.0
        psi = math.atan2(float(dcm[1, 2] - dcm[0, 1]), float(dcm[0, 2] + dcm[1, 1]))
    else:
        phi = math.atan2(float(dcm[2, 1]), float(dcm[2, 2]))
        psi = math.atan2(float(dcm[1, 0]), float(dcm[0, 0]))
    return phi, theta, psi, dcm


def odometry_to_enu(msg: Any) -> UavPoseEnu:
    """ODOMETRY (pose in MAV_FRAME_LOCAL_NED; velocity in LOCAL_NED or BODY_FRD) to ENU."""
    if int(msg.frame_id) != MAV_FRAME_LOCAL_NED:
        raise BoundaryError(f"ODOMETRY frame_id {msg.frame_id} is not MAV_FRAME_LOCAL_NED")
    roll, pitch, yaw_ned, dcm = quaternion_to_euler_dcm(msg.q)
    v = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
    child = int(msg.child_frame_id)
    if child == MAV_FRAME_BODY_FRD:
        v_ned = dcm @ v
    elif child == MAV_FRAME_LOCAL_NED:
        v_ned = v
    else:
        raise BoundaryError(f"ODOMETRY child_frame_id {child} is neither BODY_FRD nor LOCAL_NED")
    yaw_rate = None
    if _finite(float(msg.pitchspeed), float(msg.yawspeed)):
        yaw_rate = _DYAW_ENU_DYAW_NED * _euler_yaw_rate(roll, pitch, float(msg.pitchspeed),
                                                        float(msg.yawspeed))
    return UavPoseEnu(
        time_s=float(msg.time_usec) * 1e-6,
        position_m=ned_to_enu([msg.x, msg.y, msg.z]),
        velocity_mps=ned_to_enu(v_ned) if np.all(np.isfinite(v_ned)) else None,
        yaw_rad=float(yaw_ned_to_enu(yaw_ned)),
        pitch_rad=pitch,
        yaw_rate_rad_s=yaw_rate,
        covariance=pose_covariance_to_enu(msg.pose_covariance),
    )


def local_position_ned_to_enu(msg: Any) -> tuple[float, FloatArray, FloatArray]:
    """LOCAL_POSITION_NED to ``(time_s, position_m [3] ENU, velocity_mps [3] ENU)``."""
    return (float(msg.time_boot_ms) * 1e-3, ned_to_enu([msg.x, msg.y, msg.z]),
            ned_to_enu([msg.vx, msg.vy, msg.vz]))


def attitude_to_enu(msg: Any) -> tuple[float, float, float, float]:
    """ATTITUDE to ``(time_s, yaw_rad ENU, pitch_rad, yaw_rate_rad_s ENU)``."""
    roll, pitch = float(msg.roll), float(msg.pitch)
    yaw_rate_ned = _euler_yaw_rate(roll, pitch, float(msg.pitchspeed), float(msg.yawspeed))
    return (float(msg.time_boot_ms) * 1e-3, float(yaw_ned_to_enu(float(msg.yaw))), pitch,
            _DYAW_ENU_DYAW_NED * yaw_rate_ned)


def velocity_command_to_ned(velocity_enu_mps: ArrayLike,
                            yaw_rate_enu_rad_s: float) -> NedVelocitySetpoint:
    """ENU velocity [3] and ENU yaw rate to the NED setpoint the vehicle takes."""
    vn, ve, vd = (float(c) for c in enu_to_ned(velocity_enu_mps))
    return NedVelocitySetpoint(vn, ve, vd, _DYAW_ENU_DYAW_NED * float(yaw_rate_enu_rad_s))


def uav_input_to_ned(state_enu: ArrayLike, u: ArrayLike) -> NedVelocitySetpoint:
    """The planner's input ``u = [V, φ̇, β̇]`` at state ``s`` ([5], ENU) as a NED setpoint.

    The velocity is ``V`` along the heading/pitch of ``s`` (first column of the model's
    ``g(s)``, :func:`planner.models.uav_input_matrix`); the pitch rate acts through the pitch of
    the next state the loop passes in, since a velocity setpoint has no pitch-rate field.
    """
    s = np.asarray(state_enu, dtype=float)
    uu = np.asarray(u, dtype=float)
    velocity_enu = uav_input_matrix(s)[:3, 0] * uu[0]
    return velocity_command_to_ned(velocity_enu, float(uu[2]))


async def send_velocity_enu(vehicle: VehicleLink, velocity_enu_mps: ArrayLike,
                            yaw_rate_enu_rad_s: float) -> NedVelocitySetpoint:
    """Convert an ENU command and send it as SET_POSITION_TARGET_LOCAL_NED; returns the NED."""
    sp = velocity_command_to_ned(velocity_enu_mps, yaw_rate_enu_rad_s)
    await vehicle.send_velocity_ned(sp.vn_mps, sp.ve_mps, sp.vd_mps, sp.yaw_rate_rad_s)
    return sp
