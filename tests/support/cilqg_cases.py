"""Cases for the CILQG tests: the paper's tracking problem and a tracking instance near its
reference (a three-UAV formation behind a target at 20 m/s)."""

from __future__ import annotations

import numpy as np

from planner.config import load_scenario
from planner.formation import predict_track, reference_inputs, reference_states
from planner.models import navigation_covariance
from planner.tracking_problem import TrackingProblem
from planner.uav_belief import pack_belief, steady_state_covariance
from planner.unscented import SigmaWeights

ALT = np.array([300.0, 301.0, 302.0])


def paper_problem() -> TrackingProblem:
    """The tracking problem of ``scenarios/paper.toml``."""
    s = load_scenario("scenarios/paper.toml")
    a = s.airframe
    icov = np.diag([a.speed_noise_mps**2, a.pitch_rate_noise_radps**2, a.yaw_rate_noise_radps**2])
    return TrackingProblem(s.control, a, icov, navigation_covariance(s.navigation))


def tracking_instance(problem: TrackingProblem, offset: np.ndarray):  # type: ignore[no-untyped-def]
    pref = steady_state_covariance(np.array([20.0, 0.0, 0.0]), 0.1, problem.input_cov,
                                   problem.nav_cov, SigmaWeights.merwe(5))
    track = predict_track(np.array([0.0, 0.0, 0.0, 20.0, 0.02]), 0.1, problem.horizon)
    b_ref = np.array([pack_belief(reference_states(t, 0.49, 100.0, 0.0, ALT)[0], pref)
                      for t in track])
    u_ref = np.array([reference_inputs(t, 0.49, 100.0, 0.0, 3)[0] for t in track[:-1]])
    b0 = b_ref[0].copy()
    b0[:5] += offset
    b0[5:] = pack_belief(np.zeros(5), problem.nav_cov)[5:]
    return b0, b_ref, u_ref
