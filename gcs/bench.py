"""Benchmarks of the numerics: figures printed by ``swarmtrack bench``, never asserted."""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from planner.config import load_scenario, resolve_scenario_path


def _timed(fn: Callable[[], object], repeats: int) -> dict[str, float]:
    for _ in range(min(50, repeats)):
        fn()
    times = np.empty(repeats)
    for k in range(repeats):
        t0 = time.perf_counter()
        fn()
        times[k] = time.perf_counter() - t0
    return {"median_ms": float(np.median(times) * 1e3), "p99_ms": float(np.percentile(times, 99) * 1e3)}


def machine() -> dict[str, Any]:
    return {"machine": f"{platform.machine()} {os.cpu_count()} cores, Python {platform.python_version()}"}


def bench_estimation(repeats: int = 2000) -> dict[str, Any]:
    """One target-UKF step (predict + update with 3 radar measurements, navigation errors
    appended) and one warm-started formation solve, on the paper's scenario."""
    from planner.formation import FormationOptimizer, predict_track, reference_states
    from planner.models import radar_measurement
    from planner.target_ukf import RadarObservation, TargetUKF
    from planner.truth import navigation_covariance

    s = load_scenario(resolve_scenario_path("paper"))
    alt = np.array([u.initial_position_m[2] for u in s.uavs])
    x = np.array([0.0, 0.0, 0.0, 20.0, 0.01])
    uavs = reference_states(x, np.pi / 6, 100.0, 0.0, alt)
    nav = navigation_covariance(s.navigation)
    obs = [RadarObservation(radar_measurement(u, x[:2]), u, nav, i) for i, u in enumerate(uavs)]
    ukf = TargetUKF(s.tracker, s.radar, x, np.diag([1.0, 1.0, 0.01, 1.0, 1e-4]))
    ukf.update(obs)  # appends the navigation blocks once

    def ukf_step() -> None:
        ukf.predict(0.1)
        ukf.update(obs)

    opt = FormationOptimizer(s.formation, s.radar, s.control.horizon, s.control.dt_s)
    track = predict_track(x, 0.1, repeats + 100)
    state = {"k": 0}

    def formation_step() -> None:
        state["k"] += 1
        opt.solve(track[state["k"]], alt)

    u = _timed(ukf_step, repeats)
    f = _timed(formation_step, repeats)
    return {
        "ukf_step_median_ms": round(u["median_ms"], 4), "ukf_step_p99_ms": round(u["p99_ms"], 4),
        "formation_solve_median_ms": round(f["median_ms"], 4),
        "formation_solve_p99_ms": round(f["p99_ms"], 4),
        "ukf_state_dim": int(len(ukf.state)),
        **machine(),
    }
