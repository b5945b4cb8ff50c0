"""The swarms of ``swarmtrack bench e2e``: valid scenarios whose formation is feasible."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from api.bench_e2e import SWARM_SIZES, swarm_scenario_text
from planner.config import Scenario
from planner.formation import FormationOptimizer


@pytest.mark.parametrize("count", SWARM_SIZES)
def test_swarm_formation_is_feasible(count: int) -> None:
    sc = Scenario.model_validate(tomllib.loads(swarm_scenario_text(count)))
    assert len(sc.uavs) == count
    opt = FormationOptimizer(sc.formation, sc.radar, sc.control.horizon, sc.control.dt_s,
                             sc.obstacles)
    alt = np.array([u.initial_position_m[2] for u in sc.uavs])
    target = np.array([0.0, 0.0, 0.0, 20.0, 0.0])
    for _ in range(30):  # the formation converges from the initial arc to the optimum
        res = opt.solve(target, alt)
        assert res.feasible, res.violations
        target = target + np.array([2.0, 0.0, 0.0, 0.0, 0.0])
    gap = 2 * res.range_m * np.sin(res.alpha_rad / max(count - 1, 1))
    assert count == 1 or gap >= sc.formation.separation_min_m - 1e-6
    if count == 3:  # the paper's swarm keeps the paper's separation
        assert sc.formation.separation_min_m == 15.0
