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
are navigation estimates, and a pair predicted to pass at exactly ``d_min`` passes closer half
of the time (stress stop-and-go, seed 1: 16.0 m apart by their beliefs, 12.5 m in truth). The
distance required is at most the pair's distance now: a pair already inside clears it while it
gets no closer. A pair of negative clearance under the commands is a conflict, its two UAVs
conflicted.

The conflicted UAVs keep their commands while a way out remains after one more prediction
step of them (``Δ``, two or more control periods) — a backup-set safety filter (Gurriet et
al., 2018), which acts at the last safe moment instead of whenever held commands would meet
(in the stress tight turns, held commands 3 s ahead put neighbours 25 m apart into conflict
172 times, and bang-bang answers cost 0.6 m of tracking RMS). Otherwise each conflicted UAV
in turn takes its best answer to everybody else's current choice, until no choice changes
(``SWEEPS`` rounds at most): among its candidates — the yaw rates ``{β̇_i, 0, ±β̇_max/4,
±β̇_max/2, ±3β̇_max/4, ±β̇_max}`` times the speeds ``{V_i, V_min, V_max}``, given the
altitude band also climbing and descending at the pitch-rate limit at those speeds with the
yaw rates ``{β̇_i, 0, ±β̇_max/2, ±β̇_max}`` (a TCAS-style vertical escape: head-on 40 m apart
at 25 m/s, turns alone pass 14.0 m apart, with the climb and the descent 15.4 m; a climb or
descent whose path leaves the band is none; 66 candidates against 30, the guard 1.6× its
time where it acts), the escape it held the last step and the way out the last step's check
counted on — the one nearest that escape (else its command),

    |ΔV / (V_max − V_min)|² + |Δφ̇ / φ̇_max|² + |Δβ̇ / β̇_max|²,

among those of clearance ≥ ``HYSTERESIS_M`` from every other UAV (≥ 0 for the escape held);
if none clears, the one of the largest clearance (a safety filter's least intervention: the
guard's first version took the most distant choices, and in the stress gap its turns cost
8 m of tracking RMS). The answers start from the commands (or the escapes held), from every
conflicted UAV turning right at ``V_min`` (the rules of the air's answer to a head-on
meeting, a roundabout for more) and from the way out the last check counted on: the cheapest
of those that clear wins, else the one of the largest clearance. That way out is what makes
the filter recursively feasible, so it is offered again (``planned``, from the last call's
``plan_out``): under commands that jump every step (a chattering solver) the next step's
search from the commands and the roundabout missed the joint escape, and a pair passed
14.97 m apart (17.41 m with it, ``tests/test_separation.py``). Holding the escape keeps a
choice made: resolved one pair at a time, afresh from the commands each step, four UAVs
starting 60 m apart and flying at each other flapped between answers and passed 5.8–11.8 m
apart (hostile sweep of 2026-12-24; now 16.5–17.2 m on the same seven seeds,
``tests/test_separation_missions.py``). Without the band the pitch rate is never changed
(the altitude envelope owns it). ``K Δ = 3 s`` covers the turn a fixed wing needs to open a
closing pair at the paper's speeds.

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
# a pair inside the minimum clears it while it gets no closer than this less than now
SLACK_M = 1e-6
SWEEPS = 4
# a new escape must clear by this much, the one held by 0: an escape chosen at the edge of
# its clearance is lost to the next step's navigation error, and the guard's choices flapped
HYSTERESIS_M = 2.0


def predict_positions(means: FloatArray, commands: FloatArray, pitch_limit_rad: float,
                      horizon_s: float = HORIZON_S, step_s: float = STEP_S) -> FloatArray:
    """``[K + 1, ..., 3]`` positions of states ``means [..., 5]`` under ``commands [..., 3]``:
    :func:`planner.models.arc_step` ``K`` times, in closed form over ``k``. Under a held
    command the heading is ``β + k β̇ Δ`` and, after the first step's clip has brought a
    pitch outside ``±φ_max`` back, the pitch is monotone, so each one is the clip of the
    linear ``φ₁ + (k − 1) φ̇ Δ``; the positions are the steps' cumulative sum (equal to the
    stepwise arcs to round-off, 3× faster at the guard's 66 candidates)."""
    s = np.asarray(means, dtype=float)
    u = np.asarray(commands, dtype=float)
    n = int(round(horizon_s / step_s))
    if n == 0:
        shape = np.broadcast_shapes(s.shape[:-1], u.shape[:-1]) + (3,)
        return np.broadcast_to(s[..., :3], shape)[None].copy()
    v, rate_phi, rate_beta = u[..., 0], u[..., 1], u[..., 2]
    k = np.arange(n, dtype=float).reshape((n,) + (1,) * v.ndim)
    lim = pitch_limit_rad
    phi1 = np.clip(s[..., 3] + rate_phi * step_s, -lim, lim)
    phi_end = np.clip(phi1 + k * (rate_phi * step_s), -lim, lim)  # [K, ...]
    phi_start = np.concatenate([np.broadcast_to(s[..., 3], phi1.shape)[None], phi_end[:-1]])
    phi_mid = 0.5 * (phi_start + phi_end)
    half = 0.5 * rate_beta * step_s
    chord = v * step_s * np.sinc(half / np.pi) * np.cos(phi_mid)
    mid = s[..., 4] + (2.0 * k + 1.0) * half
    steps = np.stack([chord * np.cos(mid), chord * np.sin(mid), v * step_s * np.sin(phi_mid)],
                     axis=-1)
    out = np.empty((n + 1,) + np.broadcast_shapes(s[..., :3].shape, steps.shape[1:]))
    out[0] = s[..., :3]
    np.cumsum(steps, axis=0, out=out[1:])
    out[1:] += s[..., :3]
    return out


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


