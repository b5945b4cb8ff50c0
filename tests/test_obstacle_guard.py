"""The obstacle guard (planner.obstacle_guard): the last check on each UAV's command against
the obstacles it cannot overfly. Closed loops of the UAV model's exact arcs, the command
each step the one a careless planner gives (straight at the wall, or the slowest turn the
wrong way), the guard between them."""

from __future__ import annotations

import numpy as np
import pytest

from planner.config import ObstacleConfig, load_scenario
from planner.models import arc_step
from planner.obstacle_guard import guard_obstacles, in_the_way, path_clearance

pytestmark = pytest.mark.unit

SC = load_scenario("scenarios/paper.toml")
AIR = SC.airframe
WALL = ObstacleConfig(center_xy_m=(100.0, 0.0), height_m=400.0, radius_m=26.0)


def _fly(state: np.ndarray, command: np.ndarray, obstacles: list[ObstacleConfig],
         guarded: bool, seconds: float = 20.0) -> tuple[float, int]:
    """The closest the UAV came to any obstacle's wall (m, negative: inside) and how many
    steps the guard changed the command, flying ``command`` each 0.1 s step."""
    s = state.astype(float).copy()
    closest, acted = np.inf, 0
    for _ in range(int(seconds / 0.1)):
        u = command.copy()
        if guarded:
            turned = guard_obstacles({0: s}, {0: u}, obstacles, AIR, keep_out_m=5.0,
                                     vertical_margin_m=10.0, covariances={0: np.eye(5)})
            if 0 in turned:
                u, acted = turned[0], acted + 1
        s = arc_step(s, u, 0.1, AIR.pitch_limit_rad)
        for ob in obstacles:
            if ob.height_m > s[2]:
                gap = float(np.hypot(s[0] - ob.center_xy_m[0], s[1] - ob.center_xy_m[1]))
                closest = min(closest, gap - ob.radius_m)
    return closest, acted


@pytest.mark.parametrize("speed", [AIR.speed_min_mps, 20.0, AIR.speed_max_mps])
def test_a_uav_commanded_straight_at_a_wall_turns_away_in_time(speed: float) -> None:
    """At ``V_min`` (turn radius 25 m) to ``V_max`` (112 m), the wall 200 m ahead: unguarded it
    flies in; guarded it stays outside the keep-out less the model's own error."""
    start = np.array([-100.0, 3.0, 300.0, 0.0, 0.0])
    command = np.array([speed, 0.0, 0.0])
    assert _fly(start, command, [WALL], guarded=False)[0] < -20.0
    closest, acted = _fly(start, command, [WALL], guarded=True)
    assert closest > 3.0, closest
    assert acted > 0


def test_two_walls_and_a_turn_into_them() -> None:
    """A UAV turning gently (0.05 rad/s) towards two overlapping discs (the hostile sweep's
    wall, 102 m wide) at 20 m/s: kept outside both."""
    walls = [ObstacleConfig(center_xy_m=(1500.0, -50.0), height_m=400.0, radius_m=26.0),
             ObstacleConfig(center_xy_m=(1500.0, -100.0), height_m=400.0, radius_m=26.0)]
    start = np.array([1300.0, 40.0, 300.0, 0.0, -0.3])
    command = np.array([20.0, 0.0, -0.05])
    assert _fly(start, command, walls, guarded=False)[0] < 0.0
    assert _fly(start, command, walls, guarded=True)[0] > 3.0


def test_a_uav_that_passes_a_wall_is_left_alone() -> None:
    """Straight past, 40 m beside it, or overflying it with 12 m to spare: no command
    changed; 5 m over its top is not over it."""
    command = np.array([20.0, 0.0, 0.0])
    beside = np.array([-100.0, 66.0, 300.0, 0.0, 0.0])
    assert _fly(beside, command, [WALL], guarded=True)[1] == 0
    roof = ObstacleConfig(center_xy_m=(100.0, 0.0), height_m=288.0, radius_m=26.0)
    over = np.array([-100.0, 0.0, 300.0, 0.0, 0.0])
    assert _fly(over, command, [roof], guarded=True)[1] == 0
    assert in_the_way([roof], 300.0, 10.0) == []
    low_roof = ObstacleConfig(center_xy_m=(100.0, 0.0), height_m=295.0, radius_m=26.0)
    assert in_the_way([low_roof], 300.0, 10.0) == [low_roof]


def test_the_clearance_counts_a_segment_between_samples() -> None:
    """Two samples either side of a disc: the segment through it counts."""
    path = np.array([[-30.0, 0.0, 300.0], [30.0, 0.0, 300.0]])
    discs = np.array([[0.0, 5.0, 10.0]])
    assert float(path_clearance(path, discs, 0.0)) == pytest.approx(-5.0)
    assert float(path_clearance(path, np.zeros((0, 3)), 0.0)) == np.inf
