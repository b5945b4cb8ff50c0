"""The separation guard: a last check on the commanded inputs against the other UAVs.

Each UAV's belief mean ``s_i = [x, y, z, φ, β]`` and command ``u_i = [V, φ̇, β̇]`` predict

    s_i(t_k) = arc^k(s_i, u_i),   t_k = k Δ,  k = 0 … K,  K Δ = ``horizon_s``

(the UAV model's exact arcs under held commands, pitch within ``±φ_max``; between samples
the pair's relative motion is taken as straight). A pair's clearance along two paths is

    min_t  d_ij(t) − d_min − b − c σ_ij(t),   σ_ij² = eᵀ (P_i + P_j) e

(``c`` = ``confidence``, 3; ``e`` the unit vector between the two; ``P [3 × 3]`` the beliefs'
position covariances; ``b`` = ``MODEL_BUFFER_M``; the margin ``b + c σ`` at most
``margin_cap_m``, which the station sets to 80 % of the formation's own separation margin:
slots planned ``d_min`` plus that margin apart must not be conflicts in themselves): the means
are navigation estimates, and a pair predicted to pass at exactly ``d_min`` passes closer
half of the time (stress
stop-and-go, seed 1: 16.0 m apart by their beliefs, 12.5 m in truth). A closing pair whose
clearance under the commands is negative is a conflict, the worst first; a pair already
inside and separating is left alone. A conflict keeps its commands while a way out remains
after one more prediction step of them (``Δ``, two or more control periods): some pair of
the candidates below, flown from there, of clearance ≥ 0 — a backup-set safety filter
(Gurriet et al., 2018), which acts at the last safe moment instead of whenever held commands
would meet (in the stress tight turns, held commands 3 s ahead put neighbours 25 m apart into
conflict 172 times, and the guard's bang-bang answers cost 0.6 m of tracking RMS). Otherwise
the pair gets, jointly, the two commands — each of the yaw rates ``{β̇_i, 0, ±β̇_max/4,
±β̇_max/2, ±3β̇_max/4, ±β̇_max}`` times the speeds ``{V_i, V_min, V_max}`` — nearest the
commanded ones,

    |ΔV / (V_max − V_min)|² + |Δβ̇ / β̇_max|²  summed over the two,

among those of clearance ≥ 0 between the pair and from either to every other UAV (a safety
filter's least intervention: the guard's first version took the most distant pair of
choices, and in the stress gap its turns cost 8 m of tracking RMS); if none has, the two of
the largest clearance. Then the next conflict. Pitch is never changed (the altitude envelope
owns it). ``K Δ = 3 s`` covers the turn a fixed wing needs to open a closing pair at the
paper's speeds.

Before that, CILQG keeps the minimum itself (:func:`neighbour_slots`): each UAV's problem
carries, per stage ``j`` of its horizon, the ``K`` other UAVs nearest its path (``K − 1``
with a geofence, whose slot is the last) — their means
``q_k(t_j)`` flown by Euler steps of the UAV model under their warm starts (the inputs each
will be solved from, so every path is on the solver's own time grid) — and a barrier on
``d_min − ‖p(t_j) − q_k(t_j)‖`` (:mod:`planner.tracking_problem`). The barrier is on the
means at the minimum itself: the margin for navigation error stays the guard's, so slots
planned ``d_min`` plus the formation's margin apart cost nothing.
"""

from __future__ import annotations

import numpy as np

from planner.angles import FloatArray
from planner.config import AirframeConfig
from planner.models import arc_step, uav_step
from planner.tracking_problem import FAR_AWAY_M, N_NEIGHBOURS

HORIZON_S = 3.0
STEP_S = 0.25
CONFIDENCE = 3.0
# the predictor flies exact arcs, the model's Euler steps of 0.1 s lag them in a turn (1.35 m
# in 1.5 s at 45 m/s and 0.4 rad/s): the choices keep this much more
MODEL_BUFFER_M = 2.0


