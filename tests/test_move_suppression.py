"""Move suppression (the stage inputs held towards the last command) and the command
smoothness figures, against closed forms and the compiled cost."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

from gcs.command_smoothness import REVERSAL_BAND_RADPS, CommandSmoothness
from planner.cilqg import CILQG
from planner.tracking_problem import TrackingProblem, obstacle_array
from tests.support.cilqg_cases import tracking_instance

pytestmark = pytest.mark.unit


def _with_change_weights(problem: TrackingProblem, speed: float, pitch_rate: float,
                         yaw_rate: float) -> TrackingProblem:
    control = problem.control.model_copy(update={
        "weight_speed_change": speed, "weight_pitch_rate_change": pitch_rate,
        "weight_yaw_rate_change": yaw_rate})
    return dataclasses.replace(problem, control=control)


def test_the_folded_reference_is_the_two_term_cost_up_to_a_constant(
        problem: TrackingProblem) -> None:
    """``(u − ū)ᵀW_u(u − ū) + (u − u₋₁)ᵀW_Δ(u − u₋₁)`` and the compiled cost with ``ũ`` and
    ``W_u + W_Δ`` differ by the same number for every input sequence."""
    plain = _with_change_weights(problem, 0.0, 0.0, 0.0)
    held = _with_change_weights(problem, 2.0, 40.0, 300.0)
    np.testing.assert_allclose(held.weights[1], plain.weights[1] + [2.0, 40.0, 300.0])
    b0, b_ref, u_ff = tracking_instance(problem, np.array([2.0, -1.0, 0.5, 0.0, 0.05]))
    last = u_ff[0] + np.array([1.5, 0.01, -0.08])
    u_tilde = held.input_reference(u_ff, last)
    obs = obstacle_array([], b0[:2])
    beliefs = plain.rollout(b0, u_ff)
    rng = np.random.default_rng(7)
    gaps = []
    for _ in range(5):
        u = u_ff + rng.normal(0.0, [1.0, 0.01, 0.05], u_ff.shape)
        two_terms = (plain.cost(beliefs, u, b_ref, u_ff, obs)[0]
                     + float(np.sum(held.change_weights * (u - last) ** 2)))
        folded = held.cost(beliefs, u, b_ref, u_tilde, obs)[0]
        gaps.append(folded - two_terms)
    # the terminal barrier reads the reference input too: ũ against ū moves it, by a constant
    assert np.ptp(gaps) < 1e-8 * max(1.0, abs(gaps[0]))


def test_without_a_last_command_or_a_weight_the_reference_is_the_feedforward(
        problem: TrackingProblem) -> None:
    _, _, u_ff = tracking_instance(problem, np.zeros(5))
    held = _with_change_weights(problem, 0.0, 0.0, 300.0)
    np.testing.assert_array_equal(held.input_reference(u_ff, None), u_ff)
    np.testing.assert_array_equal(held.input_reference(u_ff, np.full(3, np.nan)), u_ff)
    got = held.input_reference(u_ff, u_ff[0] + 1.0)
    np.testing.assert_array_equal(got[:, :2], u_ff[:, :2])  # no weight on speed, pitch rate
    w_u = problem.control.weight_yaw_rate
    np.testing.assert_allclose(got[:, 2], (w_u * u_ff[:, 2] + 300.0 * (u_ff[0, 2] + 1.0))
                               / (w_u + 300.0))


def test_a_heavier_change_weight_keeps_the_first_command_nearer_the_last(
        problem: TrackingProblem) -> None:
    """The solver, not only the cost: after a yaw-rate command 0.1 rad/s off the feedforward,
    the next first input stays nearer it the heavier ``W_Δ`` is."""
    b0, b_ref, u_ff = tracking_instance(problem, np.array([2.0, -1.0, 0.5, 0.0, 0.05]))
    obs = obstacle_array([], b0[:2])
    last = u_ff[0] + np.array([0.0, 0.0, 0.1])
    distances = []
    for weight in (0.0, 300.0, 3000.0):
        p = _with_change_weights(problem, 0.0, 0.0, weight)
        res = CILQG(p).solve(b0, b_ref, p.input_reference(u_ff, last), obs)
        assert res.converged and not res.fallback
        distances.append(abs(res.inputs[0, 2] - last[2]))
    assert distances[0] > distances[1] > distances[2]


def test_command_figures_of_an_alternating_yaw_rate() -> None:
    """One UAV alternating ±0.1 rad/s at constant speed; a second with small yaw noise inside
    the band and a hole; a third that never had a command."""
    dt = 0.1
    t = 11
    u = np.full((t, 3, 3), np.nan)
    u[:, 0] = [20.0, 0.0, 0.0]
    u[:, 0, 2] = 0.1 * (-1.0) ** np.arange(t)
    u[:, 1] = [20.0, 0.0, 0.0]
    u[:, 1, 0] += np.arange(t) * 0.5  # speed up 0.5 m/s a step
    u[:, 1, 2] = 0.5 * REVERSAL_BAND_RADPS * (-1.0) ** np.arange(t)
    u[5, 1] = np.nan
    got = CommandSmoothness().fold(u).figures(dt)
    for cut in (1, 5, 6, 10):  # any folds give the same
        assert CommandSmoothness().fold(u[:cut]).fold(u[cut:]).figures(dt) == pytest.approx(got)
    assert got["yaw_rate_reversals_per_s"] == pytest.approx(round(10 / (21 * dt), 3))
    assert got["yaw_rate_command_rms_radps"] == pytest.approx(
        round(float(np.sqrt((11 * 0.1**2 + 10 * 0.01**2) / 21)), 4))
    # steps: UAV 0 ten of 0.2; UAV 1 eight (two touch the hole) of 0.02
    assert got["yaw_rate_command_step_rms_radps"] == pytest.approx(
        round(float(np.sqrt((10 * 0.2**2 + 8 * 0.02**2) / 18)), 4))
    assert got["speed_command_step_rms_mps"] == pytest.approx(
        round(float(np.sqrt(8 * 0.5**2 / 18)), 4))


def test_command_figures_without_commands_are_none() -> None:
    got = CommandSmoothness().fold(np.full((1, 3, 3), 0.0)).figures(0.1)
    assert set(got.values()) == {None}


def _held(scenario: Any) -> Any:
    """The scenario with the yaw rate's move suppression on (off by default)."""
    control = scenario.control.model_copy(update={"weight_yaw_rate_change": 300.0})
    return scenario.model_copy(update={"control": control})


