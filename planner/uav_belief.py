"""A UAV's own belief ``N(s̄, P)`` and its belief vector (paper eq. 5–6, 26).

The belief vector packs the mean and the distinct covariance entries (upper triangle, row by
row): ``b = [x, y, z, φ, β, P_00, P_01, …, P_04, P_11, …, P_44]``, shape ``[20]``.

Prediction pushes sigma points through the UAV model; the input noise ``m ∼ N(0, Σ_m)`` adds
``ΔT² g(s̄) Σ_m g(s̄)ᵀ``. The navigation unit measures the whole state with covariance ``R``:

.. math:: P^+ = P^- − P^- (P^- + R)^{-1} P^-,\\qquad s̄^+ = s̄^- + P^-(P^- + R)^{-1}(y − s̄^-)

The *expected* update used for planning has ``y = s̄⁻`` (zero expected innovation).
"""

from __future__ import annotations

import numpy as np

from planner.angles import FloatArray, wrap_angle
from planner.models import uav_input_matrix, uav_step
from planner.unscented import SigmaWeights, repair_covariance, sigma_points, unscented_transform

UAV_ANGLE_IDX = (3, 4)
TRIU = np.triu_indices(5)
BELIEF_DIM = 5 + len(TRIU[0])


def pack_belief(mean: FloatArray, cov: FloatArray) -> FloatArray:
    """``(mean [5], cov [5, 5]) -> b [20]``."""
    return np.concatenate([np.asarray(mean, float), np.asarray(cov, float)[TRIU]])


def unpack_belief(b: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``b [20] -> (mean [5], cov [5, 5])``."""
    b = np.asarray(b, float)
    cov = np.zeros((5, 5))
    cov[TRIU] = b[5:]
    cov = cov + cov.T - np.diag(np.diag(cov))
    return b[:5].copy(), cov


def predict_belief(mean: FloatArray, cov: FloatArray, u: FloatArray, dt_s: float,
                   input_cov: FloatArray, weights: SigmaWeights) -> tuple[FloatArray, FloatArray]:
    """Unscented prediction of the UAV belief by one step under input ``u [3]``."""
    chi = sigma_points(np.asarray(mean, float), np.asarray(cov, float), weights)
    g = uav_input_matrix(mean)
    q = dt_s**2 * g @ input_cov @ g.T
    m, p, _ = unscented_transform(uav_step(chi, np.broadcast_to(u, (chi.shape[0], 3)), dt_s),
                                  weights, q, UAV_ANGLE_IDX)
    return m, p


def navigation_update(mean: FloatArray, cov: FloatArray, nav_cov: FloatArray,
                      fix: FloatArray | None = None) -> tuple[FloatArray, FloatArray]:
    """Kalman update with a full-state navigation fix ``y [5]`` of covariance ``nav_cov``.

    With ``fix=None`` this is the expected update: the mean is unchanged.
    """
    s = cov + nav_cov
    gain = np.linalg.solve(s.T, cov.T).T
    new_cov = repair_covariance(cov - gain @ cov)
    if fix is None:
        return np.asarray(mean, float).copy(), new_cov
    innov = np.asarray(fix, float) - mean
    innov[3:] = wrap_angle(innov[3:])
    new_mean = mean + gain @ innov
    new_mean[3:] = wrap_angle(new_mean[3:])
    return new_mean, new_cov


def belief_step(b: FloatArray, u: FloatArray, dt_s: float, input_cov: FloatArray,
                nav_cov: FloatArray, weights: SigmaWeights) -> FloatArray:
    """The planning model ``b_{k+1} = F(b_k, u_k)``: prediction, then the expected update."""
    mean, cov = unpack_belief(b)
    mean, cov = predict_belief(mean, cov, u, dt_s, input_cov, weights)
    mean, cov = navigation_update(mean, cov, nav_cov)
    return pack_belief(mean, cov)


def steady_state_covariance(u: FloatArray, dt_s: float, input_cov: FloatArray,
                            nav_cov: FloatArray, weights: SigmaWeights,
                            iterations: int = 200) -> FloatArray:
    """The covariance the belief settles to under constant input (the reference covariance)."""
    mean = np.zeros(5)
    cov = nav_cov.copy()
    for _ in range(iterations):
        mean_next, cov = predict_belief(mean, cov, u, dt_s, input_cov, weights)
        _, cov = navigation_update(mean_next, cov, nav_cov)
    return cov
