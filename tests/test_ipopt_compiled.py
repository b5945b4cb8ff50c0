"""The IPOPT baseline with its NLP compiled (the best IPOPT `bench control` compares CILQG
with) iterates exactly as the interpreted one: the same solutions, to round-off."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from planner.ipopt_baseline import IpoptTracker
from planner.tracking_problem import TrackingProblem, obstacle_array
from tests.support.cilqg_cases import tracking_instance

pytestmark = pytest.mark.slow  # the first build of the NLP's C takes about two minutes


def test_the_compiled_nlp_gives_the_interpreted_solutions(problem: TrackingProblem) -> None:
    if shutil.which("gcc") is None and shutil.which("cc") is None:
        pytest.skip("no C compiler: the baseline stays interpreted")
    interpreted, compiled = IpoptTracker(problem), IpoptTracker(problem, compiled=True)
    assert compiled.compiled and not interpreted.compiled
    rng = np.random.default_rng(5)
    for i in range(4):
        b0, b_ref, u_ref = tracking_instance(problem, rng.normal(size=5) * [2.0, 2.0, 1.0, 0.02,
                                                                             0.05])
        obs = obstacle_array([(b0[0] + 6.0, b0[1] + 17.0, 10.0)] if i % 2 else [], b0[:2])
        a, b = interpreted.solve(b0, b_ref, u_ref, obs), compiled.solve(b0, b_ref, u_ref, obs)
        assert a.converged and b.converged
        assert a.iterations == b.iterations
        np.testing.assert_allclose(b.inputs, a.inputs, rtol=1e-8, atol=1e-10)
        assert b.cost == pytest.approx(a.cost, rel=1e-10)
