"""The separation guard: a last check on the commanded inputs against the other UAVs.

Each UAV's belief mean ``s_i = [x, y, z, φ, β]`` and command ``u_i = [V, φ̇, β̇]`` predict

    s_i(t_k) = uav_step^k(s_i, u_i),   t_k = k Δ,  k = 0 … K,  K Δ = ``horizon_s``

(pitch held within ``±φ_max``). Pair ``(i, j)`` conflicts when its predicted distance
``d_ij(t_k)`` falls below

    d_min + c σ_ij,   σ_ij² = eᵀ (P_i + P_j) e   (``c`` = ``confidence``, 3)

at some ``k ≥ 1`` and that minimum is closer than now (the pair is closing), ``e`` the unit
vector between the two at the predicted closest approach and ``P [3 × 3]`` the beliefs'
position covariances: the means are navigation estimates, and a pair predicted to pass at
exactly ``d_min`` passes closer half of the time (stress stop-and-go, seed 1: 16.0 m apart by
their beliefs, 12.5 m in truth). A pair already inside and separating is left alone. A
choice's clearance is the smallest ``d_ij(t_k) − d_min − c σ_ij(t_k)`` over ``k ≥ 1`` between
the pair and from either to every other UAV. The worst conflicting pair gets, jointly, the
two commands — each of the yaw rates ``{β̇_i, 0, ±β̇_max/4, ±β̇_max/2, ±3β̇_max/4, ±β̇_max}``
times the speeds ``{V_i, V_min, V_max}`` — nearest the commanded ones,

    |ΔV / (V_max − V_min)|² + |Δβ̇ / β̇_max|²  summed over the two,

among those whose clearance is not negative (a safety filter's least intervention: the
guard's first version took the most distant pair of choices, and in the stress gap its
turns cost 8 m of tracking RMS); if none has, the two of the largest clearance. Then the
next worst pair, up to one pass per UAV. Pitch is never changed
(the altitude envelope owns it). ``K Δ = 3 s`` covers the turn a fixed wing needs to open a
closing pair at the paper's speeds; the guard acts only inside ``d_min + c σ`` (4.2 m beyond
``d_min`` at the paper's 1 m navigation error), so formations flown as planned (neighbours
``d_min + formation.separation_margin_m`` apart, 5 m) rarely meet it.
"""

from __future__ import annotations

import numpy as np

from planner.angles import FloatArray
from planner.config import AirframeConfig
from planner.models import uav_step

HORIZON_S = 3.0
STEP_S = 0.25
CONFIDENCE = 3.0


def predict_positions(means: FloatArray, commands: FloatArray, pitch_limit_rad: float,
                      horizon_s: float = HORIZON_S, step_s: float = STEP_S) -> FloatArray:
    """``[K + 1, ..., 3]`` positions of states ``means [..., 5]`` under ``commands [..., 3]``."""
    s = np.asarray(means, dtype=float).copy()
    out = [s[..., :3].copy()]
    for _ in range(int(round(horizon_s / step_s))):
        s = uav_step(s, commands, step_s)
        s[..., 3] = np.clip(s[..., 3], -pitch_limit_rad, pitch_limit_rad)
        out.append(s[..., :3].copy())
    return np.stack(out)


def _candidates(u: FloatArray, airframe: AirframeConfig) -> FloatArray:
    """``[C, 3]``: the command itself first, then its yaw-rate and speed alternatives."""
    r = airframe.yaw_rate_limit_radps
    rates = (u[2], *(f * r for f in (0.0, -0.25, 0.25, -0.5, 0.5, -0.75, 0.75, -1.0, 1.0)))
    return np.array([[v, u[1], w] for v in (u[0], airframe.speed_min_mps, airframe.speed_max_mps)
                     for w in rates])


def _clearance(pa: FloatArray, pb: FloatArray, cov_ab: FloatArray, d_min_m: float,
               confidence: float) -> FloatArray:
    """``[...]``: the smallest ``d − d_min − c σ`` over ``k ≥ 1`` of paths ``pa``, ``pb``
    ``[K+1, ..., 3]`` (broadcast), ``cov_ab [..., 3, 3]`` the pairs' summed position
    covariances."""
    gap = pb[1:] - pa[1:]
    d = np.linalg.norm(gap, axis=-1)
    q = np.einsum("...a,...ab,...b->...", gap, cov_ab, gap)
    sigma = np.sqrt(np.clip(q, 0.0, None)) / np.maximum(d, 1e-9)
    return np.asarray((d - d_min_m - confidence * sigma).min(axis=0))


