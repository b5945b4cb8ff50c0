"""Kinematics of the UAV and the ground target, and the radar measurement model
(docs/design.md#models).

Shapes: functions broadcast over leading axes, so ``s: [..., 5]`` may be one state or a
stack of sigma points.

UAV (paper eq. 3–4), ``s = [x, y, z, φ, β]``, ``u = [V, φ̇, β̇]``:

.. math::
    s_{k+1} = s_k + g(s_k)\\,(u_k + m_k)\\,ΔT,\\quad
    g(s) = \\begin{bmatrix} \\cos φ\\cos β & 0 & 0\\\\ \\cos φ\\sin β & 0 & 0\\\\
           \\sin φ & 0 & 0\\\\ 0 & 1 & 0\\\\ 0 & 0 & 1 \\end{bmatrix}

Target truth (paper eq. 8–9), ``sᵗ = [x, y, θ]``, ``uᵗ = [V, θ̇]``; the tracker's model is the
same with ``V`` and ``ω = θ̇`` carried in the state as random walks (docs/design.md#models, reading
taken).

Radar: the line of sight ``d = pᵗ − pᵛ`` (target on the ground, ``zᵗ = 0``) rotated into the
UAV body frame (x forward, y left, z up): ``d_b = R_y(φ) R_z(−β) d``; then

.. math::
    ρ = \\lVert d_b \\rVert,\\quad a = \\operatorname{atan2}(d_{b,y}, d_{b,x}),\\quad
    e = \\operatorname{atan2}(d_{b,z}, \\sqrt{d_{b,x}^2 + d_{b,y}^2})

Azimuth is counter-clockwise from the nose; elevation is positive above the body's x-y plane
(so a ground target seen from above has negative elevation).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.angles import FloatArray, wrap_angle
from planner.config import AirframeConfig, NavigationConfig

UAV_STATE_DIM = 5
UAV_INPUT_DIM = 3
TARGET_STATE_DIM = 5
MEAS_DIM = 3


def uav_input_matrix(s: ArrayLike) -> FloatArray:
    """``g(s)``: ``[..., 5] -> [..., 5, 3]``."""
    s = np.asarray(s, dtype=float)
    phi, beta = s[..., 3], s[..., 4]
    g = np.zeros(s.shape[:-1] + (5, 3))
    g[..., 0, 0] = np.cos(phi) * np.cos(beta)
    g[..., 1, 0] = np.cos(phi) * np.sin(beta)
    g[..., 2, 0] = np.sin(phi)
    g[..., 3, 1] = 1.0
    g[..., 4, 2] = 1.0
    return g


def uav_step(s: ArrayLike, u: ArrayLike, dt_s: float) -> FloatArray:
    """One Euler step of the UAV model: ``s + g(s) u ΔT``; ``s: [..., 5]``, ``u: [..., 3]``."""
    s = np.asarray(s, dtype=float)
    u = np.asarray(u, dtype=float)
    phi, beta = s[..., 3], s[..., 4]
    v, phi_rate, beta_rate = u[..., 0], u[..., 1], u[..., 2]
    out = s.copy()
    out[..., 0] += v * np.cos(phi) * np.cos(beta) * dt_s
    out[..., 1] += v * np.cos(phi) * np.sin(beta) * dt_s
    out[..., 2] += v * np.sin(phi) * dt_s
    out[..., 3] += phi_rate * dt_s
    out[..., 4] = wrap_angle(beta + beta_rate * dt_s)
    return out


def arc_step(s: FloatArray, u: FloatArray, h_s: float, pitch_limit_rad: float) -> FloatArray:
    """The UAV model flown ``h_s`` exactly under a held command (a circular arc: the chord
    ``V h sinc(β̇h/2)`` along the mid-step heading), the pitch limited to ``±pitch_limit_rad``;
    ``s [..., 5]``, ``u [..., 3]``. :func:`uav_step` is Euler's step of the same
    model: at 45 m/s and 0.4 rad/s, 0.25 s steps of it fly 6 m off the arc in 3 s, the truth's
    finer steps do not."""
    s = np.asarray(s, dtype=float)
    u = np.asarray(u, dtype=float)
    v, rate_phi, rate_beta = u[..., 0], u[..., 1], u[..., 2]
    phi = np.clip(s[..., 3] + rate_phi * h_s, -pitch_limit_rad, pitch_limit_rad)
    phi_mid = 0.5 * (s[..., 3] + phi)
    half = 0.5 * rate_beta * h_s
    chord = v * h_s * np.sinc(half / np.pi) * np.cos(phi_mid)
    mid = s[..., 4] + half
    out = s.copy()
    out[..., 0] += chord * np.cos(mid)
    out[..., 1] += chord * np.sin(mid)
    out[..., 2] += v * h_s * np.sin(phi_mid)
    out[..., 3] = phi
    out[..., 4] = s[..., 4] + 2.0 * half
    return out


def target_truth_step(st: ArrayLike, ut: ArrayLike, dt_s: float) -> FloatArray:
    """Paper's target model: ``sᵗ + f(sᵗ) uᵗ ΔT``; ``sᵗ: [..., 3]``, ``uᵗ: [..., 2]``."""
    st = np.asarray(st, dtype=float)
    ut = np.asarray(ut, dtype=float)
    out = st.copy()
    out[..., 0] += ut[..., 0] * np.cos(st[..., 2]) * dt_s
    out[..., 1] += ut[..., 0] * np.sin(st[..., 2]) * dt_s
    out[..., 2] = wrap_angle(st[..., 2] + ut[..., 1] * dt_s)
    return out


