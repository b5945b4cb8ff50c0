"""Full 500 s offline runs of the paper's scenarios with CILQG (seeded; slow, run in CI).

Issue 3's targets that the loop meets are asserted at the target. The one it does not meet
yet, the estimation maximum (target 4 m; measured 5.9 m and 5.8 m, while the displacement the
navigation errors give every fix alike, ``nav_shared_shift_max_m``, alone reaches 6.5 m on
this seed), is asserted as a regression bound a little above today's value (README,
*Numbers*), so a change that makes it worse fails. Each entity draws from its own stream
(``planner.truth.rng_for``), so the target's motion and the navigation errors are the same
whatever the loop decides.
"""

from __future__ import annotations

import math

import pytest

from gcs.offline import simulate
from planner.config import load_scenario, with_overrides

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def paper() -> dict[str, float]:
    metrics, _ = simulate(load_scenario("scenarios/paper.toml"))
    return metrics


@pytest.fixture(scope="module")
def obstacles() -> dict[str, float]:
    metrics, _ = simulate(load_scenario("scenarios/paper_obstacles.toml"))
    return metrics


def test_paper_targets_met(paper: dict[str, float]) -> None:
    assert paper["steps"] == 5000
    assert paper["estimation_error_rms_m"] <= 2.0
    assert paper["tracking_error_max_outside_avoidance_m"] <= 3.0
    assert paper["tracking_error_rms_m"] <= 1.5
    assert paper["hfov_visible_fraction"] >= 0.95
    assert paper["comm_radius_violation_s"] <= 0.01 * 500
    assert paper["collisions"] == 0


def test_paper_regression(paper: dict[str, float]) -> None:
    assert paper["estimation_error_max_m"] <= 6.3


def test_obstacles_targets_met(obstacles: dict[str, float]) -> None:
    assert obstacles["collisions"] == 0
    assert obstacles["min_obstacle_clearance_m"] > 0.0
    assert obstacles["estimation_error_rms_m"] <= 2.0
    assert obstacles["tracking_error_max_outside_avoidance_m"] <= 3.0
    assert obstacles["tracking_error_rms_m"] <= 1.5
    assert obstacles["hfov_visible_fraction"] >= 0.95
    assert obstacles["comm_radius_violation_s"] <= 0.01 * 500


def test_obstacles_regression(obstacles: dict[str, float]) -> None:
    assert obstacles["estimation_error_max_m"] <= 6.3
    assert obstacles["tracking_error_max_m"] <= 3.5


def test_halved_navigation_error_meets_the_estimation_targets() -> None:
    """The estimation maximum is set by the navigation errors: halve them (0.5 m horizontal,
    0.75 m vertical, 0.25° in pitch and yaw) and the paper's scenario meets 4 m (README,
    *Numbers*: 3.6 m)."""
    half = math.radians(0.25)
    s = with_overrides(load_scenario("scenarios/paper.toml"), [
        "navigation.sigma_horizontal_m=0.5", "navigation.sigma_vertical_m=0.75",
        f"navigation.sigma_pitch_rad={half}", f"navigation.sigma_yaw_rad={half}"])
    metrics, _ = simulate(s)
    assert metrics["estimation_error_max_m"] <= 4.0
    assert metrics["estimation_error_rms_m"] <= 2.0
    assert metrics["tracking_error_max_outside_avoidance_m"] <= 3.0
    assert metrics["hfov_visible_fraction"] >= 0.95
