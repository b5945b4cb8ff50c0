"""The one conversion between the planner's ENU frame and MAVLink's NED frame.

ENU: x east, y north, z up, yaw counter-clockwise from east.
NED: x north, y east, z down, yaw clockwise from north.
Geodetic conversions go through pymap3d (WGS-84).
"""

from __future__ import annotations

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


def geodetic_to_enu(
    lat_deg: float, lon_deg: float, alt_m: float,
    origin_lat_deg: float, origin_lon_deg: float, origin_alt_m: float,
) -> FloatArray:
    """``(lat, lon, alt)`` to a local ENU position ``[3]`` about an origin (pymap3d)."""
    e, n, u = pymap3d.geodetic2enu(
        lat_deg, lon_deg, alt_m, origin_lat_deg, origin_lon_deg, origin_alt_m
    )
    return np.array([float(e), float(n), float(u)])
