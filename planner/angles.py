"""Angle wrapping and circular means.

Every angle difference in the project goes through :func:`wrap_angle`, which maps to
the half-open interval (-π, π].
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def wrap_angle(angle_rad: ArrayLike) -> FloatArray:
    """Wrap angles to (-π, π].

    .. math:: \\operatorname{wrap}(a) = a - 2π \\lceil (a - π) / 2π \\rceil
    """
    a = np.asarray(angle_rad, dtype=float)
    out: FloatArray = a - 2.0 * np.pi * np.ceil((a - np.pi) / (2.0 * np.pi))
    return out


def circular_weighted_mean(angles_rad: ArrayLike, weights: ArrayLike,
                           reference_rad: float) -> float:
    """Weighted mean of angles taken on offsets from ``reference_rad``.

    .. math:: \\bar a = r + \\sum_i w_i \\operatorname{wrap}(a_i - r)

    Plain arithmetic means of angles break across ±π; offsets from a reference point
    (normally the central sigma point) do not, as long as the spread is below π.
    ``angles_rad``: [n]; ``weights``: [n] (they may be negative, as unscented weights can).
    """
    offsets = wrap_angle(np.asarray(angles_rad, dtype=float) - reference_rad)
    return float(wrap_angle(reference_rad + float(np.dot(np.asarray(weights, float), offsets))))
