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
    return {"median_ms": float(np.median(times) * 1e3),
            "p99_ms": float(np.percentile(times, 99) * 1e3)}


def machine() -> dict[str, Any]:
    cores = os.cpu_count()
    return {"machine": f"{platform.machine()} {cores} cores, Python {platform.python_version()}"}


def bench_estimation(repeats: int = 2000) -> dict[str, Any]:
    """One target-UKF step (predict + update with 3 radar measurements and the 3 believed
    positions, navigation errors and UAV motion appended) and one warm-started formation
    solve, on the paper's scenario."""
    from planner.formation import FormationOptimizer, predict_track, reference_states
    from planner.models import navigation_covariance, radar_measurement
    from planner.target_ukf import RadarObservation, TargetUKF

    s = load_scenario(resolve_scenario_path("paper"))
    alt = np.array([u.initial_position_m[2] for u in s.uavs])
    x = np.array([0.0, 0.0, 0.0, 20.0, 0.01])
    uavs = reference_states(x, np.pi / 6, 100.0, 0.0, alt)
    nav = navigation_covariance(s.navigation)
    obs = [RadarObservation(radar_measurement(u, x[:2]), u, nav, i) for i, u in enumerate(uavs)]
    ukf = TargetUKF(s.tracker, s.radar, x, np.diag([1.0, 1.0, 0.01, 1.0, 1e-4]))
    beliefs = dict(enumerate(uavs))
    speeds = {i: 20.0 for i in beliefs}
    ukf.update(obs, beliefs)  # appends the navigation blocks once

    def ukf_step() -> None:
        ukf.predict(0.1, speeds)
        ukf.update(obs, beliefs)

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


def bench_control(repeats: int = 2000, ipopt_problems: int = 150, full_run: bool = True,
                  ) -> dict[str, Any]:
    """CILQG and IPOPT on the same 3-UAV control problems, logged from the offline loop on the
    paper's scenario (20 s), each solver warm-started from its own previous solution per UAV;
    IPOPT both interpreted and with its NLP compiled (built once per machine before it is
    timed: about 110 s on a fresh one); then the offline 500 s scenario's wall time with
    CILQG."""
    from gcs.pipeline import TrackingPipeline
    from planner.cilqg import CILQG
    from planner.ipopt_baseline import IpoptTracker
    from swarmtrack.offline import simulate

    s = load_scenario(resolve_scenario_path("paper"))
    pipeline = TrackingPipeline(s)
    pipeline.solve_log = []
    simulate(s, duration_s=20.0, pipeline=pipeline)
    problems = pipeline.solve_log
    count = len(s.uavs)

    def run(solver: Any, items: list[Any]) -> tuple[np.ndarray, np.ndarray]:
        warm: dict[int, Any] = {}
        times, costs = [], []
        for k, (b0, b_ref, u_ref, obs) in enumerate(items):
            i = k % count
            t0 = time.perf_counter()
            res = solver.solve(b0, b_ref, u_ref, obs, warm.get(i))
            times.append(time.perf_counter() - t0)
            costs.append(res.cost)
            warm[i] = np.concatenate([res.inputs[1:], res.inputs[-1:]])
        return np.asarray(times) * 1e3, np.asarray(costs)

    def run_batch(items: list[Any]) -> np.ndarray:
        """The step's ``count`` problems in one batched solve; the time per UAV."""
        solver = CILQG(pipeline.problem)
        warm: np.ndarray | None = None
        times = []
        for k in range(0, len(items) - count + 1, count):
            step = items[k:k + count]
            u_ref = np.stack([p[2] for p in step])
            t0 = time.perf_counter()
            res = solver.solve_many(np.stack([p[0] for p in step]), np.stack([p[1] for p in step]),
                                    u_ref, np.stack([p[3] for p in step]),
                                    u_ref if warm is None else warm)
            times.append((time.perf_counter() - t0) / count)
            warm = np.stack([np.concatenate([r.inputs[1:], r.inputs[-1:]]) for r in res])
        out: np.ndarray = np.asarray(times) * 1e3
        return out

    cilqg_items = problems[: max(repeats, ipopt_problems)]
    c_times, c_costs = run(CILQG(pipeline.problem), cilqg_items)
    b_times = run_batch(cilqg_items)
    i_times, i_costs = run(IpoptTracker(pipeline.problem), problems[:ipopt_problems])
    # the best IPOPT we can build: its NLP as generated C, compiled outside the timed loop
    compiled_ipopt = IpoptTracker(pipeline.problem, compiled=True)
    ic_times, _ = run(compiled_ipopt, problems[:ipopt_problems])
    n = min(len(i_costs), len(c_costs))
    gap = (c_costs[:n] - i_costs[:n]) / np.maximum(1.0, np.abs(i_costs[:n]))
    c_med, b_med = float(np.median(c_times)), float(np.median(b_times))
    i_med, ic_med = float(np.median(i_times)), float(np.median(ic_times))
    out: dict[str, Any] = {
        "problems": len(cilqg_items), "ipopt_problems": len(i_times),
        "cilqg_median_ms": round(c_med, 3),
        "cilqg_p99_ms": round(float(np.percentile(c_times, 99)), 3),
        "ipopt_median_ms": round(i_med, 3),
        "ipopt_p99_ms": round(float(np.percentile(i_times, 99)), 3),
        "ipopt_compiled_median_ms": round(ic_med, 3),
        "ipopt_compiled_p99_ms": round(float(np.percentile(ic_times, 99)), 3),
        "ipopt_compiled": compiled_ipopt.compiled,
        "speedup_median": round(i_med / c_med, 1),
        "speedup_vs_compiled_ipopt_median": round(ic_med / c_med, 1),
        # the pipeline's path: a step's UAVs solved together, time per UAV
        "cilqg_batched_per_uav_median_ms": round(b_med, 3),
        "cilqg_batched_per_uav_p99_ms": round(float(np.percentile(b_times, 99)), 3),
        "speedup_batched_median": round(i_med / b_med, 1),
        "speedup_batched_vs_compiled_ipopt_median": round(ic_med / b_med, 1),
        "cilqg_cost_gap_median": float(np.median(gap)),
        "ipopt_backend": "exact Hessian, warm-started; CasADi's SX virtual machine, and "
                         + ("the NLP as generated C (-O1)" if compiled_ipopt.compiled else
                            "again interpreted: no C compiler, the compiled rows are not"),
    }
    if full_run:
        metrics, _ = simulate(s)
        out["offline_500s_wall_time_s"] = metrics["wall_time_s"]
    return {**out, **machine()}
