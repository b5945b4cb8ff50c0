"""The NED ⇄ ENU boundary, both ways, against planner.frames and pymavlink's quaternion."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as dialect
from pymavlink.quaternion import QuaternionBase

from gcs.links import BoundaryError, MavCodec
from gcs.links.boundary import (
    attitude_to_enu,
    local_position_ned_to_enu,
    odometry_to_enu,
    pose_covariance_to_enu,
    quaternion_to_euler_dcm,
    uav_input_to_ned,
    velocity_command_to_ned,
)
from planner.frames import covariance_ned_to_enu, yaw_enu_to_ned, yaw_ned_to_enu

pytestmark = pytest.mark.unit

F = MavCodec(dialect).factory
NAN21 = [float("nan")] * 21


def _odometry(pos_ned, yaw_ned, pitch, v, child=12, cov=NAN21, rates=(0.0, 0.0, 0.0)):  # type: ignore[no-untyped-def]
    q = QuaternionBase([0.0, pitch, yaw_ned]).q
    return F.odometry_encode(2_000_000, 1, child, *pos_ned, list(q), *v, *rates, cov, NAN21)


def test_odometry_position_yaw_pitch_and_body_velocity() -> None:
    msg = _odometry((100.0, -50.0, -300.0), math.radians(30), math.radians(5), (20.0, 0.0, 0.0))
    pose = odometry_to_enu(msg)
    assert pose.time_s == pytest.approx(2.0)
    assert pose.position_m == pytest.approx([-50.0, 100.0, 300.0], abs=1e-4)
    assert pose.yaw_rad == pytest.approx(math.radians(60), abs=1e-6)
    assert pose.pitch_rad == pytest.approx(math.radians(5), abs=1e-6)
    # 20 m/s along the nose: ENU heading 60° CCW from east, 5° up
    expected = 20 * np.array([math.cos(math.radians(5)) * math.cos(math.radians(60)),
                              math.cos(math.radians(5)) * math.sin(math.radians(60)),
                              math.sin(math.radians(5))])
    assert pose.velocity_mps == pytest.approx(expected, abs=1e-4)
    assert pose.covariance is None
    assert pose.state == pytest.approx([*pose.position_m, pose.pitch_rad, pose.yaw_rad])


def test_odometry_yaw_rate_sign_and_local_velocity() -> None:
    msg = _odometry((0, 0, -10), 0.0, 0.0, (1.0, 2.0, -3.0), child=1, rates=(0.0, 0.0, 0.2))
    pose = odometry_to_enu(msg)
    assert pose.velocity_mps == pytest.approx([2.0, 1.0, 3.0])
    assert pose.yaw_rate_rad_s == pytest.approx(-0.2)  # clockwise in NED is clockwise in ENU


def test_yaw_rate_sign_matches_planner_frames_derivative() -> None:
    h = 1e-6
    for psi in (-2.0, 0.3, 1.2):
        d = float(yaw_ned_to_enu(psi + h) - yaw_ned_to_enu(psi - h)) / (2 * h)
        assert d == pytest.approx(-1.0)
    sp = velocity_command_to_ned([0, 0, 0], 0.3)
    assert sp.yaw_rate_rad_s == pytest.approx(-0.3)


def test_covariance_maps_with_the_frame_jacobian() -> None:
    rng = np.random.default_rng(1)
    a = rng.normal(size=(6, 6))
    full = a @ a.T + 6 * np.eye(6)
    upper = full[np.triu_indices(6)]
    cov = pose_covariance_to_enu(upper)
    assert cov is not None and cov.shape == (5, 5)
    np.testing.assert_allclose(cov[:3, :3], covariance_ned_to_enu(full[:3, :3]))
    assert cov[3, 3] == pytest.approx(full[4, 4]) and cov[4, 4] == pytest.approx(full[5, 5])
    assert cov[3, 4] == pytest.approx(-full[4, 5])  # yaw flips sign, pitch does not
    assert cov[0, 4] == pytest.approx(-full[1, 5])  # ENU x = NED y
    assert cov[2, 3] == pytest.approx(-full[2, 4])  # ENU z = −NED z
    np.testing.assert_allclose(cov, cov.T)
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    with pytest.raises(BoundaryError):
        pose_covariance_to_enu(upper[:20])


def test_quaternion_conversion_equals_pymavlink() -> None:
    """Oracle: pymavlink's QuaternionBase (Euler angles and rotation matrix), gimbal lock
    included; a quaternion off unit norm is a BoundaryError (pymavlink asserts)."""
    rng = np.random.default_rng(5)
    quats = [q / np.linalg.norm(q) for q in rng.normal(size=(200, 4))]
    quats += [np.array(QuaternionBase([0.2, s * (math.pi / 2 - 1e-4), -0.7]).q) for s in (1, -1)]
    for q in quats:
        ref = QuaternionBase(list(q))
        roll, pitch, yaw, dcm = quaternion_to_euler_dcm(q)
        np.testing.assert_allclose([roll, pitch, yaw], ref.euler, rtol=0, atol=1e-12)
        np.testing.assert_allclose(dcm, ref.dcm, rtol=0, atol=1e-15)
    for bad in ([1.0, 0.1, 0.0, 0.0], [math.nan, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]):
        with pytest.raises(BoundaryError):
            quaternion_to_euler_dcm(bad)


def test_odometry_unsupported_frame_raises() -> None:
    msg = F.odometry_encode(0, 8, 12, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, NAN21, NAN21)
    with pytest.raises(BoundaryError):
        odometry_to_enu(msg)


def test_local_position_and_attitude() -> None:
    t, p, v = local_position_ned_to_enu(F.local_position_ned_encode(1500, 1, 2, -3, 4, 5, 6))
    assert t == pytest.approx(1.5)
    assert p == pytest.approx([2, 1, 3]) and v == pytest.approx([5, 4, -6])
    t, yaw, pitch, rate = attitude_to_enu(F.attitude_encode(250, 0.0, 0.1, math.pi, 0, 0, 0.5))
    assert yaw == pytest.approx(-math.pi / 2) and pitch == pytest.approx(0.1)
    assert rate == pytest.approx(-0.5 / math.cos(0.1))


def test_commands_enu_to_ned_and_back() -> None:
    sp = velocity_command_to_ned([3.0, 4.0, 1.0], 0.25)
    assert (sp.vn_mps, sp.ve_mps, sp.vd_mps) == pytest.approx((4.0, 3.0, -1.0))
    # the planner input [V, φ̇, β̇] at heading β, pitch φ
    beta, phi = 0.7, 0.05
    sp = uav_input_to_ned([0, 0, 300, phi, beta], [20.0, 0.0, 0.1])
    speed = math.hypot(sp.vn_mps, sp.ve_mps)
    heading_ned = math.atan2(sp.ve_mps, sp.vn_mps)
    assert speed == pytest.approx(20 * math.cos(phi))
    assert heading_ned == pytest.approx(float(yaw_enu_to_ned(beta)))
    assert sp.vd_mps == pytest.approx(-20 * math.sin(phi))
    assert sp.yaw_rate_rad_s == pytest.approx(-0.1)
    # round trip: the NED setpoint read back through the ENU boundary
    odo = _odometry((0, 0, 0), 0.0, 0.0, (sp.vn_mps, sp.ve_mps, sp.vd_mps), child=1)
    assert odometry_to_enu(odo).velocity_mps == pytest.approx(
        20 * np.array([math.cos(phi) * math.cos(beta), math.cos(phi) * math.sin(beta),
                       math.sin(phi)]), abs=1e-4)
