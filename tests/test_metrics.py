"""The run metrics' navigation diagnostic against closed forms."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.metrics import shared_fix_shift

pytestmark = pytest.mark.unit

# three UAVs 300 m up, 100 m to the right of a target heading east (the paper's geometry)
UAVS = np.array([[[-50.0, -86.6, 300.0, 0.0, 0.0], [50.0, -86.6, 301.0, 0.0, 0.0],
                  [0.0, -100.0, 302.0, 0.0, 0.0]]])
TARGET = np.zeros((1, 2))


def test_no_navigation_error_no_shift() -> None:
    assert np.allclose(shared_fix_shift(UAVS, UAVS, TARGET), 0.0, atol=1e-9)


def test_position_error_shifts_the_fix_by_itself() -> None:
    est = UAVS.copy()
    est[0, :, :2] += np.array([[1.0, -2.0], [3.0, 0.0], [-1.0, 5.0]])
    assert np.allclose(shared_fix_shift(UAVS, est, TARGET), [[1.0, 1.0]], atol=1e-9)


def test_pitch_error_shifts_along_the_heading_by_altitude_times_error() -> None:
    est = UAVS.copy()
    e = 0.01
    est[0, :, 3] += e
    shift = shared_fix_shift(UAVS, est, TARGET)[0]
    # rotating the line of sight about the body's left axis by e: ≈ h·e along the nose
    assert abs(shift[1]) < 0.05 * abs(shift[0])
    assert np.isclose(abs(shift[0]), np.mean(UAVS[0, :, 2]) * e, rtol=0.02)


def test_avoidance_window_covers_the_reshaped_formation_and_the_settling() -> None:
    from gcs.metrics import AVOIDANCE_SETTLE_S, avoidance_window
    from planner.config import load_scenario

    t = np.arange(1, 601) * 0.1
    form = np.tile([0.42, 100.0, 0.0, 1.0], (600, 1))
    form[100:150, 1] = 80.0  # range shrunk for 5 s
    form[300:310, 2] = 0.05  # rotated for 1 s
    a = {"t_s": t, "formation": form}
    win = avoidance_window(a, load_scenario("scenarios/paper_obstacles.toml"))
    settle = int(round(AVOIDANCE_SETTLE_S / 0.1))
    expect = np.zeros(600, bool)
    expect[100:150 + settle] = True
    expect[300:310 + settle] = True
    np.testing.assert_array_equal(win, expect)
    # no obstacles: no window, whatever the formation does
    assert not avoidance_window(a, load_scenario("scenarios/paper.toml")).any()


def test_the_obstacle_clearance_is_the_distance_from_its_solid() -> None:
    """Over a roof, a UAV is that far above it (it was counted 7 m inside the radius of a
    298 m obstacle it overflew at 300 m, with no collision); beside it, the horizontal gap;
    off both its side and roof, the distance to the edge; inside, the depth to the nearest
    face, negative."""
    from gcs.metrics import obstacle_clearance
    from planner.config import ObstacleConfig

    ob = ObstacleConfig(center_xy_m=(0.0, 0.0), height_m=298.0, radius_m=30.0)
    pos = np.array([[10.0, 0.0, 300.0], [40.0, 0.0, 250.0], [33.0, 4.0, 302.0],
                    [25.0, 0.0, 290.0], [5.0, 0.0, 297.0]])
    np.testing.assert_allclose(obstacle_clearance(pos, ob),
                               [2.0, 10.0, np.hypot(np.hypot(33, 4) - 30, 4.0), -5.0, -1.0])
