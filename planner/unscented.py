"""The unscented transform (scaled sigma points of van der Merwe) and covariance repair.

Notation: ``n`` state dimension, ``S = 2n + 1`` sigma points.

.. math::
    λ = α²(n + κ) − n,\\quad χ_0 = μ,\\quad χ_{i} = μ + [\\sqrt{(n+λ)P}]_i,\\quad
    χ_{n+i} = μ − [\\sqrt{(n+λ)P}]_i

    W^m_0 = λ/(n+λ),\\quad W^c_0 = W^m_0 + 1 − α² + β,\\quad W^m_i = W^c_i = 1/(2(n+λ))

Angles among the components are averaged on offsets from the central sigma point and their
residuals wrapped, never averaged arithmetically (docs/design.md#frames, §3). A small α gives a very
negative ``W^c_0``; the transformed covariance may then be indefinite, so every covariance
leaving this module goes through :func:`repair_covariance`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from planner.angles import FloatArray, wrap_angle


@dataclass(frozen=True)
class SigmaWeights:
    """Weights of the scaled unscented transform for dimension ``n``: ``wm, wc: [2n+1]``."""

    n: int
    lam: float
    wm: FloatArray
    wc: FloatArray

    @classmethod
    def merwe(cls, n: int, alpha: float = 1.0, beta: float = 2.0,
              kappa: float = 0.0) -> SigmaWeights:
        lam = alpha**2 * (n + kappa) - n
        if n + lam <= 0:
            raise ValueError(f"sigma-point scaling n + λ = {n + lam} must be positive")
        wm = np.full(2 * n + 1, 0.5 / (n + lam))
        wc = wm.copy()
        wm[0] = lam / (n + lam)
        wc[0] = wm[0] + 1.0 - alpha**2 + beta
        return cls(n=n, lam=lam, wm=wm, wc=wc)


def repair_covariance(p: FloatArray, min_eig: float = 1e-12) -> FloatArray:
    """Symmetrise; if not positive definite, clip eigenvalues at ``min_eig`` (scaled).

    ``p: [n, n] -> [n, n]``. Cheap on the common path (one Cholesky attempt).
    """
    sym = 0.5 * (p + p.T)
    try:
        np.linalg.cholesky(sym)
        return sym
    except np.linalg.LinAlgError:
        pass
    vals, vecs = np.linalg.eigh(sym)
    floor = max(min_eig, 1e-12 * float(np.max(np.abs(vals), initial=1.0)))
    vals = np.maximum(vals, floor)
    out: FloatArray = (vecs * vals) @ vecs.T
    return 0.5 * (out + out.T)


def sigma_points(mean: FloatArray, cov: FloatArray, weights: SigmaWeights) -> FloatArray:
    """Sigma points ``[2n+1, n]`` of ``N(mean, cov)``; the square root is a Cholesky factor
    (of the repaired covariance when ``cov`` is not positive definite)."""
    n = weights.n
    try:
        root = np.linalg.cholesky(0.5 * (cov + cov.T))
    except np.linalg.LinAlgError:
        root = np.linalg.cholesky(repair_covariance(cov, 1e-9))
    cols = np.sqrt(n + weights.lam) * root.T  # row i is the i-th column of the lower factor
    return np.concatenate([mean[None, :], mean[None, :] + cols, mean[None, :] - cols], axis=0)


def weighted_mean(points: FloatArray, wm: FloatArray, angle_idx: Sequence[int] = ()) -> FloatArray:
    """Mean of ``points: [S, d]``; components in ``angle_idx`` are averaged on offsets from
    ``points[0]`` (the central sigma point) and wrapped."""
    mean: FloatArray = wm @ points
    if len(angle_idx):
        idx = np.asarray(angle_idx)
        ref = points[0, idx]
        mean[idx] = wrap_angle(ref + wm @ wrap_angle(points[:, idx] - ref))
    return mean


def residuals(points: FloatArray, mean: FloatArray, angle_idx: Sequence[int] = ()) -> FloatArray:
    """``points − mean`` with angle components wrapped to (−π, π]: ``[S, d]``."""
    d = points - mean
    if len(angle_idx):
        idx = np.asarray(angle_idx)
        d[..., idx] = wrap_angle(d[..., idx])
    return d


def unscented_transform(
    points: FloatArray, weights: SigmaWeights, noise_cov: FloatArray | None = None,
    angle_idx: Sequence[int] = (),
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Mean ``[d]``, covariance ``[d, d]`` and residuals ``[S, d]`` of transformed points.

    .. math:: μ = Σ W^m_i y_i,\\quad P = Σ W^c_i (y_i − μ)(y_i − μ)ᵀ + Q
    """
    mean = weighted_mean(points, weights.wm, angle_idx)
    dev = residuals(points, mean, angle_idx)
    cov = (dev * weights.wc[:, None]).T @ dev
    if noise_cov is not None:
        cov = cov + noise_cov
    return mean, repair_covariance(cov), dev