def target_step(x: ArrayLike, dt_s: float) -> FloatArray:
    """Tracker's target model, ``x = [x, y, θ, V, ω]``: ``[..., 5] -> [..., 5]``.

    .. math:: x_{k+1} = x_k + [V\\cos θ, V\\sin θ, ω, 0, 0]ᵀ ΔT
    """
    x = np.asarray(x, dtype=float)
    out = x.copy()
    out[..., 0] += x[..., 3] * np.cos(x[..., 2]) * dt_s
    out[..., 1] += x[..., 3] * np.sin(x[..., 2]) * dt_s
    out[..., 2] = wrap_angle(x[..., 2] + x[..., 4] * dt_s)
    return out


def target_process_noise(x: ArrayLike, dt_s: float, accel_std_mps2: float,
                         turn_accel_std_radps2: float) -> FloatArray:
    """Process noise ``Q = Γ diag(σ_a², σ_α²) Γᵀ ΔT`` of the random-walk ``V`` and ``ω``.

    ``Γ = [[½ΔT cos θ, 0], [½ΔT sin θ, 0], [0, ½ΔT], [1, 0], [0, 1]]``; ``x: [5] -> [5, 5]``.
    """
    theta = float(np.asarray(x, dtype=float)[2])
    gamma = np.array([
        [0.5 * dt_s * np.cos(theta), 0.0],
        [0.5 * dt_s * np.sin(theta), 0.0],
        [0.0, 0.5 * dt_s],
        [1.0, 0.0],
        [0.0, 1.0],
    ])
    q = np.diag([accel_std_mps2**2, turn_accel_std_radps2**2]) * dt_s
    out: FloatArray = gamma @ q @ gamma.T
    return out


def body_from_world(yaw_rad: ArrayLike, pitch_rad: ArrayLike) -> FloatArray:
    """Rotation ``R_bw = R_y(φ) R_z(−β)`` taking ENU vectors to the body frame: ``[..., 3, 3]``.

    The body x axis is the velocity direction of :func:`uav_step`,
    ``[cos φ cos β, cos φ sin β, sin φ]``.
    """
    b = np.asarray(yaw_rad, dtype=float)
    p = np.asarray(pitch_rad, dtype=float)
    cb, sb, cp, sp = np.cos(b), np.sin(b), np.cos(p), np.sin(p)
    r = np.zeros(np.broadcast(b, p).shape + (3, 3))
    # rows are the body axes expressed in ENU
    r[..., 0, 0], r[..., 0, 1], r[..., 0, 2] = cp * cb, cp * sb, sp
    r[..., 1, 0], r[..., 1, 1], r[..., 1, 2] = -sb, cb, 0.0
    r[..., 2, 0], r[..., 2, 1], r[..., 2, 2] = -sp * cb, -sp * sb, cp
    return r


