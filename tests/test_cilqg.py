"""The shared tracking problem and CILQG: symbolic vs numpy dynamics, derivatives vs finite
differences, convergence, safe fallback, and a short deterministic closed loop."""

from __future__ import annotations

import numpy as np
import pytest

from planner.backward_pass import keep_in_box
from planner.cilqg import CILQG
from planner.config import load_scenario
from planner.models import navigation_covariance
from planner.tracking_problem import TrackingProblem, obstacle_array
from planner.uav_belief import belief_step, pack_belief
from planner.unscented import SigmaWeights
from tests.support.cilqg_cases import assert_position_gradient, tracking_instance

pytestmark = pytest.mark.unit


def _belief(problem: TrackingProblem) -> np.ndarray:
    return pack_belief(np.array([3.0, -2.0, 301.0, 0.05, 0.4]), problem.nav_cov * 0.6)


def test_symbolic_dynamics_equal_the_numpy_unscented_prediction(problem: TrackingProblem) -> None:
    b, u = _belief(problem), np.array([21.0, 0.02, -0.05])
    expect = belief_step(b, u, problem.dt_s, problem.input_cov, problem.nav_cov,
                         SigmaWeights.merwe(5))
    got = np.asarray(problem.functions["dynamics"](b, u)).ravel()
    np.testing.assert_allclose(got, expect, atol=1e-12)


def test_jacobians_match_finite_differences(problem: TrackingProblem) -> None:
    b, u = _belief(problem), np.array([21.0, 0.02, -0.05])
    lin = problem.horizon_functions["linearise"]
    n = problem.horizon
    _, a_all, b_all = lin(np.tile(b, (n, 1)).T, np.tile(u, (n, 1)).T)
    a, bm = np.asarray(a_all)[:, :20], np.asarray(b_all)[:, :3]
    w = SigmaWeights.merwe(5)

    def f(bb: np.ndarray, uu: np.ndarray) -> np.ndarray:
        return belief_step(bb, uu, problem.dt_s, problem.input_cov, problem.nav_cov, w)

    for k in range(20):
        e = np.zeros(20)
        e[k] = 1e-6 * max(1.0, abs(b[k]))
        fd = (f(b + e, u) - f(b - e, u)) / (2 * e[k])
        np.testing.assert_allclose(a[:, k], fd, rtol=1e-4, atol=1e-6)
    for k in range(3):
        e = np.zeros(3)
        e[k] = 1e-6
        fd = (f(b, u + e) - f(b, u - e)) / (2e-6)
        np.testing.assert_allclose(bm[:, k], fd, rtol=1e-4, atol=1e-6)


def test_cilqg_reduces_the_cost_and_converges(problem: TrackingProblem) -> None:
    b0, b_ref, u_ref = tracking_instance(problem, np.array([2.0, -1.0, 0.5, 0.0, 0.05]))
    obs = obstacle_array([], b0[:2])
    solver = CILQG(problem)
    res = solver.solve(b0, b_ref, u_ref, obs)
    baseline, _ = problem.cost(problem.rollout(b0, u_ref), u_ref, b_ref, u_ref, obs)
    assert res.converged and not res.fallback
    assert res.cost < baseline
    assert np.all(np.isfinite(res.inputs))
    lo, hi = problem.input_bounds
    assert np.all(res.inputs >= lo - 1e-6) and np.all(res.inputs <= hi + 1e-6)
    warm = solver.solve(b0, b_ref, u_ref, obs, warm_start=res.inputs)
    assert warm.iterations <= res.iterations and warm.cost <= res.cost + 1e-6


def _model(k: np.ndarray, quu: np.ndarray, qu: np.ndarray) -> np.ndarray:
    return np.einsum("mi,mi->m", k, qu) + 0.5 * np.einsum("mi,mij,mj->m", k, quu, k)


