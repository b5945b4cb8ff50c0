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


def assert_position_gradient(problem: TrackingProblem, b0: np.ndarray, b_ref: np.ndarray,
                             u: np.ndarray, obs: np.ndarray, slots: np.ndarray) -> None:
    """The stage cost's gradient in the position (where the keep-away rows act) against
    central differences, at ``b0`` with input ``u`` and the keep-away ``slots [K, 4]``."""
    import pytest

    stage = problem.functions["stage"]
    z = np.concatenate([b0, u])

    def cost(zz: np.ndarray) -> float:
        return float(stage(zz[:20], zz[20:], b_ref[0], u, obs, slots)[0])

    grad = np.asarray(stage(b0, u, b_ref[0], u, obs, slots)[1]).ravel()
    for k in (0, 1, 2):
        e = np.zeros_like(z)
        e[k] = 1e-5
        fd = (cost(z + e) - cost(z - e)) / 2e-5
        assert grad[k] == pytest.approx(fd, rel=1e-5, abs=1e-6)
