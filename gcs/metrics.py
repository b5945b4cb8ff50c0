"""Run metrics from a recorded time series (the same for the offline loop and the GCS)."""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np

from gcs.command_smoothness import CommandSmoothness
from gcs.outcome import tracking_figures
from gcs.phases import PHASE_CODES, Phase
from planner.config import ObstacleConfig, Scenario
from planner.envelope import inside_polygon
from planner.models import radar_measurement, world_from_measurement


def _rms(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x**2))) if x.size else float("nan")


def _max(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.max(x)) if x.size else float("nan")


def shared_fix_shift(uav_true: np.ndarray, uav_est: np.ndarray,
                     target_xy: np.ndarray) -> np.ndarray:
    """The horizontal displacement ``[T, 2]`` that the navigation errors alone give every UAV's
    target fix, averaged over the UAVs.

    For UAV ``i`` the noise-free measurement ``h(sᵛ_true, sᵗ)`` mapped back to the world with
    the belief ``sᵛ_est`` lands ``δ_i`` from the target (its position error plus its attitude
    error turning the line of sight: altitude × pitch error along the heading). ``mean_i δ_i``
    moves every fix the same way, like a shift of the target itself, so the radar data cannot
    tell it apart from target motion; its size shows how much of the estimation error the
    navigation errors impose. ``uav_*: [T, I, 5]``, ``target_xy: [T, 2]``; a UAV without
    data at a step (NaN) is left out of that step's mean.
    """
    z = radar_measurement(uav_true, target_xy[:, None, :])  # [T, I, 3]
    fix = world_from_measurement(uav_est, z)  # [T, I, 3]
    with warnings.catch_warnings():  # a step with no UAV at all stays NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        out: np.ndarray = np.nanmean(fix[..., :2] - target_xy[:, None, :], axis=1)
    return out


AVOIDANCE_SETTLE_S = 10.0


def avoidance_window(a: dict[str, np.ndarray], scenario: Scenario) -> np.ndarray:
    """Steps ``[T]`` inside an obstacle-avoidance window: the scenario has obstacles and the
    applied formation has left its obstacle-free shape (range below ``range_max_m`` or the
    formation rotated, ``formation [T, ≥3]`` = α, R, δ), and the ``AVOIDANCE_SETTLE_S``
    after, while the UAVs settle back on their references."""
    t = a["t_s"]
    if not scenario.obstacles:
        return np.zeros(len(t), bool)
    form = a["formation"]
    with np.errstate(invalid="ignore"):
        inside: np.ndarray = ((form[:, 1] < scenario.formation.range_max_m - 0.5)
                              | (np.abs(form[:, 2]) > 0.01))
    last_inside = np.maximum.accumulate(np.where(inside, t, -np.inf))
    out: np.ndarray = inside | (t - last_inside <= AVOIDANCE_SETTLE_S)
    return out


def track_phase(a: Mapping[str, np.ndarray]) -> np.ndarray:
    """``[T]`` bool: the steps of the ``track`` phase (:mod:`gcs.phases`; every step of a
    recording without phases)."""
    t = np.asarray(a["t_s"])
    if "phase" not in a or len(np.asarray(a["phase"])) != len(t):
        return np.ones(len(t), bool)
    out: np.ndarray = np.asarray(a["phase"], float) == PHASE_CODES[Phase.TRACK]
    return out


def assembly_s(a: Mapping[str, np.ndarray], acquisition_s: float | None) -> float | None:
    """From acquisition to the first step of the ``track`` phase (None: never reached)."""
    t = np.asarray(a["t_s"], float)
    tracking = track_phase(a)
    if acquisition_s is None or not tracking.any():
        return None
    return round(max(float(t[int(np.argmax(tracking))] - t[0]) - acquisition_s, 0.0), 3)


def obstacle_clearance(pos_m: np.ndarray, obstacle: ObstacleConfig) -> np.ndarray:
    """``[...]``: the distance of positions ``pos_m [..., 3]`` from an obstacle's solid (a
    vertical cylinder ``‖xy − c‖ ≤ r``, ``z ≤ h``), negative inside (by the depth to its
    nearest face): ``max(d − r, z − h)``, or ``hypot(d − r, z − h)`` off both its side and
    its roof. A UAV over a roof is that far above it, not inside its radius."""
    side = np.hypot(pos_m[..., 0] - obstacle.center_xy_m[0],
                    pos_m[..., 1] - obstacle.center_xy_m[1]) - obstacle.radius_m
    over = pos_m[..., 2] - obstacle.height_m
    out: np.ndarray = np.where((side > 0) & (over > 0), np.hypot(side, over),
                               np.maximum(side, over))
    return out