def test_keep_in_box_clamps_and_resolves_the_free_inputs() -> None:
    """Closed form, bounds ±0.5 and slack 1: a passing input goes to its bound, or stays if
    it is already past it; the free ones are the model's minimiser with it fixed; its row of
    ``K`` is zero; every kept step lowers the model; a step inside the trigger box is left
    as it came."""
    rng = np.random.default_rng(4)
    root = rng.normal(size=(3, 3, 3))
    quu = 0.04 * root @ root.transpose(0, 2, 1) + np.eye(3)
    qu = rng.normal(size=(3, 3)) * 0.1
    qu[0, 0], qu[2, 1] = -5.0, 5.0  # UAV 0's input 0 asked up by ~5, UAV 2's input 1 down
    qux = rng.normal(size=(3, 3, 20))
    k0 = -np.linalg.solve(quu, qu[..., None])[..., 0]
    g0 = -np.linalg.solve(quu, qux)
    lo, hi, slack = -np.full(3, 0.5), np.full(3, 0.5), np.full(3, 1.0)
    u_nom = np.zeros((3, 3))
    u_nom[2, 1] = -0.7  # already past its bound
    target = u_nom + k0
    assert target[0, 0] > 1.5 and target[2, 1] < -1.5
    assert np.all(np.abs(target[1]) < 1.5)  # UAV 1 stays inside the trigger box
    k, gain = keep_in_box(k0, g0, quu, qu, qux, u_nom, lo, hi, slack)
    np.testing.assert_array_equal(k[1], k0[1])
    np.testing.assert_array_equal(gain[1], g0[1])
    assert u_nom[0, 0] + k[0, 0] == pytest.approx(0.5)  # to its bound
    assert k[2, 1] == 0.0  # past its bound already: stays
    for m, c in ((0, 0), (2, 1)):
        f = [i for i in range(3) if i != c]
        h = quu[m]
        free = -np.linalg.solve(h[np.ix_(f, f)], qu[m, f] + h[f, c] * k[m, c])
        np.testing.assert_allclose(k[m, f], free, rtol=1e-10)
        np.testing.assert_array_equal(gain[m, c], 0.0)
        np.testing.assert_allclose(gain[m, f], -np.linalg.solve(h[np.ix_(f, f)], qux[m, f]),
                                   rtol=1e-10)
    assert np.all(_model(k, quu, qu) <= 0.0)


def test_keep_in_box_falls_back_to_a_scaled_newton_step_when_the_kept_one_rises() -> None:
    """Inputs coupled so that fixing one at its bound makes the best free step raise the
    model: the Newton step scaled into the trigger box is taken, with its gain."""
    quu = np.array([[[1.0, 0.9, 0.0], [0.9, 1.0, 0.0], [0.0, 0.0, 1.0]]])
    qu = np.array([[-1.0, -0.5, 0.0]])  # Newton step [2.89, -2.11, 0]: input 1 uphill alone
    k0 = -np.linalg.solve(quu, qu[..., None])[..., 0]
    g0 = np.ones((1, 3, 20))
    u_nom = np.array([[0.6, 0.0, 0.0]])  # input 0 already past its bound 0.5: it stays
    kept_alone = np.array([[0.0, -0.5, 0.0]])  # input 1 to its bound: the model rises
    assert _model(kept_alone, quu, qu)[0] > 0.0
    k, gain = keep_in_box(k0, g0, quu, qu, np.zeros((1, 3, 20)), u_nom, -np.full(3, 0.5),
                          np.full(3, 0.5), np.full(3, 1.0))
    assert _model(k, quu, qu)[0] <= 0.0
    scale = (1.5 - 0.6) / k0[0, 0]  # input 0 reaches the trigger box first
    np.testing.assert_allclose(k[0], scale * k0[0], rtol=1e-12)
    np.testing.assert_array_equal(gain, g0)