def test_move_suppression_is_off_by_default(problem: TrackingProblem) -> None:
    """The shipped figures are measured without it (docs/control.md#move-suppression): the
    shipped problem is the one without it."""
    assert not np.any(problem.change_weights)
    assert problem.without_move_suppression() is problem


@pytest.mark.parametrize(("name", "abeam"), [("paper", True), ("stress/parked", False)])
def test_abeam_flight_holds_the_commands_and_orbits_do_not(name: str, abeam: bool) -> None:
    """The pipeline solves abeam steps with the scenario's ``W_Δ`` and orbits (a parked
    target's, from its first steps) with none: held, the orbit's radius corrections came late and
    the parked target's estimation RMS rose from 1.43–1.62 m to 1.91–2.38 m on seeds 1, 4, 6."""
    from gcs.pipeline import TrackingPipeline
    from planner.config import load_scenario, resolve_scenario_path
    from swarmtrack.offline import simulate

    s = _held(load_scenario(resolve_scenario_path(name)))
    pipeline = TrackingPipeline(s)
    pipeline.solve_log = []
    simulate(s, duration_s=15.0, pipeline=pipeline)
    assert pipeline.problem.change_weights[2] == s.control.weight_yaw_rate_change > 0
    assert not np.any(pipeline.free_problem.change_weights)
    if abeam:
        assert pipeline.orbit is None and len(pipeline.solve_log) > 300
        assert pipeline._free_solver is None  # never needed
    else:
        # a few abeam steps before the track's speed asks for the orbit
        assert pipeline.orbit is not None and len(pipeline.solve_log) <= 3 * 10
        assert pipeline._free_solver is not None
        assert pipeline._free_solver.problem is pipeline.free_problem


def test_the_station_start_builds_the_orbit_solver_too() -> None:
    """:meth:`TrackingPipeline.prepare` (the station's start) builds and maps the solver
    without move suppression, so the first orbit or sweep step does not spend the 0.7 s its
    functions take to build."""
    from gcs.pipeline import TrackingPipeline
    from planner.config import load_scenario, resolve_scenario_path

    pipeline = TrackingPipeline(_held(load_scenario(resolve_scenario_path("paper"))))
    assert pipeline._free_solver is None
    pipeline.prepare(3)
    free = pipeline._free_solver
    assert isinstance(free, CILQG) and free.problem is pipeline.free_problem
    assert set(free._mapped) == {1, 2, 3}
    assert "stage_functions" in vars(pipeline.free_problem)  # built, not pending