def compute_metrics(a: dict[str, np.ndarray], scenario: Scenario) -> dict[str, Any]:
    """Metrics of issue 3. Tracking error is the UAV's navigation belief against its reference
    (what the controller is asked to track); ``tracking_error_true_*`` uses the true position,
    which adds the navigation error the ground station cannot see. The accuracy figures are
    over the ``track`` phase (:func:`track_phase`); ``*_run`` over every step."""
    dt = scenario.scenario.dt_s
    est_run = np.hypot(*(a["target_est"][:, :2] - a["target_true"][:, :2]).T)
    trk_run = np.linalg.norm(a["uav_est"][:, :, :3] - a["reference"][:, :, :3], axis=2)
    vis_run = a["visible"].astype(bool)
    phase = track_phase(a)
    est_err, trk, vis = est_run[phase], trk_run[phase], vis_run[phase]
    trk_true = np.linalg.norm(a["uav_true"][phase, :, :3] - a["reference"][phase, :, :3], axis=2)
    pos = a["uav_true"][:, :, :3]
    count = pos.shape[1]
    comm_violation_steps = 0
    min_pair = float("inf")
    separation_breaches = 0  # pairs that ever came closer than the minimum separation
    if count >= 2:
        diff = pos[:, :, None, :] - pos[:, None, :, :]
        dist = np.linalg.norm(diff, axis=3)
        iu = np.triu_indices(count, 1)
        pair = dist[:, iu[0], iu[1]]
        comm_violation_steps = int(np.sum(np.any(pair > scenario.formation.comm_radius_m, axis=1)))
        min_pair = float(np.nanmin(pair)) if np.any(np.isfinite(pair)) else float("nan")
        separation_breaches = int(np.sum(np.any(pair < scenario.formation.separation_min_m,
                                                axis=0)))
    clearance = float("inf")
    collisions = 0
    for ob in scenario.obstacles:
        d = obstacle_clearance(pos, ob)
        inside = d < 0
        collisions += int(np.sum(np.any(inside, axis=0)))
        if np.any(np.isfinite(d)):
            clearance = min(clearance, float(np.nanmin(d)))
    solve = a["solve_ms"][np.isfinite(a["solve_ms"])]
    shared = np.hypot(*shared_fix_shift(a["uav_true"], a["uav_est"], a["target_true"][:, :2]).T)
    shared[~np.isfinite(est_run)] = np.nan
    shared = shared[phase]
    avoid = avoidance_window(a, scenario)[phase]
    figures = tracking_figures(a, scenario)
    enough = min(2, count)
    return {
        "estimation_error_rms_m": round(_rms(est_err), 4),
        "estimation_error_max_m": round(_max(est_err), 4),
        "nav_shared_shift_rms_m": round(_rms(shared), 4),
        "nav_shared_shift_max_m": round(_max(shared), 4),
        "tracking_error_rms_m": round(_rms(trk), 4),
        "tracking_error_max_m": round(_max(trk), 4),
        "tracking_error_max_outside_avoidance_m": round(_max(trk[~avoid]), 4),
        "avoidance_s": round(float(np.sum(avoid)) * dt, 2),
        "tracking_error_true_rms_m": round(_rms(trk_true), 4),
        "hfov_visible_fraction": round(float(np.mean(np.sum(vis, axis=1) >= enough)), 4)
        if len(vis) else 0.0,
        "estimation_error_rms_run_m": round(_rms(est_run), 4),
        "estimation_error_max_run_m": round(_max(est_run), 4),
        "tracking_error_rms_run_m": round(_rms(trk_run), 4),
        "tracking_error_max_run_m": round(_max(trk_run), 4),
        "hfov_visible_fraction_run": round(float(np.mean(np.sum(vis_run, axis=1) >= enough)), 4),
        "comm_radius_violation_s": round(comm_violation_steps * dt, 2),
        "min_pair_distance_m": round(min_pair, 3) if np.isfinite(min_pair) else None,
        "separation_breaches": separation_breaches,
        "min_obstacle_clearance_m": round(clearance, 3) if np.isfinite(clearance) else None,
        "collisions": collisions,
        "solve_time_median_ms": round(float(np.median(solve)), 4) if solve.size else None,
        "solve_time_p99_ms": round(float(np.percentile(solve, 99)), 4) if solve.size else None,
        "steps": int(len(a["t_s"])),
        "min_altitude_m": _round_or_none(_min(pos[:, :, 2])),
        "max_altitude_m": _round_or_none(_max(pos[:, :, 2])),
        # UAVs that reached the ground (true altitude ≤ 0 m about the origin): crashed
        "ground_collisions": int(np.sum(np.any(pos[:, :, 2] <= 0.0, axis=0))),
        "formation_infeasible_s": round(float(np.sum(a["formation"][:, 3] == 0.0)) * dt, 2),
        "geofence_breaches": geofence_breaches(pos, scenario),
        **figures,
        "assembly_s": assembly_s(a, figures["acquisition_s"]),
        **(CommandSmoothness().fold(a["inputs"][phase]).figures(dt) if "inputs" in a else {}),
    }


def geofence_breaches(pos: np.ndarray, scenario: Scenario) -> int:
    """How often a UAV (true positions ``[T, I, ≥2]``) left the scenario's geofence (an
    inclusion polygon, ``[envelope] geofence_xy_m``): each step outside after one inside, and
    a start outside; steps without a position are skipped. 0 without a geofence."""
    return fence_exits(pos, scenario, {})


def fence_exits(pos: np.ndarray, scenario: Scenario, last_inside: dict[int, bool]) -> int:
    """:func:`geofence_breaches` of ``pos`` after steps whose last side of the fence per UAV
    is ``last_inside`` (updated in place; empty: these are the first steps)."""
    fence = scenario.envelope.geofence_xy_m
    if not fence:
        return 0
    inside = inside_polygon(pos[:, :, :2], np.array(fence, dtype=float))
    valid = np.all(np.isfinite(pos[:, :, :2]), axis=2)
    out = 0
    for i in range(pos.shape[1]):
        v = inside[valid[:, i], i]
        if not v.size:
            continue
        last = last_inside.get(i)
        seq = v if last is None else np.concatenate([[last], v])
        out += int(np.sum(seq[:-1] & ~seq[1:])) + int(last is None and not v[0])
        last_inside[i] = bool(v[-1])
    return out


def _min(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.min(x)) if x.size else float("nan")


def _round_or_none(x: float, digits: int = 3) -> float | None:
    return round(x, digits) if np.isfinite(x) else None