def test_saturated_solves_converge_and_fly_no_worse() -> None:
    """40 UAVs 15 m, 3 m and 0.4 rad (σ) off their references. Kept in the box, every solve
    converges, in 5 iterations on average (without the box: 17, and 17 of 40 stop unconverged
    at 20). An input whose Newton target stays far past its bound ends at the bound, where the
    flown command is clipped anyway: the flown (clipped) inputs cost at most 0.6 % more than
    the unkept solver's, and less on the median (measured: +0.53 % worst, −0.02 % median, up
    to −29 %)."""
    s = load_scenario("scenarios/paper.toml")
    a = s.airframe
    icov = np.diag([a.speed_noise_mps**2, a.pitch_rate_noise_radps**2,
                    a.yaw_rate_noise_radps**2])
    prob = TrackingProblem(s.control, a, icov, navigation_covariance(s.navigation))
    lo, hi = prob.input_bounds
    boxed, unboxed = CILQG(prob), CILQG(prob, box_trigger=np.inf)
    rng = np.random.default_rng(123)
    iters, flown = [], []
    for _ in range(40):
        b0, b_ref, u_ref = tracking_instance(prob, rng.normal(0.0, [15.0, 15.0, 3.0, 0.05, 0.4]))
        obs = obstacle_array([], b0[:2])
        pair = boxed.solve(b0, b_ref, u_ref, obs), unboxed.solve(b0, b_ref, u_ref, obs)
        assert pair[0].converged
        iters.append([r.iterations for r in pair])
        costs = []
        for r in pair:
            u = np.clip(r.inputs, lo, hi)
            costs.append(prob.cost(prob.rollout(b0, u), u, b_ref, u_ref, obs)[0])
        flown.append(costs[0] / costs[1])
    mean_iters = np.mean(iters, axis=0)
    assert mean_iters[0] <= 6.0 and mean_iters[1] >= 2 * mean_iters[0]
    assert max(flown) <= 1.006 and np.median(flown) <= 1.0


@pytest.mark.parametrize("offset", [[0.0, 15.0, 0.0, 0.0, -0.17], [10.0, -10.0, 0.0, 0.0, 0.17],
                                    [0.0, 0.0, 0.0, 0.0, 0.3], [5.0, 5.0, 2.0, 0.05, -0.2]])
def test_saturated_solve_converges_in_few_iterations(problem: TrackingProblem,
                                                     offset: list[float]) -> None:
    """The track-start cases of a 24-UAV swarm in real time (15 m and 0.17 rad off): kept in
    the box the solve converges in 4–10 iterations; without, it takes 10–20 (two of these
    never converge). Without move suppression, whose heavier input weight (yaw rate 50 + 300)
    makes these solves gentler (one of them converges unboxed in 8)."""
    problem = problem.without_move_suppression()
    b0, b_ref, u_ref = tracking_instance(problem, np.array(offset))
    obs = obstacle_array([], b0[:2])
    boxed = CILQG(problem).solve(b0, b_ref, u_ref, obs)
    unboxed = CILQG(problem, box_trigger=np.inf).solve(b0, b_ref, u_ref, obs)
    assert boxed.converged and boxed.iterations <= 10
    assert unboxed.iterations >= 10 and boxed.iterations < unboxed.iterations


def test_obstacle_barrier_keeps_the_belief_clear(problem: TrackingProblem) -> None:
    b0, b_ref, u_ref = tracking_instance(problem, np.zeros(5))
    # an obstacle whose edge is 2 m beyond the UAV's path
    x, y = b0[0] + 6.0, b0[1] + 17.0
    obs = obstacle_array([(x, y, 10.0)], b0[:2])
    res = CILQG(problem).solve(b0, b_ref, u_ref, obs)
    d = np.hypot(res.beliefs[:, 0] - x, res.beliefs[:, 1] - y)
    free = CILQG(problem).solve(b0, b_ref, u_ref, obstacle_array([], b0[:2]))
    d_free = np.hypot(free.beliefs[:, 0] - x, free.beliefs[:, 1] - y)
    assert np.min(d) > np.min(d_free)


def _alongside(problem: TrackingProblem, b_ref: np.ndarray, side_m: float) -> np.ndarray:
    """Neighbour slots: one UAV flying the reference ``side_m`` to its left, 20 m kept."""
    from planner.tracking_problem import no_neighbours

    nbr = no_neighbours(problem.horizon + 1)
    nbr[:, 0, :3] = b_ref[:, :3] + np.array([0.0, side_m, 0.0])
    nbr[:, 0, 3] = 20.0
    return nbr