def escape_candidates(u: FloatArray, airframe: AirframeConfig,
                      vertical: bool = False) -> FloatArray:
    """``[C, 3]``: the command itself first, then its yaw-rate and speed alternatives; with
    ``vertical``, then climbing and descending at the pitch-rate limit, at each speed, with
    the yaw rates ``{β̇_i, 0, ±β̇_max/2, ±β̇_max}``."""
    r = airframe.yaw_rate_limit_radps
    rates = (u[2], *(f * r for f in (0.0, -0.25, 0.25, -0.5, 0.5, -0.75, 0.75, -1.0, 1.0)))
    speeds = (u[0], airframe.speed_min_mps, airframe.speed_max_mps)
    level = [[v, u[1], w] for v in speeds for w in rates]
    if not vertical:
        return np.array(level)
    q = airframe.pitch_rate_limit_radps
    coarse = (u[2], *(f * r for f in (0.0, -0.5, 0.5, -1.0, 1.0)))
    return np.array(level + [[v, p, w] for p in (q, -q) for v in speeds for w in coarse])


def _clearance(pa: FloatArray, pb: FloatArray, cov_ab: FloatArray, d_min_m: float,
               confidence: float, first: int = 0, cap_m: float = np.inf) -> FloatArray:
    """``[...]``: the smallest ``d − min(d_min + c σ + b, d₀)`` over ``t ≥ t_first`` of paths
    ``pa``, ``pb`` ``[K+1, ..., 3]`` (broadcast; ``d₀`` their distance at sample 0),
    ``cov_ab [..., 3, 3]`` the pairs' summed position covariances: a pair inside the
    minimum already clears it while it gets no closer. Between two samples the pair's
    relative motion is taken as straight, and its closest point on that segment counts: a
    head-on pair closing at 50 m/s moves 12.5 m between samples 0.25 s apart, and samples
    alone missed a pass 12.2 m apart."""
    # by components, each [K, ...]: sums of three products, 2× faster than einsum and a
    # 3 × 3 quadratic form over a trailing axis of 3 at the guard's shapes
    g = [pb[first:, ..., x] - pa[first:, ..., x] for x in range(3)]
    g0 = [gx[:-1] for gx in g]
    dg = [gx[1:] - gx[:-1] for gx in g]
    along = g0[0] * dg[0] + g0[1] * dg[1] + g0[2] * dg[2]
    step2 = dg[0] * dg[0] + dg[1] * dg[1] + dg[2] * dg[2]
    t = np.clip(-along / np.maximum(step2, 1e-12), 0.0, 1.0)
    x, y, z = (a0 + t * da for a0, da in zip(g0, dg, strict=True))
    d = np.sqrt(x * x + y * y + z * z)
    c = cov_ab
    q = (c[..., 0, 0] * x * x + c[..., 1, 1] * y * y + c[..., 2, 2] * z * z
         + 2.0 * (c[..., 0, 1] * x * y + c[..., 0, 2] * x * z + c[..., 1, 2] * y * z))
    sigma = np.sqrt(np.clip(q, 0.0, None)) / np.maximum(d, 1e-9)
    margin = np.minimum(confidence * sigma + MODEL_BUFFER_M, cap_m)
    d0 = np.linalg.norm(pb[0] - pa[0], axis=-1) - SLACK_M
    return np.asarray((d - np.minimum(d_min_m + margin, d0)).min(axis=0))


