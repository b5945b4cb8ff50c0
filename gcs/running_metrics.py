"""The run's metrics so far, folded step by step: a read costs the same at any mission length.

:func:`gcs.metrics.compute_metrics` computes the figures from the whole recording; an
observer of a flying mission (the API's ``/metrics`` and the dashboard) asks for them every
second, and recomputing over the recording made each read grow with the mission. A
:class:`RunningMetrics` keeps, instead, what every figure needs: sums of squares and counts
for the RMS figures, running minima and maxima, step counts, the carried times of the two
causal windows (the last step inside an avoidance manoeuvre, the last radar fix) and a
log-spaced histogram of the solve times. :meth:`fold` takes the next steps (arrays shaped as
:meth:`gcs.mission.MissionRecorder.arrays`, ``T`` steps of ``I`` UAVs, in order) and costs
``O(T·I)``; :meth:`figures` costs ``O(histogram)``.

Every figure equals :func:`~gcs.metrics.compute_metrics`' over the same steps, however they
are cut into folds, except the solve-time median and p99, which the histogram gives to within
its bin width (``SOLVE_BIN_RATIO``, 1 %) (``tests/test_running_metrics.py``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from gcs.command_smoothness import CommandSmoothness
from gcs.metrics import (
    AVOIDANCE_SETTLE_S,
    fence_exits,
    obstacle_clearance,
    shared_fix_shift,
    track_phase,
)
from planner.config import Scenario

SOLVE_BIN_RATIO = 1.01
_SOLVE_MIN_MS = 1e-4
_SOLVE_BINS = int(math.ceil(math.log(1e5 / _SOLVE_MIN_MS) / math.log(SOLVE_BIN_RATIO))) + 1


class _Moments:
    """Sum of squares, count and maximum of the finite values seen."""

    def __init__(self) -> None:
        self.sumsq = 0.0
        self.n = 0
        self.max = -math.inf
        self.min = math.inf

    def add(self, x: np.ndarray) -> None:
        x = x[np.isfinite(x)]
        if x.size:
            self.sumsq += float(np.sum(x**2))
            self.n += int(x.size)
            self.max = max(self.max, float(np.max(x)))
            self.min = min(self.min, float(np.min(x)))

    def rms(self) -> float:
        return math.sqrt(self.sumsq / self.n) if self.n else math.nan

    def maximum(self) -> float:
        return self.max if self.n else math.nan


def _r(x: float, digits: int = 4) -> float:
    return round(x, digits)


def _or_none(x: float, digits: int = 3) -> float | None:
    return round(x, digits) if math.isfinite(x) else None


class RunningMetrics:
    """The figures of :func:`gcs.metrics.compute_metrics` over the steps folded so far."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.dt_s = scenario.scenario.dt_s
        self.lost_after_s = scenario.tracker.lost_after_s
        self.steps = 0
        self.est = _Moments()
        self.est_run = _Moments()
        self.trk_run = _Moments()
        self.visible_run_steps = 0
        self.track_steps = 0
        self.first_track_t_s: float | None = None
        self.shared = _Moments()
        self.trk = _Moments()
        self.trk_outside = _Moments()
        self.trk_true = _Moments()
        self.altitude = _Moments()
        self.visible_steps = 0
        self.comm_violation_steps = 0
        self.min_pair = math.inf
        self.breached: set[tuple[int, int]] = set()  # pairs ever inside the minimum separation
        self.clearance = math.inf
        self.inside: set[tuple[int, int]] = set()  # (obstacle, UAV) ever inside
        self.grounded: set[int] = set()
        self.avoid_steps = 0
        self.infeasible_steps = 0
        self.last_inside_s = -math.inf
        self.solve_hist = np.zeros(_SOLVE_BINS, np.int64)
        self.t0_s: float | None = None
        self.last_seen_s = -math.inf
        self.acquired_t_s: float | None = None
        self.tracked_after = 0
        self.steps_after = 0
        self.lost_events = 0
        self.was_tracking = False
        self.breaches = 0
        self.fence_inside: dict[int, bool] = {}  # each UAV's last side of the geofence
        self.commands: CommandSmoothness | None = None  # once a fold carries inputs

    def fold(self, a: Mapping[str, np.ndarray]) -> None:
        """Add the steps of ``a`` (the next ones after those already folded)."""
        t = np.asarray(a["t_s"], float)
        if not len(t):
            return
        sc = self.scenario
        if self.t0_s is None:
            self.t0_s = float(t[0])
        self.steps += len(t)
        target_est = np.asarray(a["target_est"], float)
        target_true = np.asarray(a["target_true"], float)
        uav_est = np.asarray(a["uav_est"], float)
        uav_true = np.asarray(a["uav_true"], float)
        ref = np.asarray(a["reference"], float)
        phase = track_phase(a)
        if self.first_track_t_s is None and phase.any():
            self.first_track_t_s = float(t[int(np.argmax(phase))])
        self.track_steps += int(np.sum(phase))
        est_err = np.hypot(*(target_est[:, :2] - target_true[:, :2]).T)
        self.est_run.add(est_err)
        self.est.add(est_err[phase])
        shared = np.hypot(*shared_fix_shift(uav_true, uav_est, target_true[:, :2]).T)
        shared[~np.isfinite(est_err)] = np.nan
        self.shared.add(shared[phase])
        trk = np.linalg.norm(uav_est[:, :, :3] - ref[:, :, :3], axis=2)
        self.trk_run.add(trk)
        self.trk.add(trk[phase])
        self.trk_true.add(np.linalg.norm(uav_true[phase, :, :3] - ref[phase, :, :3], axis=2))
        avoid = self._avoidance(t, np.asarray(a["formation"], float))
        self.trk_outside.add(trk[~avoid & phase])
        self.avoid_steps += int(np.sum(avoid & phase))
        vis = np.asarray(a["visible"]).astype(bool)
        count = uav_true.shape[1]
        enough = np.sum(vis, axis=1) >= min(2, count)
        self.visible_run_steps += int(np.sum(enough))
        self.visible_steps += int(np.sum(enough & phase))
        pos = uav_true[:, :, :3]
        if count >= 2:
            iu = np.triu_indices(count, 1)
            pair = np.linalg.norm(pos[:, iu[0], :] - pos[:, iu[1], :], axis=2)
            self.comm_violation_steps += int(np.sum(np.any(
                pair > sc.formation.comm_radius_m, axis=1)))
            if np.any(np.isfinite(pair)):
                self.min_pair = min(self.min_pair, float(np.nanmin(pair)))
            close = np.flatnonzero(np.any(pair < sc.formation.separation_min_m, axis=0))
            self.breached.update((int(iu[0][k]), int(iu[1][k])) for k in close)
        for k, ob in enumerate(sc.obstacles):
            d = obstacle_clearance(pos, ob)
            inside = np.any(d < 0, axis=0)
            self.inside.update((k, int(i)) for i in np.flatnonzero(inside))
            if np.any(np.isfinite(d)):
                self.clearance = min(self.clearance, float(np.nanmin(d)))
        solve = np.asarray(a["solve_ms"], float)
        solve = solve[np.isfinite(solve)]
        if solve.size:
            bins = np.floor(np.log(np.maximum(solve, _SOLVE_MIN_MS) / _SOLVE_MIN_MS)
                            / math.log(SOLVE_BIN_RATIO)).astype(np.int64)
            np.add.at(self.solve_hist, np.clip(bins, 0, _SOLVE_BINS - 1), 1)
        self.altitude.add(pos[:, :, 2])
        self.grounded.update(int(i) for i in np.flatnonzero(np.any(pos[:, :, 2] <= 0.0, axis=0)))
        self.infeasible_steps += int(np.sum(np.asarray(a["formation"], float)[:, 3] == 0.0))
        self.breaches += fence_exits(pos, sc, self.fence_inside)
        self._tracking(t, target_est, np.asarray(a["visible"], float))
        if "inputs" in a:
            self.commands = self.commands or CommandSmoothness()
            self.commands.fold(np.asarray(a["inputs"], float)[phase])

    def _avoidance(self, t: np.ndarray, form: np.ndarray) -> np.ndarray:
        """:func:`gcs.metrics.avoidance_window`, carried across folds."""
        sc = self.scenario
        if not sc.obstacles:
            return np.zeros(len(t), bool)
        with np.errstate(invalid="ignore"):
            inside = (form[:, 1] < sc.formation.range_max_m - 0.5) | (np.abs(form[:, 2]) > 0.01)
        last = np.maximum.accumulate(np.concatenate(
            [[self.last_inside_s], np.where(inside, t, -np.inf)]))[1:]
        self.last_inside_s = float(last[-1])
        out: np.ndarray = inside | (t - last <= AVOIDANCE_SETTLE_S)
        return out

    def _tracking(self, t: np.ndarray, target_est: np.ndarray, visible: np.ndarray) -> None:
        """:func:`gcs.outcome.tracking_figures`, carried across folds."""
        confirmed = np.isfinite(target_est[:, 0])
        seen = np.any(visible > 0.5, axis=1) & confirmed
        last_seen = np.maximum.accumulate(np.concatenate(
            [[self.last_seen_s], np.where(seen, t, -np.inf)]))[1:]
        self.last_seen_s = float(last_seen[-1])
        tracking = confirmed & (t - last_seen <= self.lost_after_s + 1e-9)
        if self.acquired_t_s is None:
            if not tracking.any():
                return
            first = int(np.argmax(tracking))
            self.acquired_t_s = float(t[first])
            tracking = tracking[first:]
            prev = np.concatenate([[True], tracking[:-1]])
        else:
            prev = np.concatenate([[self.was_tracking], tracking[:-1]])
        self.lost_events += int(np.sum(prev & ~tracking))
        self.tracked_after += int(np.sum(tracking))
        self.steps_after += len(tracking)
        self.was_tracking = bool(tracking[-1])

    def _solve_quantile(self, q: float) -> float | None:
        total = int(self.solve_hist.sum())
        if not total:
            return None
        # numpy's linear percentile: between the order statistics around rank q·(n−1),
        # each taken at its bin's centre
        rank = q * (total - 1)
        cum = np.cumsum(self.solve_hist)
        lo = math.floor(rank)
        hi = min(lo + 1, total - 1)

        def order_statistic(i: int) -> float:
            k = int(np.searchsorted(cum, i + 1))
            return float(_SOLVE_MIN_MS * SOLVE_BIN_RATIO ** (k + 0.5))

        a, b = order_statistic(lo), order_statistic(hi)
        return _r(a + (rank - lo) * (b - a))

    def figures(self) -> dict[str, Any]:
        """The figures so far, named and rounded as ``compute_metrics`` names and rounds them."""
        if not self.steps:
            return {}
        dt = self.dt_s
        tracking: dict[str, Any] = {"acquisition_s": None, "tracked_fraction": 0.0,
                                    "lost_events": 0}
        if self.acquired_t_s is not None and self.t0_s is not None:
            tracking = {"acquisition_s": round(self.acquired_t_s - self.t0_s, 3),
                        "tracked_fraction": round(self.tracked_after / self.steps_after, 4),
                        "lost_events": self.lost_events}
        return {
            "estimation_error_rms_m": _r(self.est.rms()),
            "estimation_error_max_m": _r(self.est.maximum()),
            "nav_shared_shift_rms_m": _r(self.shared.rms()),
            "nav_shared_shift_max_m": _r(self.shared.maximum()),
            "tracking_error_rms_m": _r(self.trk.rms()),
            "tracking_error_max_m": _r(self.trk.maximum()),
            "tracking_error_max_outside_avoidance_m": _r(self.trk_outside.maximum()),
            "avoidance_s": round(self.avoid_steps * dt, 2),
            "tracking_error_true_rms_m": _r(self.trk_true.rms()),
            "hfov_visible_fraction": _r(self.visible_steps / self.track_steps)
            if self.track_steps else 0.0,
            "estimation_error_rms_run_m": _r(self.est_run.rms()),
            "estimation_error_max_run_m": _r(self.est_run.maximum()),
            "tracking_error_rms_run_m": _r(self.trk_run.rms()),
            "tracking_error_max_run_m": _r(self.trk_run.maximum()),
            "hfov_visible_fraction_run": _r(self.visible_run_steps / self.steps),
            "comm_radius_violation_s": round(self.comm_violation_steps * dt, 2),
            "min_pair_distance_m": _or_none(self.min_pair),
            "separation_breaches": len(self.breached),
            "min_obstacle_clearance_m": _or_none(self.clearance),
            "collisions": len(self.inside),
            "solve_time_median_ms": self._solve_quantile(0.5),
            "solve_time_p99_ms": self._solve_quantile(0.99),
            "steps": self.steps,
            "min_altitude_m": _or_none(self.altitude.min if self.altitude.n else math.nan),
            "max_altitude_m": _or_none(self.altitude.maximum()),
            "ground_collisions": len(self.grounded),
            "formation_infeasible_s": round(self.infeasible_steps * dt, 2),
            "geofence_breaches": self.breaches,
            **tracking,
            "assembly_s": None if self.first_track_t_s is None or self.acquired_t_s is None
            else round(max(self.first_track_t_s - self.acquired_t_s, 0.0), 3),
            **(self.commands.figures(dt) if self.commands is not None else {}),
        }
