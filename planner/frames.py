"""The one conversion between the planner's ENU frame and MAVLink's NED frame.

ENU: x east, y north, z up, yaw counter-clockwise from east.
NED: x north, y east, z down, yaw clockwise from north.
Geodetic conversions go through pymap3d (WGS-84); :class:`GeodeticOrigin` is the same map
written for one point at a time (the emulators' GLOBAL_POSITION_INT, ten times per second per
vehicle), pymap3d its test oracle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pymap3d
from numpy.typing import ArrayLike

from planner.angles import FloatArray, wrap_angle

_SWAP = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def enu_to_ned(vec_enu: ArrayLike) -> FloatArray:
    """Position or velocity ``[..., 3]`` from ENU to NED: ``(e, n, u) -> (n, e, -u)``."""
    out: FloatArray = np.asarray(vec_enu, dtype=float) @ _SWAP.T
    return out


def ned_to_enu(vec_ned: ArrayLike) -> FloatArray:
    """Position or velocity ``[..., 3]`` from NED to ENU (the same swap is its own inverse)."""
    out: FloatArray = np.asarray(vec_ned, dtype=float) @ _SWAP.T
    return out


def yaw_enu_to_ned(yaw_enu_rad: ArrayLike) -> FloatArray:
    """ENU yaw (CCW from east) to NED yaw (CW from north): ``ψ = π/2 − β``, wrapped."""
    return wrap_angle(np.pi / 2.0 - np.asarray(yaw_enu_rad, dtype=float))


def yaw_ned_to_enu(yaw_ned_rad: ArrayLike) -> FloatArray:
    """NED yaw to ENU yaw; the map ``a -> π/2 − a`` is its own inverse."""
    return wrap_angle(np.pi / 2.0 - np.asarray(yaw_ned_rad, dtype=float))


def covariance_enu_to_ned(cov_enu: ArrayLike) -> FloatArray:
    """3×3 position covariance from ENU to NED: ``T P Tᵀ``."""
    p = np.asarray(cov_enu, dtype=float)
    out: FloatArray = _SWAP @ p @ _SWAP.T
    return out


covariance_ned_to_enu = covariance_enu_to_ned


def enu_to_geodetic(
    enu_m: ArrayLike, origin_lat_deg: float, origin_lon_deg: float, origin_alt_m: float
) -> tuple[float, float, float]:
    """Local ENU position ``[3]`` to ``(lat_deg, lon_deg, alt_m)`` about an origin (pymap3d)."""
    e, n, u = (float(v) for v in np.asarray(enu_m, dtype=float))
    lat, lon, alt = pymap3d.enu2geodetic(e, n, u, origin_lat_deg, origin_lon_deg, origin_alt_m)
    return float(lat), float(lon), float(alt)


_WGS84_A = 6378137.0
_WGS84_B = _WGS84_A * (1.0 - 1.0 / 298.257223563)
_WGS84_E = math.sqrt(_WGS84_A**2 - _WGS84_B**2)


@dataclass(frozen=True)
class GeodeticOrigin:
    """A local ENU frame's origin; :meth:`to_geodetic` is pymap3d's ``enu2geodetic`` (ENU →
    ECEF, then You (2000)'s closed form, J. Surv. Eng. 126(4)) on floats."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    _ecef: tuple[float, float, float] = field(init=False, repr=False)
    _trig: tuple[float, float, float, float] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        lat, lon = math.radians(self.lat_deg), math.radians(self.lon_deg)
        sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
        n = _WGS84_A**2 / math.hypot(_WGS84_A * cl, _WGS84_B * sl)
        ecef = ((n + self.alt_m) * cl * co, (n + self.alt_m) * cl * so,
                (n * (_WGS84_B / _WGS84_A) ** 2 + self.alt_m) * sl)
        object.__setattr__(self, "_ecef", ecef)
        object.__setattr__(self, "_trig", (sl, cl, so, co))

    def to_geodetic(self, enu_m: ArrayLike) -> tuple[float, float, float]:
        """ENU ``[3]`` (m) to ``(lat_deg, lon_deg, alt_m)``."""
        east, north, up = (float(v) for v in np.asarray(enu_m, dtype=float))
        sl, cl, so, co = self._trig
        t = cl * up - sl * north
        x = self._ecef[0] + co * t - so * east
        y = self._ecef[1] + so * t + co * east
        z = self._ecef[2] + sl * up + cl * north
        a, b, e = _WGS84_A, _WGS84_B, _WGS84_E
        r2 = x * x + y * y + z * z
        u = math.sqrt(0.5 * (r2 - e**2) + 0.5 * math.hypot(r2 - e**2, 2 * e * z))
        hxy = math.hypot(x, y)
        hue = math.hypot(u, e)
        if math.isclose(u, 0.0, abs_tol=1e-8) or math.isclose(hxy, 0.0, abs_tol=1e-8):
            # on the polar axis (pymap3d's branch)
            beta = 0.0 if math.isclose(z, 0.0, abs_tol=1e-8) else math.copysign(math.pi / 2, z)
        else:
            beta = math.atan(hue / u * z / hxy)
            beta += ((b * u - a * hue + e**2) * math.sin(beta)) / (
                a * hue / math.cos(beta) - e**2 * math.cos(beta))
        lat = math.atan(a / b * math.tan(beta))
        lim = math.pi / 2 - np.finfo(float).eps
        if abs(beta) >= lim:
            lat = math.copysign(math.pi / 2, beta)
        cos_beta = 0.0 if abs(beta) >= lim else math.cos(beta)
        alt = math.hypot(z - b * math.sin(beta), hxy - a * cos_beta)
        if x * x / a**2 + y * y / a**2 + z * z / b**2 < 1:
            alt = -alt
        return math.degrees(lat), math.degrees(math.atan2(y, x)), alt


def geodetic_to_enu(
    lat_deg: float, lon_deg: float, alt_m: float,
    origin_lat_deg: float, origin_lon_deg: float, origin_alt_m: float,
) -> FloatArray:
    """``(lat, lon, alt)`` to a local ENU position ``[3]`` about an origin (pymap3d)."""
    e, n, u = pymap3d.geodetic2enu(
        lat_deg, lon_deg, alt_m, origin_lat_deg, origin_lon_deg, origin_alt_m
    )
    return np.array([float(e), float(n), float(u)])
