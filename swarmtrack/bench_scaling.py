"""``swarmtrack bench scaling``: where a control step's time goes as the swarm grows.

The offline loop (no sockets: the station's pipeline against the emulated world in one
process) on :func:`swarmtrack.bench_e2e.swarm_scenario_text`'s swarms of ``I`` UAVs, for
``sim_s`` of sim time each. Per control step, medians over the steps after the first
``WARMUP_STEPS`` (ms): ``ukf`` (fusion of the step's measurements and the prediction; the
filter's state, ``ukf_state_dim``, carries the target and each UAV's navigation error and
motion), ``formation`` (the Fisher-information optimisation and
the references), ``cilqg`` (every UAV's solve, batched), ``other`` (the rest of the planning
step: envelope, separation guard, bookkeeping) and ``step`` (all of it), and ``world_ms`` per
step outside the station (emulators, sensors, metrics). ``cilqg_per_uav_ms`` divides the
CILQG median by ``I``. The figures of docs/measurements.md#cost-model come from this command.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from planner.config import load_scenario

SIZES = (3, 12, 24, 48, 96)
WARMUP_STEPS = 10


def _one(count: int, sim_s: float) -> dict[str, Any]:
    from gcs.pipeline import StepOutput, TrackingPipeline
    from swarmtrack.bench_e2e import swarm_scenario_text
    from swarmtrack.offline import simulate

    with tempfile.TemporaryDirectory(prefix="swarmtrack-scaling-") as d:
        path = Path(d) / f"swarm{count}.toml"
        path.write_text(swarm_scenario_text(count), encoding="utf-8")
        scenario = load_scenario(path)
    pipeline = TrackingPipeline(scenario)
    pipeline.prepare(count)  # as the station does before its first step
    step = pipeline.step
    rows: list[tuple[float, float, float, float]] = []

    def timed(*args: Any, **kwargs: Any) -> StepOutput:
        t0 = time.perf_counter()
        out = step(*args, **kwargs)
        total = time.perf_counter() - t0
        rows.append((out.ukf_time_s, out.formation_time_s, sum(out.solve_time_s.values()),
                     total))
        return out

    pipeline.step = timed  # type: ignore[method-assign]
    wall0 = time.perf_counter()
    metrics, _ = simulate(scenario, duration_s=sim_s, pipeline=pipeline)
    wall = time.perf_counter() - wall0
    steps = np.asarray(rows[WARMUP_STEPS:] or rows) * 1e3
    ukf, form, ctl, total = (np.median(steps[:, k]) for k in range(4))
    other = np.median(steps[:, 3] - steps[:, 0] - steps[:, 1] - steps[:, 2])
    world = (wall * 1e3 - float(np.sum(np.asarray(rows)[:, 3]) * 1e3)) / max(len(rows), 1)
    dim = None if pipeline.ukf is None else len(pipeline.ukf.state)
    return {"uavs": count, "ukf_state_dim": dim,
            "ukf_ms": round(float(ukf), 3), "formation_ms": round(float(form), 3),
            "cilqg_ms": round(float(ctl), 3), "other_ms": round(float(other), 3),
            "step_ms": round(float(total), 3), "step_p99_ms": round(float(
                np.percentile(steps[:, 3], 99)), 3),
            "cilqg_per_uav_ms": round(float(ctl) / count, 4),
            "world_ms": round(world, 3), "steps": len(rows),
            "sim_s_per_wall_s": round(sim_s / wall, 3),
            "estimation_error_rms_m": metrics.get("estimation_error_rms_m")}


def bench_scaling(sizes: tuple[int, ...] = SIZES, sim_s: float = 10.0) -> dict[str, Any]:
    """One row per swarm size; see the module docstring."""
    from swarmtrack.bench import machine

    return {"sim_s": sim_s, "rows": [_one(count, sim_s) for count in sizes], **machine()}