def predict_positions(means: FloatArray, commands: FloatArray, pitch_limit_rad: float,
                      horizon_s: float = HORIZON_S, step_s: float = STEP_S) -> FloatArray:
    """``[K + 1, ..., 3]`` positions of states ``means [..., 5]`` under ``commands [..., 3]``."""
    s = np.asarray(means, dtype=float).copy()
    out = [s[..., :3].copy()]
    for _ in range(int(round(horizon_s / step_s))):
        s = arc_step(s, commands, step_s, pitch_limit_rad)
        out.append(s[..., :3].copy())
    return np.stack(out)


def predicted_paths(means: FloatArray, inputs: FloatArray, dt_s: float) -> FloatArray:
    """``[M, N+1, 3]``: the positions of ``M`` UAVs (belief means ``means [M, 5]``) flown by
    the UAV model's steps under ``inputs [M, N, 3]`` (their warm starts), on the solver's grid."""
    s = np.asarray(means, dtype=float)
    u = np.asarray(inputs, dtype=float)
    paths = [s[:, :3].copy()]
    for j in range(u.shape[1]):
        s = uav_step(s, u[:, j], dt_s)
        paths.append(s[:, :3].copy())
    return np.stack(paths, axis=1)


def neighbour_slots(means: FloatArray, inputs: FloatArray, dt_s: float,
                    keep_m: float, paths: FloatArray | None = None) -> FloatArray:
    """``[M, N+1, K, 4]`` (``K`` = ``N_NEIGHBOURS``): for each of ``M`` UAVs (belief means
    ``means [M, 5]``, warm starts ``inputs [M, N, 3]``), the ``K`` others whose paths
    (:func:`predicted_paths`) come nearest its own, each stage's position ``x, y, z`` and the
    distance ``keep_m`` to keep (see the module docstring); slots beyond the ``M − 1`` others
    are unused (far away, distance 0). With a geofence the station gives the last slot to the
    fence (:func:`planner.envelope.fence_slots`). ``paths``: :func:`predicted_paths` of the
    same, if the caller has them."""
    path = predicted_paths(means, inputs, dt_s) if paths is None else paths  # [M, N+1, 3]
    m, n = path.shape[0], path.shape[1] - 1
    out = np.zeros((m, n + 1, N_NEIGHBOURS, 4))
    out[..., :3] = FAR_AWAY_M
    if m < 2:
        return out
    gap = np.linalg.norm(path[:, None] - path[None], axis=3).min(axis=2)  # [M, M]
    np.fill_diagonal(gap, np.inf)
    count = min(N_NEIGHBOURS, m - 1)
    nearest = np.argsort(gap, axis=1, kind="stable")[:, :count]  # [M, count]
    out[:, :, :count, :3] = path[nearest].transpose(0, 2, 1, 3)
    out[:, :, :count, 3] = keep_m
    return out


def escape_candidates(u: FloatArray, airframe: AirframeConfig) -> FloatArray:
    """``[C, 3]``: the command itself first, then its yaw-rate and speed alternatives."""
    r = airframe.yaw_rate_limit_radps
    rates = (u[2], *(f * r for f in (0.0, -0.25, 0.25, -0.5, 0.5, -0.75, 0.75, -1.0, 1.0)))
    return np.array([[v, u[1], w] for v in (u[0], airframe.speed_min_mps, airframe.speed_max_mps)
                     for w in rates])