def test_the_separation_barrier_matches_finite_differences(problem: TrackingProblem) -> None:
    """The stage cost's gradient and the constraint row with a neighbour 17 m off (inside)."""
    b0, b_ref, u_ref = tracking_instance(problem, np.array([1.0, -0.5, 0.3, 0.01, 0.02]))
    nbr = _alongside(problem, b_ref, 17.0)
    obs = obstacle_array([], b0[:2])
    u = u_ref[0]
    assert_position_gradient(problem, b0, b_ref, u, obs, nbr[0])
    rows = np.asarray(problem.functions["constraints"](b0, u, obs, nbr[0])).ravel()
    gap = float(np.linalg.norm(b0[:3] - nbr[0, 0, :3]))
    assert rows[-3] == pytest.approx(20.0 - gap, abs=1e-6)  # d − ‖p − q‖, the first slot
    assert rows[-2] < -1e6 and rows[-1] < -1e6  # unused slots: far away


def test_the_separation_barrier_steers_away_from_a_neighbour(problem: TrackingProblem,
                                                           ipopt) -> None:  # type: ignore[no-untyped-def]
    """A UAV flying its reference with another 17 m to its left: both solvers of the one
    problem turn it right, and the predicted gap grows; 40 m off, nothing changes."""
    b0, b_ref, u_ref = tracking_instance(problem, np.zeros(5))
    obs = obstacle_array([], b0[:2])
    near = _alongside(problem, b_ref, 17.0)
    free = CILQG(problem).solve(b0, b_ref, u_ref, obs)
    for res in (CILQG(problem).solve(b0, b_ref, u_ref, obs, None, near),
                ipopt.solve(b0, b_ref, u_ref, obs, None, near)):
        assert res.inputs[0, 2] < free.inputs[0, 2] - 1e-3  # yaw rate: to the right
        gap = np.linalg.norm(res.beliefs[:, :3] - near[:, 0, :3], axis=1)
        gap_free = np.linalg.norm(free.beliefs[:, :3] - near[:, 0, :3], axis=1)
        assert gap[-1] > gap_free[-1]
    far = CILQG(problem).solve(b0, b_ref, u_ref, obs, None, _alongside(problem, b_ref, 40.0))
    np.testing.assert_allclose(far.inputs, free.inputs, rtol=0.0, atol=1e-12)


def test_failed_solve_falls_back_to_finite_inputs(problem: TrackingProblem) -> None:
    b0, b_ref, u_ref = tracking_instance(problem, np.zeros(5))
    b0[0] = np.nan
    res = CILQG(problem).solve(b0, b_ref, u_ref, obstacle_array([], np.zeros(2)))
    assert res.fallback and not res.converged and res.message
    assert np.all(np.isfinite(res.inputs))


def test_offline_closed_loop_is_deterministic() -> None:
    from swarmtrack.offline import simulate

    s = load_scenario("scenarios/paper.toml")
    m1, r1 = simulate(s, duration_s=8.0, seed=3)
    m2, r2 = simulate(s, duration_s=8.0, seed=3)
    a1, a2 = r1.arrays(), r2.arrays()
    for key in ("target_true", "uav_true", "inputs"):
        np.testing.assert_array_equal(a1[key], a2[key])
    assert m1["estimation_error_rms_m"] == m2["estimation_error_rms_m"]
    assert m1["collisions"] == 0 and m1["steps"] == 80


@pytest.fixture(scope="module")
def ipopt(problem: TrackingProblem):  # type: ignore[no-untyped-def]
    from planner.ipopt_baseline import IpoptTracker

    return IpoptTracker(problem)


