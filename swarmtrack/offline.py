"""The offline closed loop: truth, estimation, formation and control in one process.

Seeded and deterministic: truth (target route, UAV dynamics with input noise, navigation
error, radar with HFOV and range gating) comes from :mod:`vehicle_sim.truth`, decisions from
:class:`gcs.pipeline.TrackingPipeline`. The time series is written as compressed NumPy arrays.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from gcs.metrics import compute_metrics
from gcs.outcome import mission_outcome
from gcs.phases import PHASE_CODES
from gcs.pipeline import TrackingPipeline
from gcs.records.recording import Recording
from planner.config import Scenario
from planner.target_ukf import RadarObservation
from vehicle_sim.truth import (
    NavigationError,
    TargetTruth,
    UavStreams,
    UavTruth,
    initial_uav_states,
    sample_radar,
    target_rng,
)


def simulate(scenario: Scenario, controller: str | None = None, duration_s: float | None = None,
             seed: int | None = None, progress: Callable[[float], None] | None = None,
             pipeline: TrackingPipeline | None = None) -> tuple[dict[str, Any], Recording]:
    """Run the scenario; returns ``(metrics, recording)``. A ``pipeline`` may be passed in
    (e.g. one that logs its control problems)."""
    seed = scenario.scenario.seed if seed is None else seed
    dt = scenario.scenario.dt_s
    steps = int(round((duration_s or scenario.scenario.duration_s) / dt))
    # one stream per entity (vehicle_sim.truth.rng_for): a change in the loop's decisions changes
    # no target motion or navigation error, so runs of two versions compare like for like
    target = TargetTruth(scenario.target, target_rng(seed))
    starts = initial_uav_states(scenario)
    streams = [UavStreams.of(seed, i) for i in range(len(starts))]
    uavs = [UavTruth(s0, scenario.airframe, st.process)
            for s0, st in zip(starts, streams, strict=True)]
    navs = [NavigationError(scenario.navigation, st.navigation) for st in streams]
    radar_rngs = [st.radar for st in streams]
    pipeline = pipeline or TrackingPipeline(scenario, controller)
    nav_cov = pipeline.nav_cov
    commands = {i: np.array([u.initial_speed_mps, 0.0, 0.0]) for i, u in enumerate(scenario.uavs)}
    rec = Recording()
    count = len(uavs)
    wall0 = time.perf_counter()
    for k in range(steps):
        t = (k + 1) * dt
        target.step(dt)
        for i, u in enumerate(uavs):
            u.step(commands[i], dt)
            navs[i].step(dt)
        est = [u.state + n.error for u, n in zip(uavs, navs, strict=True)]
        obs, vis = [], []
        for i, u in enumerate(uavs):
            z = sample_radar(u.state, target.xy_m, scenario.radar, radar_rngs[i])
            if any(a <= t <= b for a, b in scenario.radar.outages_s):
                z = None  # the emulators' outage (vehicle_sim.world), drawn all the same
            vis.append(z is not None)
            if z is not None:
                obs.append(RadarObservation(z, est[i], nav_cov, i))
        out = pipeline.step(t, obs, {i: (est[i], nav_cov) for i in range(count)}, dt,
                            {i: u.speed_mps for i, u in enumerate(uavs)})
        commands.update(out.commands)
        nan5 = np.full(5, np.nan)
        rec.t_s.append(t)
        rec.target_true.append(target.as_tracker_state())
        rec.target_est.append(out.target_mean if out.target_mean is not None else nan5)
        rec.target_cov.append(out.target_cov if out.target_cov is not None
                              else np.full((5, 5), np.nan))
        rec.uav_true.append(np.stack([u.state for u in uavs]))
        rec.uav_est.append(np.stack(est))
        rec.reference.append(np.stack([out.references.get(i, nan5) for i in range(count)]))
        rec.inputs.append(np.stack([commands[i] for i in range(count)]))
        rec.visible.append(vis)
        rec.solve_ms.append([out.solve_time_s.get(i, np.nan) * 1e3 for i in range(count)])
        rec.formation.append(out.formation_row)
        rec.phase.append(PHASE_CODES[out.phase])
        if progress is not None:
            progress(t)
    metrics = compute_metrics(rec.arrays(), scenario)
    metrics["outcome"] = mission_outcome(metrics, "duration", scenario)
    metrics["wall_time_s"] = round(time.perf_counter() - wall0, 3)
    metrics["controller"] = pipeline.controller_name
    metrics["envelope_interventions"] = pipeline.envelope_interventions
    metrics["geofence_clamps"] = pipeline.geofence_clamps
    metrics["geofence_hold_s"] = round(pipeline.fence_hold_s, 3)
    metrics["separation_interventions"] = pipeline.separation_interventions
    metrics["obstacle_interventions"] = pipeline.obstacle_interventions
    metrics["slot_reassignments"] = pipeline.slot_reassignments
    metrics["stacked_swarms"] = pipeline.stacked_swarms
    metrics["seed"] = seed
    return metrics, rec
