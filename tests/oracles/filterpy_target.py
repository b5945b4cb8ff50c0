"""FilterPy's UKF set up for the paper's target model: the state ``[x, y, θ, V, ω]`` has an
angle at index 2, so its mean and residual wrap it (FilterPy's defaults would average
headings across ±π). Shared by the tests that use FilterPy as an oracle."""

from __future__ import annotations

import numpy as np

from planner.angles import wrap_angle


def target_mean(sigmas: np.ndarray, wm: np.ndarray) -> np.ndarray:
    """Weighted mean of target sigma points ``[2n+1, 5]``, the heading averaged on the circle."""
    mean: np.ndarray = wm @ sigmas
    mean[2] = wrap_angle(sigmas[0, 2] + wm @ wrap_angle(sigmas[:, 2] - sigmas[0, 2]))
    return mean


def target_residual(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a − b`` of two target states, the heading wrapped."""
    d: np.ndarray = a - b
    d[2] = wrap_angle(d[2])
    return d
