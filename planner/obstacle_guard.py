"""The obstacle guard: a last check on each UAV's command against the obstacles it cannot
overfly.

The formation keeps its slots out of every obstacle's margin and CILQG keeps a barrier on the
belief over its 0.4 s horizon; neither turns a fixed wing away from a wall it can no longer
miss in 0.4 s. Where no formation fits (an orbit every radius of which crosses an obstacle, a
wall wider than the formation's reach) the references were pushed onto an obstacle's margin
and slid along it, and UAVs at ``V_min`` (turn radius ``V_min / β̇_max`` = 25 m) flew into
the wall (the hostile sweep of 2026-12-24: eight layouts, one to three collisions each;
``tests/test_obstacle_guard_missions.py``).

Each UAV's belief mean ``s`` and command ``u`` predict its path ``p(t)``, ``t ∈ [0, T]``
(:func:`planner.separation.predict_positions`: exact arcs under the held command; ``T`` =
``HORIZON_S``, 8 s, a half turn at the paper's ``β̇_max`` = 0.4 rad/s, so that an escape
found clear over it is a turn away, not a turn still towards the wall). Its clearance is

    c = min_{t, k} ‖p(t) − o_k‖ − r_k − m,    m = max(m_0, b + 3 σ)

over the obstacles ``k`` (centre ``o_k``, radius ``r_k``) of :func:`in_the_way` at its
height, with ``m_0`` the keep-out the caller gives (the station: half the formation's
obstacle margin, what issue 16 allows a fallback to use), ``b`` = ``MODEL_BUFFER_M`` and ``σ``
the belief's horizontal position σ (its largest). Between samples the path is taken as
straight and its closest point counts. A command of negative clearance is kept while an
escape remains after one more prediction step (``STEP_S``, two or more control periods): some
candidate of :func:`planner.separation.escape_candidates` (yaw rates from 0 to ``±β̇_max``
times ``V``, ``V_min``, ``V_max``) of clearance ≥ 0, flown from there — the separation guard's
backup-set filter (Gurriet et al., 2018), acting at the last safe moment, not whenever held
commands would meet a wall. Otherwise the UAV gets the candidate nearest its command (the
separation guard's weighted distance) of clearance ≥ 0, else the one of the largest. Pitch is
never changed (the altitude envelope owns it).
"""

from __future__ import annotations

import numpy as np

from planner.angles import FloatArray
from planner.config import AirframeConfig, ObstacleConfig
from planner.separation import HORIZON_S as SEPARATION_HORIZON_S
from planner.separation import (
    MODEL_BUFFER_M,
    STEP_S,
    escape_candidates,
    escape_paths,
    predict_positions,
)

HORIZON_S = 8.0
CONFIDENCE = 3.0


def in_the_way(obstacles: list[ObstacleConfig], altitude_m: float,
               vertical_margin_m: float) -> list[ObstacleConfig]:
    """The obstacles a UAV at ``altitude_m`` cannot overfly: those whose top is less than
    ``vertical_margin_m`` below it (a UAV 0.5 m over a roof is not over it: its height
    varies by metres)."""
    return [o for o in obstacles if o.height_m > altitude_m - vertical_margin_m]


def path_clearance(paths: FloatArray, discs: FloatArray, margin_m: float) -> FloatArray:
    """``[...]``: ``min_t ‖p(t) − o_k‖ − r_k − m`` of paths ``[K+1, ..., 3]`` against
    ``discs [D, 3]`` (``x, y, r``), less ``margin_m``; each segment
    between samples counts by its closest point (``+inf`` without discs)."""
    p = np.asarray(paths, dtype=float)[..., :2]
    shape = p.shape[1:-1]
    if len(discs) == 0:
        return np.full(shape, np.inf)
    a, b = p[:-1, ..., None, :], p[1:, ..., None, :]  # [K, ..., 1, 2]
    o = np.asarray(discs, dtype=float)
    g0 = o[:, :2] - a  # [K, ..., D, 2]
    seg = b - a
    t = np.clip(np.sum(g0 * seg, axis=-1) / np.maximum(np.sum(seg * seg, axis=-1), 1e-12),
                0.0, 1.0)
    gap = g0 - t[..., None] * seg
    d = np.sqrt(np.sum(gap * gap, axis=-1)) - o[:, 2]  # [K, ..., D]
    return np.asarray(d.min(axis=(0, -1)) - margin_m)