def guard_separation(means: dict[int, FloatArray], commands: dict[int, FloatArray],
                     d_min_m: float, airframe: AirframeConfig,
                     horizon_s: float = HORIZON_S,
                     obstacles: FloatArray | None = None,
                     covariances: dict[int, FloatArray] | None = None,
                     confidence: float = CONFIDENCE,
                     margin_cap_m: float = np.inf,
                     held: dict[int, FloatArray] | None = None,
                     altitude_band_m: tuple[float, float] | None = None,
                     planned: dict[int, FloatArray] | None = None,
                     plan_out: dict[int, FloatArray] | None = None) -> dict[int, FloatArray]:
    """The commands that had to change to keep every pair at least ``d_min_m`` apart (see
    above; ``covariances``: each belief's ``[5 × 5]`` or ``[3 × 3]`` covariance, position
    first; none: the means are exact; ``margin_cap_m``: the most the margin beyond ``d_min_m``
    may be; ``held``: what this guard changed the last step, the escapes it keeps to while
    they clear; ``altitude_band_m``: ``(low, high)``, given which climbs and descents are
    escapes too; ``planned``: the last call's ``plan_out``, which this call fills with the
    way out its check counted on, UAV id → escape); UAVs without a command keep flying as
    their belief says (straight on). A
    choice whose path enters one of ``obstacles [K, 3]`` (``x, y, radius``, those the UAVs
    cannot overfly) is never taken while another stays out: turning away from a UAV must not
    fly into a wall."""
    ids = sorted(means)
    if len(ids) < 2:
        return {}
    lim = airframe.pitch_limit_rad
    held = {i: np.asarray(u, dtype=float) for i, u in (held or {}).items() if i in means}
    cmd = {i: np.asarray(commands.get(i, [0.0, 0.0, 0.0]), dtype=float) for i in ids}
    stacked = predict_positions(np.stack([means[i] for i in ids]),
                                np.stack([cmd[i] for i in ids]), lim, horizon_s)
    cov = np.stack([np.zeros((3, 3)) if covariances is None or i not in covariances
                    else np.asarray(covariances[i], dtype=float)[:3, :3] for i in ids])
    cluster = _conflicted(stacked, cov, d_min_m, confidence, margin_cap_m)
    if not cluster:
        return {}
    scale = np.array([airframe.speed_max_mps - airframe.speed_min_mps,
                      airframe.pitch_rate_limit_radps, airframe.yaw_rate_limit_radps])
    cand, cost, plan_start = {}, {}, {}
    for n in cluster:
        c = escape_candidates(cmd[ids[n]], airframe, vertical=altitude_band_m is not None)
        if ids[n] in held:  # the escape it flies, second: the command stays first
            c = np.concatenate([c[:1], held[ids[n]][None], c[1:]])
        if planned and ids[n] in planned:  # the way out the last step's check counted on
            c = np.concatenate([c, np.asarray(planned[ids[n]], dtype=float)[None]])
            plan_start[n] = len(c) - 1
        cand[n] = c
        cost[n] = (((c - held.get(ids[n], cmd[ids[n]])) / scale) ** 2).sum(axis=1)
    walls = None if obstacles is None or not len(obstacles) else np.asarray(obstacles, float)

    right = {n: int(np.argmin(np.abs(cand[n] - [airframe.speed_min_mps, cmd[ids[n]][1],
                                                -airframe.yaw_rate_limit_radps]).sum(axis=1)))
             for n in cluster}
    exempt = {n: 1 for n in cluster if ids[n] in held}

    def respond(delayed: bool) -> tuple[dict[int, int], float]:
        paths = {n: (escape_paths(means[ids[n]], cmd[ids[n]], cand[n], lim, horizon_s)
                     if delayed else
                     predict_positions(np.broadcast_to(means[ids[n]], (len(cand[n]), 5)),
                                       cand[n], lim, horizon_s)) for n in cluster}
        barred = {}
        if altitude_band_m is not None:
            lo, hi = altitude_band_m
            for n in cluster:  # a climb or a descent the band has no room for is no escape
                z = paths[n][..., 2]
                barred[n] = ((cand[n][:, 1] != cmd[ids[n]][1])
                             & ((z < lo) | (z > hi)).any(axis=0))
        # from the commands (or the escapes held), and from everybody turning right at
        # V_min (the rules of the air's answer to a head-on meeting, a roundabout for more)
        tries = []
        for start in ({} if delayed else exempt, right, *([plan_start] if plan_start else [])):
            tries.append(_best_responses(stacked, cov, paths, cost, walls, d_min_m,
                                         confidence, margin_cap_m, start,
                                         {} if delayed else exempt, barred))
            if delayed and tries[-1][1] >= 0.0:
                break  # a way out is all the check asks for
        fine = [t for t in tries if t[1] >= 0.0]
        if fine:
            return min(fine, key=lambda t: sum(cost[n][k] for n, k in t[0].items()))
        return max(tries, key=lambda t: t[1])

    way, worst = respond(delayed=True)
    if worst >= 0.0:  # after one more step of the commands, a way out remains
        if plan_out is not None:
            plan_out.update({ids[n]: cand[n][k] for n, k in way.items() if k})
        return {}
    choice, _ = respond(delayed=False)
    return {ids[n]: cand[n][k] for n, k in choice.items() if k}