def _clearance(pa: FloatArray, pb: FloatArray, cov_ab: FloatArray, d_min_m: float,
               confidence: float, first: int = 0, cap_m: float = np.inf) -> FloatArray:
    """``[...]``: the smallest ``d − d_min − c σ`` over ``t ≥ t_first`` of paths ``pa``,
    ``pb`` ``[K+1, ..., 3]`` (broadcast), ``cov_ab [..., 3, 3]`` the pairs' summed position
    covariances. Between two samples the pair's relative motion is taken as straight, and
    its closest point on that segment counts: a head-on pair closing at 50 m/s moves 12.5 m
    between samples 0.25 s apart, and samples alone missed a pass 12.2 m apart."""
    g0, g1 = pb[first:-1] - pa[first:-1], pb[first + 1:] - pa[first + 1:]
    dg = g1 - g0
    dot = "...a,...a->..."
    t = np.clip(-np.einsum(dot, g0, dg) / np.maximum(np.einsum(dot, dg, dg), 1e-12), 0.0, 1.0)
    gap = g0 + t[..., None] * dg
    d = np.sqrt(np.einsum(dot, gap, gap))
    # gapᵀ C gap written out: 3× faster than einsum's three operands at 24 UAVs' shapes
    q = sum(gap[..., x] * cov_ab[..., x, y] * gap[..., y] for x in range(3) for y in range(3))
    sigma = np.sqrt(np.clip(q, 0.0, None)) / np.maximum(d, 1e-9)
    margin = np.minimum(confidence * sigma + MODEL_BUFFER_M, cap_m)
    return np.asarray((d - d_min_m - margin).min(axis=0))


