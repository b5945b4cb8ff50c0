"""Leaving the standoff orbit when the target speeds up (issue 16). The step that leaves it
cleared the formation frame for the next step's fit and then read it for its own obstacle
frame: every orbit exit raised IndexError (found by seeded 3 m/s track starts whose first
speed estimate put the swarm in orbit for a few steps). A target that drives at 6 m/s, then
accelerates to 21 m/s: the swarm orbits, returns to the abeam formation, and tracks on."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.pipeline import TrackingPipeline
from planner.config import load_scenario
from swarmtrack.offline import simulate
from tests.support.orbiting import watch_orbiting

pytestmark = pytest.mark.slow

BASE = load_scenario("scenarios/paper.toml")


def test_the_swarm_leaves_its_orbit_when_the_target_speeds_up() -> None:
    route = [{"duration_s": 30.0, "accel_mps2": 0.0, "turn_rate_radps": 0.0},
             {"duration_s": 10.0, "accel_mps2": 1.5, "turn_rate_radps": 0.0},
             {"duration_s": 30.0, "accel_mps2": 0.0, "turn_rate_radps": 0.0}]
    target = type(BASE.target).model_validate(
        {**BASE.target.model_dump(), "initial_speed_mps": 6.0, "route": route})
    sc = BASE.model_copy(update={
        "scenario": BASE.scenario.model_copy(update={"duration_s": 70.0}), "target": target})
    pipeline = TrackingPipeline(sc, "cilqg")
    walks: list[tuple[bool, float]] = []

    def walk(orbits: bool) -> None:
        if pipeline.ukf is not None:
            walks.append((orbits, pipeline.ukf.tracker.accel_std_mps2))

    orbiting = watch_orbiting(pipeline, walk)
    metrics, rec = simulate(sc, seed=3, pipeline=pipeline)
    seen = np.array(orbiting)
    assert seen[:200].any(), "the slow target was not orbited"
    assert not seen[-100:].any(), "the swarm still orbits a 21 m/s target"
    # the filter's speed walk is the mode's: the standoff one in the orbit, else the abeam one
    tr = sc.tracker
    assert {w for o, w in walks if o} == {tr.standoff_accel_std_mps2}
    assert {w for o, w in walks if not o} == {tr.accel_std_mps2}
    a = rec.arrays()
    late = a["t_s"] > 60.0
    err = np.hypot(*(a["target_est"][late, :2] - a["target_true"][late, :2]).T)
    assert np.all(np.isfinite(err)) and float(np.sqrt(np.mean(err**2))) < 5.0, err.max()


def test_an_orbit_beyond_the_link_about_a_12_mps_target_is_left() -> None:
    """stress slow_12, seed 7: the 12 m/s target's estimate stayed under the entry margin
    (11 m/s) for 0.5 s just after the track's start, and the swarm then orbited it for the
    whole run, 196 of 200 s on an orbit wider than the link (reported infeasible; the
    estimate 11–13 m/s, inside the hysteresis band). An orbit that breaks a constraint is
    left from 11.5 m/s (planner/standoff.py: INFEASIBLE_EXIT_MARGIN_MPS)."""
    sc = load_scenario("scenarios/stress/slow_12.toml")
    pipeline = TrackingPipeline(sc, "cilqg")
    orbiting = watch_orbiting(pipeline)
    metrics, _ = simulate(sc, seed=7, duration_s=60.0, pipeline=pipeline)
    seen = np.array(orbiting)
    assert seen[:100].any(), "the start no longer orbits: this test lost its case"
    assert not seen[-300:].any(), "the swarm still orbits a 12 m/s target beyond the link"
    assert metrics["formation_infeasible_s"] <= 10.0, metrics
    assert metrics["separation_breaches"] == 0 and metrics["lost_events"] == 0, metrics
    assert metrics["estimation_error_rms_m"] <= 2.0, metrics