@pytest.mark.parametrize("seed", range(6))
def test_cilqg_reaches_the_ipopt_optimum(problem: TrackingProblem, ipopt, seed: int) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(seed)
    b0, b_ref, u_ref = tracking_instance(problem, rng.normal(size=5) * [2.0, 2.0, 1.0, 0.02, 0.05])
    obs = obstacle_array([], b0[:2])
    ours = CILQG(problem, tolerance=1e-5).solve(b0, b_ref, u_ref, obs)
    ref = ipopt.solve(b0, b_ref, u_ref, obs)
    assert ref.converged, ref.message
    # IPOPT is the optimum among inputs within their bounds; CILQG's barriers are soft (a
    # saturated yaw rate overshoots its bound by ~0.007 rad/s, which lowers its own cost a
    # little), so compare with its inputs clipped to the bounds (what the pipeline sends)
    assert ours.cost >= ref.cost * (1.0 - 5e-3) - 1e-4
    lo, hi = problem.input_bounds
    clipped = np.clip(ours.inputs, lo, hi)
    feasible_cost, _ = problem.cost(problem.rollout(b0, clipped), clipped, b_ref, u_ref, obs)
    assert feasible_cost >= ref.cost - 1e-4 * max(1.0, ref.cost)
    assert feasible_cost == pytest.approx(ref.cost, rel=2e-3, abs=1e-4)


def test_ipopt_respects_the_hard_constraints(problem: TrackingProblem, ipopt) -> None:  # type: ignore[no-untyped-def]
    b0, b_ref, u_ref = tracking_instance(problem, np.zeros(5))
    x, y = b0[0] + 6.0, b0[1] + 17.0
    obs = obstacle_array([(x, y, 10.0)], b0[:2])
    res = ipopt.solve(b0, b_ref, u_ref, obs)
    assert res.converged, res.message
    assert np.max(ipopt.constraint_values(res.beliefs, res.inputs, obs)) <= 1e-6
    lo, hi = problem.input_bounds
    assert np.all(res.inputs >= lo - 1e-9) and np.all(res.inputs <= hi + 1e-9)


def test_the_altitude_envelope_is_one_of_the_problems_constraints() -> None:
    """Issue 16: CILQG keeps the envelope as a constraint (the pitch guard stays the last
    check; references are clipped into the band before). A belief 1.5 m above the band's top
    with its references at the top: without a band CILQG eases down (pitch rate −0.11 rad/s,
    1.39 m above after the horizon), with one it descends at the pitch-rate limit (−0.21,
    1.20 m); far inside a band the barrier is nothing (the same cost)."""
    from dataclasses import replace

    from planner.cilqg import CILQG
    from tests.support.cilqg_cases import paper_problem, tracking_instance

    free = paper_problem()
    b0, b_ref, u_ref = tracking_instance(free, np.zeros(5))
    top = float(b0[2])
    b0[2] += 1.5
    obs = obstacle_array([], b0[:2])
    eased = CILQG(free).solve(b0, b_ref, u_ref, obs)
    kept = CILQG(replace(free, altitude_band_m=(top - 100.0, top))).solve(b0, b_ref, u_ref, obs)
    limit = free.airframe.pitch_rate_limit_radps
    assert kept.inputs[0, 1] < -0.9 * limit < eased.inputs[0, 1], (kept.inputs, eased.inputs)
    assert kept.beliefs[-1, 2] < eased.beliefs[-1, 2] - 0.1
    # IPOPT, the same problem, keeps the band a barrier too: hard, a start above it would be
    # an infeasible NLP (its hard rows are pitch and obstacles alone)
    from planner.ipopt_baseline import IpoptTracker

    banded_ipopt = IpoptTracker(replace(free, altitude_band_m=(top - 100.0, top)))
    res = banded_ipopt.solve(b0, b_ref, u_ref, obs)
    assert res.converged and not res.fallback, res.message
    assert banded_ipopt.constraint_values(res.beliefs, res.inputs, obs).shape == (4, 2 + 4)
    assert res.inputs[0, 1] < -0.9 * limit
    wide = replace(free, altitude_band_m=(top - 500.0, top + 500.0))
    c_free = free.cost(eased.beliefs, eased.inputs, b_ref, u_ref, obs)
    c_wide = wide.cost(eased.beliefs, eased.inputs, b_ref, u_ref, obs)
    assert c_wide == pytest.approx(c_free, rel=1e-9)
