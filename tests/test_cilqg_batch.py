"""The batched CILQG against the one-UAV solver (the reference): the same result per UAV."""

from __future__ import annotations

import numpy as np
import pytest

from planner.backward_pass import NB, NU, NZ, compiled_backward_pass, numpy_backward_pass
from planner.cilqg import CILQG
from planner.tracking_problem import TrackingProblem, no_neighbours, obstacle_array
from tests.oracles.cilqg_reference import ReferenceCILQG
from tests.support.cilqg_cases import tracking_instance

pytestmark = pytest.mark.unit


def _instances(prob: TrackingProblem, count: int, seed: int):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(seed)
    out = []
    for i in range(count):
        offset = rng.normal(0.0, [3.0, 3.0, 1.5, 0.02, 0.08])
        b0, b_ref, u_ref = tracking_instance(prob, offset)
        obs = obstacle_array([], b0[:2])
        if i % 3 == 1:  # an obstacle next to the path: the barriers are active
            obs = obstacle_array([(b0[0] + 6.0, b0[1] + 17.0 + rng.normal(), 10.0)], b0[:2])
        warm = u_ref + rng.normal(0.0, [1.0, 0.01, 0.02], u_ref.shape) if i % 2 else None
        nbr = no_neighbours(prob.horizon + 1)
        if i % 4 == 2:  # a UAV flying alongside 20–22 m off, the 20 m kept: active
            side = np.array([0.0, 21.0 + 0.5 * rng.normal(), 0.5])
            nbr[:, 0, :3] = b_ref[:, :3] + side
            nbr[:, 0, 3] = 20.0
        out.append((b0, b_ref, u_ref, obs, warm, nbr))
    return out