def line_of_sight_body(uav: ArrayLike, target_xy: ArrayLike) -> FloatArray:
    """Line of sight from the UAV to the ground target in the body frame: ``[..., 3]``.

    ``uav: [..., 5]`` (x, y, z, φ, β), ``target_xy: [..., 2]``; broadcast against each other.
    """
    uav = np.asarray(uav, dtype=float)
    txy = np.asarray(target_xy, dtype=float)
    d = np.stack(
        np.broadcast_arrays(txy[..., 0] - uav[..., 0], txy[..., 1] - uav[..., 1], -uav[..., 2]),
        axis=-1,
    )
    r = body_from_world(uav[..., 4], uav[..., 3])
    out: FloatArray = np.einsum("...ij,...j->...i", r, d)
    return out


def radar_measurement(uav: ArrayLike, target_xy: ArrayLike) -> FloatArray:
    """Noise-free radar measurement ``h(sᵛ, sᵗ) = [ρ, a, e]`` in the body frame: ``[..., 3]``."""
    d = line_of_sight_body(uav, target_xy)
    horiz = np.hypot(d[..., 0], d[..., 1])
    rng = np.sqrt(horiz**2 + d[..., 2] ** 2)
    az = np.arctan2(d[..., 1], d[..., 0])
    el = np.arctan2(d[..., 2], horiz)
    return np.stack([rng, az, el], axis=-1)


def in_field_of_view(measurement: ArrayLike, mount_yaw_rad: float, hfov_rad: float,
                     max_range_m: float) -> NDArray[np.bool_]:
    """Whether ``[ρ, a, e]`` lies in the radar's horizontal field of view and range: ``[...]``.

    The radar boresight is ``mount_yaw_rad`` counter-clockwise from the nose (π/2: looking
    left, the project's reading of the paper's geometry, docs/design.md#formation-geometry).
    """
    z = np.asarray(measurement, dtype=float)
    off = np.abs(wrap_angle(z[..., 1] - mount_yaw_rad))
    out: NDArray[np.bool_] = (off <= 0.5 * hfov_rad) & (z[..., 0] <= max_range_m)
    return out


def world_from_measurement(uav: ArrayLike, measurement: ArrayLike) -> FloatArray:
    """Invert the radar model: the target position ``[..., 3]`` in ENU from a body-frame
    ``[ρ, a, e]``, ``uav: [..., 5]``, ``measurement: [..., 3]`` (broadcast against each other).

    Used to initialise a track and to gate fixes.
    """
    uav = np.asarray(uav, dtype=float)
    z = np.asarray(measurement, dtype=float)
    rng, az, el = z[..., 0], z[..., 1], z[..., 2]
    d_body = rng[..., None] * np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az),
                                        np.sin(el)], axis=-1)
    r = body_from_world(uav[..., 4], uav[..., 3])  # body ← world; its transpose maps back
    out: FloatArray = uav[..., :3] + np.einsum("...ji,...j->...i", r, d_body)
    return out


def navigation_sigma(cfg: NavigationConfig) -> FloatArray:
    """Per-component standard deviation of the navigation error ``[5]``."""
    h, v = cfg.sigma_horizontal_m, cfg.sigma_vertical_m
    return np.array([h, h, v, cfg.sigma_pitch_rad, cfg.sigma_yaw_rad])


def navigation_covariance(cfg: NavigationConfig) -> FloatArray:
    """The navigation unit's reported covariance ``diag(σ²)`` ``[5, 5]``."""
    return np.diag(navigation_sigma(cfg) ** 2)


def clip_input(u: FloatArray, a: AirframeConfig) -> FloatArray:
    """Clip ``[V, φ̇, β̇]`` to the airframe's envelope; non-finite entries become safe values."""
    u = np.nan_to_num(np.asarray(u, dtype=float), nan=0.0, posinf=0.0, neginf=0.0)
    lo = np.array([a.speed_min_mps, -a.pitch_rate_limit_radps, -a.yaw_rate_limit_radps])
    hi = np.array([a.speed_max_mps, a.pitch_rate_limit_radps, a.yaw_rate_limit_radps])
    clipped: FloatArray = np.clip(u, lo, hi)
    return clipped