def guard_separation(means: dict[int, FloatArray], commands: dict[int, FloatArray],
                     d_min_m: float, airframe: AirframeConfig,
                     horizon_s: float = HORIZON_S,
                     obstacles: FloatArray | None = None,
                     covariances: dict[int, FloatArray] | None = None,
                     confidence: float = CONFIDENCE) -> dict[int, FloatArray]:
    """The commands that had to change to keep every pair at least ``d_min_m`` apart (see
    above; ``covariances``: each belief's ``[5 × 5]`` or ``[3 × 3]`` covariance, position
    first; none: the means are exact); UAVs without a command keep flying as their belief
    says (straight on). A choice whose path enters one of ``obstacles [K, 3]`` (``x, y,
    radius``, those the UAVs cannot overfly) is never taken while another stays out: turning
    away from a UAV must not fly into a wall."""
    ids = sorted(means)
    if len(ids) < 2:
        return {}
    lim = airframe.pitch_limit_rad
    cmd = {i: np.asarray(commands.get(i, [0.0, 0.0, 0.0]), dtype=float).copy() for i in ids}
    stacked = predict_positions(np.stack([means[i] for i in ids]),
                                np.stack([cmd[i] for i in ids]), lim, horizon_s)
    paths = {i: stacked[:, n] for n, i in enumerate(ids)}
    cov = {i: (np.zeros((3, 3)) if covariances is None or i not in covariances
               else np.asarray(covariances[i], dtype=float)[:3, :3]) for i in ids}
    scale = np.array([airframe.speed_max_mps - airframe.speed_min_mps, 1.0,
                      airframe.yaw_rate_limit_radps])
    changed: dict[int, FloatArray] = {}
    for _ in range(len(ids)):
        conflict = _worst_conflict(ids, paths, cov, d_min_m, confidence)
        if conflict is None:
            break
        i, j = conflict
        ci, cj = _candidates(cmd[i], airframe), _candidates(cmd[j], airframe)
        pi = predict_positions(np.broadcast_to(means[i], (len(ci), 5)), ci, lim, horizon_s)
        pj = predict_positions(np.broadcast_to(means[j], (len(cj), 5)), cj, lim, horizon_s)
        # every pair of choices [Ci, Cj]: between i and j, and from either to the UAVs that
        # keep their commands
        score = _clearance(pi[:, :, None, :], pj[:, None, :, :], cov[i] + cov[j], d_min_m,
                           confidence)
        for k in (k for k in ids if k not in (i, j)):
            other = paths[k][:, None, :]
            score = np.minimum(score, np.minimum(
                _clearance(pi, other, cov[i] + cov[k], d_min_m, confidence)[:, None],
                _clearance(pj, other, cov[j] + cov[k], d_min_m, confidence)[None, :]))
        if obstacles is not None and len(obstacles):
            inside = (_enters(pi, obstacles)[:, None] | _enters(pj, obstacles)[None, :])
            score = np.where(inside, score - 1e6, score)
        cost = (((ci - cmd[i]) / scale) ** 2).sum(axis=1)[:, None] \
            + (((cj - cmd[j]) / scale) ** 2).sum(axis=1)[None, :]
        if np.any(score >= 0.0):
            a, b = np.unravel_index(int(np.argmin(np.where(score >= 0.0, cost, np.inf))),
                                    score.shape)
        else:
            a, b = np.unravel_index(int(np.argmax(score)), score.shape)
            if score[a, b] <= score[0, 0] + 1e-9:
                break  # nothing does better than the commands: leave them
        for k, c, path, choice in ((i, ci, pi, a), (j, cj, pj, b)):
            if choice:
                cmd[k], paths[k] = c[choice], path[:, choice, :]
                changed[k] = cmd[k]
    return changed


def _worst_conflict(ids: list[int], paths: dict[int, FloatArray], cov: dict[int, FloatArray],
                    d_min_m: float, confidence: float) -> tuple[int, int] | None:
    """The closing pair of the most negative clearance (see above), all pairs at once."""
    p = np.stack([paths[i] for i in ids], axis=1)  # [K+1, I, 3]
    c = np.stack([cov[i] for i in ids])  # [I, 3, 3]
    a, b = np.triu_indices(len(ids), 1)
    d = np.linalg.norm(p[:, b] - p[:, a], axis=2)  # [K+1, P]
    closing = d[1:].min(axis=0) < d[0]
    if not np.any(closing):
        return None
    a, b = a[closing], b[closing]
    clear = _clearance(p[:, a], p[:, b], c[a] + c[b], d_min_m, confidence)
    worst = int(np.argmin(clear))
    return (ids[a[worst]], ids[b[worst]]) if clear[worst] < 0.0 else None


def _enters(paths: FloatArray, obstacles: FloatArray) -> np.ndarray:
    """``[C]``: whether each candidate's path ``[K+1, C, 3]`` enters an obstacle disc."""
    ob = np.asarray(obstacles, dtype=float)
    d = np.hypot(paths[:, :, None, 0] - ob[None, None, :, 0],
                 paths[:, :, None, 1] - ob[None, None, :, 1])  # [K+1, C, K_ob]
    return np.asarray(np.any(d[1:] < ob[None, None, :, 2], axis=(0, 2)), dtype=bool)