def _check(prob: TrackingProblem, cases) -> None:  # type: ignore[no-untyped-def]
    single = ReferenceCILQG(prob)
    cases = [c if len(c) == 6 else (*c, no_neighbours(prob.horizon + 1)) for c in cases]
    expect = [single.solve(b0, br, ur, ob, w, nb) for b0, br, ur, ob, w, nb in cases]
    warm = np.stack([w if w is not None else ur for _, _, ur, _, w, _ in cases])
    got = CILQG(prob).solve_many(
        np.stack([c[0] for c in cases]), np.stack([c[1] for c in cases]),
        np.stack([c[2] for c in cases]), np.stack([c[3] for c in cases]), warm,
        np.stack([c[5] for c in cases]))
    for e, g in zip(expect, got, strict=True):
        assert (g.iterations, g.converged, g.fallback) == (e.iterations, e.converged, e.fallback)
        np.testing.assert_allclose(g.inputs, e.inputs, rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(g.beliefs, e.beliefs, rtol=1e-7, atol=1e-9)
        assert g.cost == pytest.approx(e.cost, rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("count,seed", [(1, 0), (3, 1), (7, 2), (24, 3)])
def test_batch_equals_the_single_solver(problem: TrackingProblem, count: int, seed: int) -> None:  # noqa: F811
    _check(problem, _instances(problem, count, seed))


def test_batch_equals_the_single_solver_when_saturated(problem: TrackingProblem) -> None:  # noqa: F811
    """UAVs far off their references, some turning at their bound: the box-kept steps and
    the per-UAV line searches (each trial rolls out only the UAVs still searching)."""
    rng = np.random.default_rng(7)
    cases = []
    for i in range(6):
        offset = rng.normal(0.0, [8.0, 8.0, 2.0, 0.03, 0.2])
        b0, b_ref, u_ref = tracking_instance(problem, offset)
        cases.append((b0, b_ref, u_ref, obstacle_array([], b0[:2]), None if i % 2 else u_ref))
    _check(problem, cases)


def test_batch_falls_back_per_uav(problem: TrackingProblem) -> None:  # noqa: F811
    cases = _instances(problem, 3, 4)
    bad = cases[1][0].copy()
    bad[0] = np.nan
    cases[1] = (bad, *cases[1][1:])
    got = CILQG(problem).solve_many(
        np.stack([c[0] for c in cases]), np.stack([c[1] for c in cases]),
        np.stack([c[2] for c in cases]), np.stack([c[3] for c in cases]),
        np.stack([c[4] if c[4] is not None else c[2] for c in cases]))
    assert got[1].fallback and got[1].message and np.all(np.isfinite(got[1].inputs))
    assert not got[0].fallback and not got[2].fallback
    _check(problem, [cases[0], cases[2]])


def test_batch_runs_the_swarm_in_one_pass(problem: TrackingProblem) -> None:  # noqa: F811
    """Not a timing test: the batch makes a bounded number of CasADi calls per pass."""
    cases = _instances(problem, 12, 5)
    solver = CILQG(problem)
    calls = {"n": 0}
    make = solver._functions

    def functions(m: int):  # type: ignore[no-untyped-def]
        # every mapped set, the whole swarm's and those of the UAVs still iterating
        f = make(m)
        if not getattr(f, "counted", False):
            for name in ("forward", "lin", "stage", "term"):
                fn = getattr(f, name)

                def counted(*a, _fn=fn):  # type: ignore[no-untyped-def]
                    calls["n"] += 1
                    return _fn(*a)
                setattr(f, name, counted)
            f.counted = True
        return f
    solver._functions = functions  # type: ignore[method-assign]
    res = solver.solve_many(np.stack([c[0] for c in cases]), np.stack([c[1] for c in cases]),
                            np.stack([c[2] for c in cases]), np.stack([c[3] for c in cases]))
    passes = max(r.iterations for r in res)
    # the first rollout; per pass linearise, stage, terminal and up to 8 line-search
    # rollouts of one call each; the final costs
    assert calls["n"] <= 1 + passes * (3 + 8) + 2


def _pass_inputs(seed: int):  # type: ignore[no-untyped-def]
    """A backward pass's inputs for 6 UAVs over 4 stages: random (some steps passing their
    box), the closed-form case whose kept step raises the model (UAV 4's last stage) and a
    ``Q_uu`` that is not positive definite (UAV 5's stage 1)."""
    rng = np.random.default_rng(seed)
    m, n = 6, 4
    ab = rng.normal(0.0, 0.3, (m, n, NB, NZ)) + np.eye(NB, NZ)
    root = rng.normal(size=(m, n, NZ, NZ))
    hess = 0.05 * root @ root.transpose(0, 1, 3, 2) + np.eye(NZ)
    grads = rng.normal(0.0, 2.0, (m, n, NZ))
    grads[:, :, NB:] *= 4.0  # Newton steps of several units: some pass the box (±1.5)
    vr = rng.normal(size=(m, NB, NB))
    vxx = 0.1 * vr @ vr.transpose(0, 2, 1) + np.eye(NB)
    vx = rng.normal(size=(m, NB))
    mu = np.full(m, 1e-6)
    lo, hi, slack = -np.full(3, 0.5), np.full(3, 0.5), np.full(3, 1.0)
    u_nom = rng.uniform(-0.6, 0.6, (m, n, NU))
    vx[4], vxx[4] = 0.0, 0.0
    hess[4, n - 1, NB:, NB:] = [[1.0, 0.9, 0.0], [0.9, 1.0, 0.0], [0.0, 0.0, 1.0]]
    hess[4, n - 1, NB:, :NB] = hess[4, n - 1, :NB, NB:] = 0.0
    grads[4, n - 1, NB:] = [-1.0, -0.5, 0.0]
    u_nom[4, n - 1] = [0.6, 0.0, 0.0]
    hess[5, 1, NB:, NB:] = -1e4 * np.eye(NU)
    return ab, grads, hess, vx, vxx, mu, u_nom, lo, hi, slack


def test_the_compiled_backward_pass_equals_numpy() -> None:
    compiled = compiled_backward_pass()
    if compiled is None:
        pytest.skip("no C compiler: CILQG runs the NumPy pass")
    for seed in range(5):
        args = _pass_inputs(seed)
        ref, got = numpy_backward_pass(*args), compiled(*args)
        np.testing.assert_array_equal(got.ok, ref.ok)
        assert not got.ok[5] and got.ok[:5].all()
        ok = ref.ok
        # some random stages were box-kept: an input clamped to its bound ±0.5
        assert np.isclose(np.abs(args[6] + ref.k)[ok], 0.5, rtol=0.0, atol=1e-12).any()
        for name in ("k", "gain", "d1", "d2"):
            np.testing.assert_allclose(getattr(got, name)[ok], getattr(ref, name)[ok],
                                       rtol=1e-10, atol=1e-12, err_msg=name)
        # the rising case took the scaled Newton step: its input 0 at the trigger box
        assert args[6][4, -1, 0] + got.k[4, -1, 0] == pytest.approx(1.5)


def test_the_numpy_and_compiled_solvers_agree(problem: TrackingProblem) -> None:  # noqa: F811
    rng = np.random.default_rng(11)
    cases = _instances(problem, 6, 12)
    for i in range(4):
        b0, b_ref, u_ref = tracking_instance(problem, rng.normal(0.0, [8.0, 8.0, 2.0, 0.03, 0.2]))
        cases.append((b0, b_ref, u_ref, obstacle_array([], b0[:2]), None if i % 2 else u_ref,
                      no_neighbours(problem.horizon + 1)))
    stacked = [np.stack([c[k] for c in cases]) for k in range(4)]
    warm = np.stack([w if w is not None else ur for _, _, ur, _, w, _ in cases])
    nbr = np.stack([c[5] for c in cases])
    got = CILQG(problem).solve_many(*stacked, warm, nbr)
    ref = CILQG(problem, compiled=False).solve_many(*stacked, warm, nbr)
    for g, e in zip(got, ref, strict=True):
        assert (g.iterations, g.converged) == (e.iterations, e.converged)
        np.testing.assert_allclose(g.inputs, e.inputs, rtol=1e-9, atol=1e-11)
        assert g.cost == pytest.approx(e.cost, rel=1e-10)


def test_the_compiled_backward_pass_takes_any_memory_layout_and_refuses_wrong_shapes() -> None:
    compiled = compiled_backward_pass()
    if compiled is None:
        pytest.skip("no C compiler: CILQG runs the NumPy pass")
    args = list(_pass_inputs(1))
    ref = numpy_backward_pass(*args)
    strided = list(args)
    strided[0] = np.concatenate([args[0], args[0]], axis=3)[..., ::2][..., :NZ]  # a view
    strided[0][...] = args[0]
    strided[4] = np.asfortranarray(args[4])
    strided[6] = np.asfortranarray(args[6])
    got = compiled(*strided)
    np.testing.assert_allclose(got.k[ref.ok], ref.k[ref.ok], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(got.gain[ref.ok], ref.gain[ref.ok], rtol=1e-10, atol=1e-12)
    wrong = list(args)
    wrong[7] = np.zeros(2)
    with pytest.raises(ValueError, match="shape"):
        compiled(*wrong)