def guard_separation(means: dict[int, FloatArray], commands: dict[int, FloatArray],
                     d_min_m: float, airframe: AirframeConfig,
                     horizon_s: float = HORIZON_S,
                     obstacles: FloatArray | None = None,
                     covariances: dict[int, FloatArray] | None = None,
                     confidence: float = CONFIDENCE,
                     margin_cap_m: float = np.inf) -> dict[int, FloatArray]:
    """The commands that had to change to keep every pair at least ``d_min_m`` apart (see
    above; ``covariances``: each belief's ``[5 × 5]`` or ``[3 × 3]`` covariance, position
    first; none: the means are exact; ``margin_cap_m``: the most the margin beyond ``d_min_m``
    may be); UAVs without a command keep flying as their belief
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
    kept: set[tuple[int, int]] = set()
    others = {i: [k for k in ids if k != i] for i in ids}

    def score(i: int, j: int, pi: FloatArray, pj: FloatArray, first: int = 0) -> FloatArray:
        """``[Ci, Cj]``: the clearance of every pair of paths ``pi [K+1, Ci, 3]``, ``pj``,
        between i and j and from either to the UAVs on their paths, from sample ``first``
        on; into a wall: −1e6."""
        out = _clearance(pi[:, :, None, :], pj[:, None, :, :], cov[i] + cov[j], d_min_m,
                         confidence, first, margin_cap_m)
        rest = [k for k in others[i] if k != j]
        if rest:  # every other UAV at once: [K+1, 1, O, 3] against [K+1, C, 1, 3]
            other = np.stack([paths[k] for k in rest], axis=1)[:, None]
            cov_o = np.stack([cov[k] for k in rest])
            near_i = _clearance(pi[:, :, None, :], other, cov[i] + cov_o, d_min_m, confidence,
                                first, margin_cap_m).min(axis=1)
            near_j = _clearance(pj[:, :, None, :], other, cov[j] + cov_o, d_min_m, confidence,
                                first, margin_cap_m).min(axis=1)
            out = np.minimum(out, np.minimum(near_i[:, None], near_j[None, :]))
        if obstacles is not None and len(obstacles):
            inside = (_enters(pi, obstacles)[:, None] | _enters(pj, obstacles)[None, :])
            out = np.where(inside, out - 1e6, out)
        return np.asarray(out)

    for _ in range(len(ids) * (len(ids) - 1) // 2):
        conflict = _worst_conflict(ids, paths, cov, d_min_m, confidence, kept, margin_cap_m)
        if conflict is None:
            break
        i, j = conflict
        ci, cj = escape_candidates(cmd[i], airframe), escape_candidates(cmd[j], airframe)
        if np.max(score(i, j, escape_paths(means[i], cmd[i], ci, lim, horizon_s),
                        escape_paths(means[j], cmd[j], cj, lim, horizon_s))) >= 0.0:
            kept.add(conflict)  # after one more step of the commands, a way out remains
            continue
        pi = predict_positions(np.broadcast_to(means[i], (len(ci), 5)), ci, lim, horizon_s)
        pj = predict_positions(np.broadcast_to(means[j], (len(cj), 5)), cj, lim, horizon_s)
        now = score(i, j, pi, pj)
        cost = (((ci - cmd[i]) / scale) ** 2).sum(axis=1)[:, None] \
            + (((cj - cmd[j]) / scale) ** 2).sum(axis=1)[None, :]
        if np.any(now >= 0.0):
            a, b = np.unravel_index(int(np.argmin(np.where(now >= 0.0, cost, np.inf))),
                                    now.shape)
        else:  # the largest clearance; on ties (the pair inside now), what opens it most
            ahead = score(i, j, pi, pj, first=1)
            ahead = np.where(now >= now.max() - 1e-6, ahead, -np.inf)
            a, b = np.unravel_index(int(np.argmax(ahead)), now.shape)
            if now[a, b] <= now[0, 0] + 1e-9:
                kept.add(conflict)  # nothing does better than the commands: leave them
                continue
        for k, c, path, choice in ((i, ci, pi, a), (j, cj, pj, b)):
            if choice:
                cmd[k], paths[k] = c[choice], path[:, choice, :]
                changed[k] = cmd[k]
        kept.add(conflict)
    return changed


def escape_paths(mean: FloatArray, command: FloatArray, candidates: FloatArray,
                 pitch_limit_rad: float, horizon_s: float) -> FloatArray:
    """``[K+1, C, 3]``: the command flown for one prediction step (``STEP_S``, two or more
    control periods), then each candidate to the horizon, on the same time grid as
    :func:`predict_positions`."""
    first = arc_step(np.asarray(mean, dtype=float), command, STEP_S, pitch_limit_rad)
    rest = predict_positions(np.broadcast_to(first, (len(candidates), 5)), candidates,
                             pitch_limit_rad, horizon_s - STEP_S)
    here = np.broadcast_to(np.asarray(mean, dtype=float)[:3], (1, len(candidates), 3))
    return np.concatenate([here, rest])


def _worst_conflict(ids: list[int], paths: dict[int, FloatArray], cov: dict[int, FloatArray],
                    d_min_m: float, confidence: float, settled: set[tuple[int, int]],
                    cap_m: float) -> tuple[int, int] | None:
    """The closing pair of the most negative clearance (see above), all pairs at once, but
    those already ``settled``."""
    p = np.stack([paths[i] for i in ids], axis=1)  # [K+1, I, 3]
    c = np.stack([cov[i] for i in ids])  # [I, 3, 3]
    a, b = np.triu_indices(len(ids), 1)
    d = np.linalg.norm(p[:, b] - p[:, a], axis=2)  # [K+1, P]
    closing = d[1:].min(axis=0) < d[0]
    if settled:
        closing &= np.array([(ids[x], ids[y]) not in settled for x, y in zip(a, b, strict=True)])
    if not np.any(closing):
        return None
    a, b = a[closing], b[closing]
    clear = _clearance(p[:, a], p[:, b], c[a] + c[b], d_min_m, confidence, 0, cap_m)
    worst = int(np.argmin(clear))
    return (ids[a[worst]], ids[b[worst]]) if clear[worst] < 0.0 else None


def _enters(paths: FloatArray, obstacles: FloatArray) -> np.ndarray:
    """``[C]``: whether each candidate's path ``[K+1, C, 3]`` enters an obstacle disc."""
    ob = np.asarray(obstacles, dtype=float)
    d = np.hypot(paths[:, :, None, 0] - ob[None, None, :, 0],
                 paths[:, :, None, 1] - ob[None, None, :, 1])  # [K+1, C, K_ob]
    return np.asarray(np.any(d[1:] < ob[None, None, :, 2], axis=(0, 2)), dtype=bool)