def guard_obstacles(means: dict[int, FloatArray], commands: dict[int, FloatArray],
                    obstacles: list[ObstacleConfig], airframe: AirframeConfig,
                    keep_out_m: float, vertical_margin_m: float,
                    covariances: dict[int, FloatArray] | None = None,
                    separation_m: float = 0.0,
                    horizon_s: float = HORIZON_S) -> dict[int, FloatArray]:
    """The commands that had to change so that no UAV flies into an obstacle's keep-out (see
    the module docstring; ``means`` and ``commands`` by UAV, ``covariances`` each belief's
    ``[5 × 5]`` or ``[3 × 3]``, position first; none: the means are exact). The station runs
    it after the separation guard, whose turns it must not undo into a wall: of the escapes,
    those that keep ``separation_m`` from every other UAV's path (under its command, over the
    separation guard's 3 s) come first."""
    lim = airframe.pitch_limit_rad
    changed: dict[int, FloatArray] = {}
    scale = np.array([airframe.speed_max_mps - airframe.speed_min_mps, 1.0,
                      airframe.yaw_rate_limit_radps])
    ids = [i for i in sorted(commands) if i in means]
    # the others' 3 s paths, flown only once some UAV has to choose (most steps none does)
    held: dict[int, FloatArray] | None = None
    for i in ids:
        if i not in means:
            continue
        mean = np.asarray(means[i], dtype=float)
        walls = in_the_way(obstacles, float(mean[2]), vertical_margin_m)
        if not walls:
            continue
        discs = np.array([(o.center_xy_m[0], o.center_xy_m[1], o.radius_m) for o in walls])
        sigma = 0.0
        if covariances is not None and i in covariances:
            pos = np.asarray(covariances[i], dtype=float)[:2, :2]
            sigma = float(np.sqrt(max(float(np.max(np.linalg.eigvalsh(pos))), 0.0)))
        margin = max(keep_out_m, MODEL_BUFFER_M + CONFIDENCE * sigma)
        u = np.asarray(commands[i], dtype=float)
        here = predict_positions(mean, u, lim, horizon_s)  # [K+1, 3]
        if float(path_clearance(here, discs, margin)) >= 0.0:
            continue
        cands = escape_candidates(u, airframe)  # [C, 3], the command first
        escapes = escape_paths(mean, u, cands, lim, horizon_s)
        if np.max(path_clearance(escapes, discs, margin)) >= 0.0:
            continue  # after one more step of the command a way out remains
        paths = predict_positions(np.broadcast_to(mean, (len(cands), 5)), cands, lim,
                                  horizon_s)
        clear = path_clearance(paths, discs, margin)
        cost = (((cands - u) / scale) ** 2).sum(axis=1)
        apart = np.ones(len(cands), bool)
        steps = int(round(SEPARATION_HORIZON_S / STEP_S)) + 1
        if held is None:
            held = {}
            if separation_m:
                stacked = predict_positions(np.stack([means[k] for k in ids]).astype(float),
                                            np.stack([commands[k] for k in ids]).astype(float),
                                            lim, SEPARATION_HORIZON_S)
                held = {k: stacked[:, n] for n, k in enumerate(ids)}
        for k, other in held.items():
            if k != i:
                gap = np.linalg.norm(paths[:steps] - other[:, None, :], axis=2).min(axis=0)
                apart &= gap >= separation_m
        clear_apart = (clear >= 0.0) & apart
        if np.any(clear_apart):
            choice = int(np.argmin(np.where(clear_apart, cost, np.inf)))
        elif np.any(clear >= 0.0):
            choice = int(np.argmin(np.where(clear >= 0.0, cost, np.inf)))
        else:
            choice = int(np.argmax(clear))
        if choice:
            changed[i] = cands[choice].copy()
            if held:
                held[i] = paths[:steps, choice]
    return changed
