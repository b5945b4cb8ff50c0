"""The separation guard: a last check on the commanded inputs against the other UAVs.

Each UAV's belief mean ``s_i = [x, y, z, φ, β]`` and command ``u_i = [V, φ̇, β̇]`` predict

    s_i(t_k) = uav_step^k(s_i, u_i),   t_k = k Δ,  k = 0 … K,  K Δ = ``horizon_s``

(pitch held within ``±φ_max``). Pair ``(i, j)`` conflicts when its predicted distance
``d_ij(t_k)`` falls below ``d_min`` at some ``k ≥ 1`` and that minimum is closer than now
(the pair is closing): a pair already inside ``d_min`` and separating is left alone. The
worst conflicting pair gets, jointly, the two commands — each of the yaw rates
``{β̇_i, ±β̇_max/2, ±β̇_max}`` times the speeds ``{V_i, V_min, V_max}`` — that maximise the
smallest predicted distance between them and from either to every other UAV, keeping the
commands on ties; then the next worst pair, up to one pass per UAV. Pitch is never changed
(the altitude envelope owns it). ``K Δ = 3 s`` covers the turn a fixed wing needs to open a
closing pair at the paper's speeds; the guard acts only inside ``d_min``, so formations flown
as planned (neighbours ``d_min`` plus a margin apart) never meet it.
"""

from __future__ import annotations

import numpy as np

from planner.angles import FloatArray
from planner.config import AirframeConfig
from planner.models import uav_step

HORIZON_S = 3.0
STEP_S = 0.25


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
    return np.array([[v, u[1], w] for v in (u[0], airframe.speed_min_mps, airframe.speed_max_mps)
                     for w in (u[2], -r, -0.5 * r, 0.5 * r, r)])


def guard_separation(means: dict[int, FloatArray], commands: dict[int, FloatArray],
                     d_min_m: float, airframe: AirframeConfig,
                     horizon_s: float = HORIZON_S,
                     obstacles: FloatArray | None = None) -> dict[int, FloatArray]:
    """The commands that had to change to keep every pair at least ``d_min_m`` apart (see
    above); UAVs without a command keep flying as their belief says (straight on). A choice
    whose path enters one of ``obstacles [K, 3]`` (``x, y, radius``, those the UAVs cannot
    overfly) is never taken while another stays out: turning away from a UAV must not fly
    into a wall."""
    ids = sorted(means)
    if len(ids) < 2:
        return {}
    lim = airframe.pitch_limit_rad
    cmd = {i: np.asarray(commands.get(i, [0.0, 0.0, 0.0]), dtype=float).copy() for i in ids}
    paths = {i: predict_positions(means[i], cmd[i], lim, horizon_s) for i in ids}
    changed: dict[int, FloatArray] = {}
    for _ in range(len(ids)):
        conflict = _worst_conflict(ids, paths, d_min_m)
        if conflict is None:
            break
        i, j = conflict
        rest = [k for k in ids if k not in (i, j)]
        ci, cj = _candidates(cmd[i], airframe), _candidates(cmd[j], airframe)
        pi = predict_positions(np.broadcast_to(means[i], (len(ci), 5)), ci, lim, horizon_s)
        pj = predict_positions(np.broadcast_to(means[j], (len(cj), 5)), cj, lim, horizon_s)
        # every pair of choices [Ci, Cj]: the smallest distance ahead, between i and j and
        # from either to the UAVs that keep their commands
        score = np.linalg.norm(pi[1:, :, None, :] - pj[1:, None, :, :], axis=3).min(axis=0)
        if rest:
            others = np.stack([paths[k] for k in rest], axis=1)[1:]  # [K, R, 3]
            di = np.linalg.norm(pi[1:, :, None, :] - others[:, None], axis=3).min(axis=(0, 2))
            dj = np.linalg.norm(pj[1:, :, None, :] - others[:, None], axis=3).min(axis=(0, 2))
            score = np.minimum(score, np.minimum(di[:, None], dj[None, :]))
        if obstacles is not None and len(obstacles):
            inside = (_enters(pi, obstacles)[:, None] | _enters(pj, obstacles)[None, :])
            score = np.where(inside, score - 1e6, score)
        a, b = np.unravel_index(int(np.argmax(score)), score.shape)
        if score[a, b] <= score[0, 0] + 1e-9:
            break  # nothing does better than the commands: leave them
        for k, c, path, choice in ((i, ci, pi, a), (j, cj, pj, b)):
            if choice:
                cmd[k], paths[k] = c[choice], path[:, choice, :]
                changed[k] = cmd[k]
    return changed


def _worst_conflict(ids: list[int], paths: dict[int, FloatArray],
                    d_min_m: float) -> tuple[int, int] | None:
    """The closing pair whose predicted distance ahead is smallest below ``d_min_m``."""
    worst, pair = d_min_m, None
    for n, i in enumerate(ids):
        for j in ids[n + 1:]:
            d = np.linalg.norm(paths[i] - paths[j], axis=1)
            ahead = float(d[1:].min())
            if ahead < worst and ahead < float(d[0]):
                worst, pair = ahead, (i, j)
    return pair


def _enters(paths: FloatArray, obstacles: FloatArray) -> np.ndarray:
    """``[C]``: whether each candidate's path ``[K+1, C, 3]`` enters an obstacle disc."""
    ob = np.asarray(obstacles, dtype=float)
    d = np.hypot(paths[:, :, None, 0] - ob[None, None, :, 0],
                 paths[:, :, None, 1] - ob[None, None, :, 1])  # [K+1, C, K_ob]
    return np.asarray(np.any(d[1:] < ob[None, None, :, 2], axis=(0, 2)), dtype=bool)
