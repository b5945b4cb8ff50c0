"""The swarms of ``swarmtrack bench e2e``: valid scenarios whose formation is feasible; the
throughput is the control steps' rate, the wall time before them apart."""

from __future__ import annotations

import tomllib
from types import SimpleNamespace

import numpy as np
import pytest

from planner.config import Scenario
from planner.formation import FormationOptimizer
from swarmtrack.bench_e2e import SWARM_SIZES, _throughput, swarm_scenario_text

pytestmark = pytest.mark.unit


@pytest.mark.parametrize("count", SWARM_SIZES)
def test_swarm_formation_is_feasible(count: int) -> None:
    """Every swarm keeps the paper's separation: stacked in height where the arc is short, its
    slots at least ``separation_min_m`` plus its margin apart in 3-D (24 UAVs stood 3.5 m apart
    on one height before, their separation shrunk to 2.4 m to fit), and every pair within the
    link's radius less its margin, in 3-D (the stack's link spans its height)."""
    sc = Scenario.model_validate(tomllib.loads(swarm_scenario_text(count)))
    assert len(sc.uavs) == count
    assert sc.formation.separation_min_m == 15.0
    opt = FormationOptimizer(sc.formation, sc.radar, sc.control.horizon, sc.control.dt_s,
                             sc.obstacles)
    alt = np.array([u.initial_position_m[2] for u in sc.uavs])
    target = np.array([0.0, 0.0, 0.0, 20.0, 0.0])
    for _ in range(30):  # the formation converges from the initial arc to the optimum
        res = opt.solve(target, alt)
        assert res.feasible, res.violations
        target = target + np.array([2.0, 0.0, 0.0, 0.0, 0.0])
    a = res.angles_rad
    slots = np.stack([res.range_m * np.sin(a), -res.range_m * np.cos(a), alt], axis=1)
    gaps = np.linalg.norm(slots[:, None] - slots[None], axis=2)[np.triu_indices(count, 1)]
    required = sc.formation.separation_min_m + sc.formation.separation_margin_m
    assert count == 1 or gaps.min() >= required - 1e-3
    assert count == 1 or gaps.max() <= sc.formation.comm_radius_m - sc.formation.comm_margin_m \
        + 1e-3


def test_throughput_counts_from_the_first_step() -> None:
    steps = [SimpleNamespace(t_s=0.1 * k, wall_s=10.0 + 0.01 * k) for k in range(101)]
    station = SimpleNamespace(control=SimpleNamespace(timings=steps), run_wall_s=9.5, dt_s=0.1)
    out = _throughput(station, 2.0, "x")  # type: ignore[arg-type]
    assert out == {"x_sim_s_per_wall_s": pytest.approx(10.0), "x_startup_s": 0.5,
                   "x_run_sim_s_per_wall_s": pytest.approx(5.05), "x_wall_s": 2.0}
    assert _throughput(SimpleNamespace(control=SimpleNamespace(timings=steps[:1]),
                                       run_wall_s=9.5), 1.0,  # type: ignore[arg-type]
                       "x") == {"x_sim_s_per_wall_s": None}