def _conflicted(paths: FloatArray, cov: FloatArray, d_min_m: float, confidence: float,
                cap_m: float) -> list[int]:
    """The UAVs (indices into ``paths [K+1, I, 3]``) of a pair whose clearance is negative."""
    a, b = np.triu_indices(paths.shape[1], 1)
    clear = _clearance(paths[:, a], paths[:, b], cov[a] + cov[b], d_min_m, confidence, 0, cap_m)
    bad = clear < 0.0
    return sorted(set(a[bad].tolist()) | set(b[bad].tolist()))


def _best_responses(fixed: FloatArray, cov: FloatArray, paths: dict[int, FloatArray],
                    cost: dict[int, FloatArray], walls: FloatArray | None, d_min_m: float,
                    confidence: float, cap_m: float, start: dict[int, int],
                    exempt: dict[int, int],
                    barred: dict[int, np.ndarray] | None = None) -> tuple[dict[int, int], float]:
    """Each conflicted UAV ``n`` in turn takes, given everybody else's choice (the others'
    commands ``fixed [K+1, I, 3]``), its candidate of paths ``paths[n] [K+1, C, 3]`` of least
    ``cost[n]`` among those of clearance ≥ ``HYSTERESIS_M`` from all (≥ 0 for its candidate
    ``exempt[n]``, the escape it holds), else of the largest clearance, until no choice
    changes (``SWEEPS`` rounds at most); ``start``: the first choices (0: the command). The
    choices and the worst clearance left."""
    members = list(paths)
    choice = {n: start.get(n, 0) for n in members}
    current = fixed.copy()
    for n, k in choice.items():
        current[:, n] = paths[n][:, k]
    # against the UAVs that keep their commands, once: only the members' choices change
    still = [m for m in range(fixed.shape[1]) if m not in paths]
    base, penalty = {}, {}
    for n in members:
        c = np.full(paths[n].shape[1], np.inf)
        if still:
            c = _clearance(paths[n][:, :, None, :], fixed[:, None, still], cov[n] + cov[still],
                           d_min_m, confidence, 0, cap_m).min(axis=1)
        base[n] = c
        # subtracted after the minimum over the others: from an infinite clearance (nobody
        # outside the members) a penalty taken first was lost, and a member turned into a wall
        bad = np.zeros(len(c), dtype=bool)
        if walls is not None:
            bad |= _enters(paths[n], walls)
        if barred and n in barred:
            bad |= barred[n]
        penalty[n] = np.where(bad, 1e6, 0.0)
    clear = {n: base[n] - penalty[n] for n in members}
    for _ in range(SWEEPS):
        moved = False
        for n in members:
            rest = [m for m in members if m != n]
            c = base[n]
            if rest:
                c = np.minimum(c, _clearance(paths[n][:, :, None, :], current[:, None, rest],
                                             cov[n] + cov[rest], d_min_m, confidence, 0,
                                             cap_m).min(axis=1))  # [C]
            c = c - penalty[n]
            clear[n] = c
            need = np.full(len(c), HYSTERESIS_M)
            if n in exempt:
                need[exempt[n]] = 0.0
            ok = c >= need
            best = int(np.argmin(np.where(ok, cost[n], np.inf))) if ok.any() else int(np.argmax(c))
            k = choice[n]
            better = (not ok[k] and c[best] > c[k] + 1e-9) or (ok[k] and cost[n][best] < cost[n][k])
            if better and best != k:
                choice[n], moved = best, True
                current[:, n] = paths[n][:, best]
        if not moved:
            break
    return choice, min(float(clear[n][choice[n]]) for n in members)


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


def _enters(paths: FloatArray, obstacles: FloatArray) -> np.ndarray:
    """``[C]``: whether each candidate's path ``[K+1, C, 3]`` enters an obstacle disc."""
    ob = np.asarray(obstacles, dtype=float)
    d = np.hypot(paths[:, :, None, 0] - ob[None, None, :, 0],
                 paths[:, :, None, 1] - ob[None, None, :, 1])  # [K+1, C, K_ob]
    return np.asarray(np.any(d[1:] < ob[None, None, :, 2], axis=(0, 2)), dtype=bool)
