"""Full 500 s offline runs of the paper's scenarios with CILQG (seeded; slow, run in CI).

Issue 3's targets are asserted at the target, on seed 1 of both scenarios and seeds 2 and 3 of
``paper.toml`` (docs/measurements.md). Each entity draws from its own stream
(``vehicle_sim.truth.rng_for``), so the target's motion and the navigation errors are the same
whatever the loop decides.
"""

from __future__ import annotations

import pytest

from planner.config import load_scenario
from swarmtrack.offline import simulate

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def paper() -> dict[str, float]:
    metrics, _ = simulate(load_scenario("scenarios/paper.toml"))
    return metrics


@pytest.fixture(scope="module")
def obstacles() -> dict[str, float]:
    metrics, _ = simulate(load_scenario("scenarios/paper_obstacles.toml"))
    return metrics


def _assert_targets(m: dict[str, float]) -> None:
    assert m["steps"] == 5000
    assert m["estimation_error_rms_m"] <= 2.0
    assert m["estimation_error_max_m"] <= 4.0
    assert m["tracking_error_rms_m"] <= 1.5
    assert m["tracking_error_max_outside_avoidance_m"] <= 3.0
    assert m["hfov_visible_fraction"] >= 0.95
    assert m["comm_radius_violation_s"] <= 0.01 * 500
    assert m["collisions"] == 0


def test_paper_targets_met(paper: dict[str, float]) -> None:
    _assert_targets(paper)


def test_obstacles_targets_met(obstacles: dict[str, float]) -> None:
    _assert_targets(obstacles)
    assert obstacles["min_obstacle_clearance_m"] > 0.0


def test_obstacles_regression(obstacles: dict[str, float]) -> None:
    """The avoidance windows' tracking maximum (no target there; measured 2.8 m)."""
    assert obstacles["tracking_error_max_m"] <= 3.5


@pytest.mark.parametrize("seed", [2, 3])
def test_paper_targets_on_other_seeds(seed: int) -> None:
    metrics, _ = simulate(load_scenario("scenarios/paper.toml"), seed=seed)
    _assert_targets(metrics)
