"""The altitude envelope (issue 16, "An altitude envelope"): the last check on every command
keeps each UAV inside the band, whatever the estimate and the solver ask for."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.outcome import EXIT_FAILED, exit_code_of, mission_outcome
from planner.config import load_scenario, with_overrides
from planner.envelope import HORIZON_S, altitude_band, clear_of_obstacles, guard_pitch_rate
from swarmtrack.offline import simulate

pytestmark = pytest.mark.unit

PAPER = load_scenario("scenarios/paper.toml")
STRESS = load_scenario("scenarios/stress/stop_and_go.toml")
AIR = PAPER.airframe
BAND = (250.0, 352.0)


def test_the_band_is_the_envelope_inside_its_margin() -> None:
    assert altitude_band(PAPER) == (300.0 - 60.0 + 10.0, 302.0 + 60.0 - 10.0)
    set_ = with_overrides(PAPER, ["envelope.altitude_min_m=100.0",
                                  "envelope.altitude_max_m=500.0"])
    assert altitude_band(set_) == (110.0, 490.0)


def test_a_command_that_stays_in_the_band_stands() -> None:
    for q in (-0.05, 0.0, 0.05):
        assert guard_pitch_rate(300.0, 0.0, 20.0, q, BAND, AIR) == q


def test_a_climb_that_would_leave_the_band_levels_off() -> None:
    z, pitch, v = 348.0, 0.1, 20.0  # 2 m/s up, 4 m below the band's top
    assert z + v * HORIZON_S * math.sin(pitch) > BAND[1]
    q = guard_pitch_rate(z, pitch, v, 0.05, BAND, AIR)
    assert q == pytest.approx(-AIR.pitch_rate_limit_radps)  # nose down as fast as allowed


@pytest.mark.parametrize("z, sign", [(400.0, -1.0), (200.0, 1.0)])
def test_outside_the_band_it_flies_back_within_the_limits(z: float, sign: float) -> None:
    q = guard_pitch_rate(z, 0.0, 20.0, -sign * 0.1, BAND, AIR)
    assert sign * q > 0 and abs(q) <= AIR.pitch_rate_limit_radps + 1e-12
    # the pitch it aims for is within the airframe's pitch limit
    assert guard_pitch_rate(z, sign * AIR.pitch_limit_rad, 20.0, 0.0, BAND, AIR) == \
        pytest.approx(0.0, abs=1e-9)


def test_integrated_the_guard_holds_the_band_from_anywhere() -> None:
    """A closed loop of the UAV's vertical motion, the solver asking for a climb or a dive."""
    dt = 0.1
    for z0, asked in ((300.0, 0.2), (300.0, -0.2), (420.0, 0.2), (180.0, -0.2)):
        z, pitch = z0, 0.0
        zs = []
        for _ in range(1200):
            q = guard_pitch_rate(z, pitch, 25.0, asked, BAND, AIR)
            pitch = float(np.clip(pitch + q * dt, -AIR.pitch_limit_rad, AIR.pitch_limit_rad))
            z += 25.0 * math.sin(pitch) * dt
            zs.append(z)
        settled = np.array(zs[400:])
        assert np.all(settled >= BAND[0] - 10.0) and np.all(settled <= BAND[1] + 10.0), z0
        if BAND[0] <= z0 <= BAND[1]:
            assert min(zs) >= BAND[0] - 10.0 and max(zs) <= BAND[1] + 10.0


def test_a_slow_stopping_target_no_longer_takes_the_swarm_out_of_its_envelope() -> None:
    """Seed 5 of the stop-and-go stress scenario flew from −18 m to 466 m before the guard."""
    metrics, _ = simulate(STRESS, duration_s=120.0, seed=5)
    lo, hi = altitude_band(STRESS)
    margin = STRESS.envelope.margin_m
    assert lo - margin <= metrics["min_altitude_m"] and metrics["max_altitude_m"] <= hi + margin
    assert metrics["ground_collisions"] == 0


def test_a_crash_is_a_failed_mission() -> None:
    crashed = {"acquisition_s": 1.0, "tracked_fraction": 1.0, "lost_events": 0,
               "collisions": 1, "control_steps": 10}
    assert mission_outcome(crashed, "duration", PAPER) == "failed"
    assert exit_code_of({**crashed, "ground_collisions": 0}, PAPER) == EXIT_FAILED
    ground = {**crashed, "collisions": 0, "ground_collisions": 1}
    assert mission_outcome(ground, "duration", PAPER) == "failed"


def test_inside_polygon_against_closed_forms() -> None:
    """The geofence's point-in-polygon (issue 16, item 3): a square and a concave "L"."""
    from planner.envelope import inside_polygon

    square = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    pts = np.array([[5.0, 5.0], [15.0, 5.0], [-1.0, 5.0], [5.0, 11.0], [np.nan, 5.0]])
    assert inside_polygon(pts, square).tolist() == [True, False, False, False, False]
    ell = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 3.0], [3.0, 3.0], [3.0, 10.0], [0.0, 10.0]])
    grid = np.stack(np.meshgrid(np.linspace(0.25, 9.75, 20), np.linspace(0.25, 9.75, 20)), -1)
    expect = (grid[..., 1] < 3.0) | (grid[..., 0] < 3.0)
    np.testing.assert_array_equal(inside_polygon(grid, ell), expect)


def _nearest_by_grid(points: np.ndarray, polygon: np.ndarray, margin_m: float,
                     step_m: float) -> np.ndarray:
    """Brute force: each point's distance to the nearest point of a grid that lies
    ``margin_m`` inside ``polygon``."""
    from planner.envelope import boundary_distance, inside_polygon

    lo, hi = polygon.min(axis=0), polygon.max(axis=0)
    axes = [np.arange(lo[k], hi[k] + step_m, step_m) for k in range(2)]
    grid = np.stack(np.meshgrid(*axes), -1).reshape(-1, 2)
    grid = grid[inside_polygon(grid, polygon) & (boundary_distance(grid, polygon) >= margin_m)]
    return np.array([np.min(np.hypot(*(grid - p).T)) for p in points])


@pytest.mark.parametrize("clockwise", [False, True])
def test_references_kept_inside_the_fence_against_closed_forms(clockwise: bool) -> None:
    """A rectangle's fence shrunk by the margin is a box: the nearest point is the clip."""
    from planner.envelope import inside_fence

    box = np.array([[0.0, 0.0], [1000.0, 0.0], [1000.0, 500.0], [0.0, 500.0]])
    pts = np.random.default_rng(0).uniform(-300.0, 1300.0, (500, 2))
    out, moved = inside_fence(pts, box[::-1] if clockwise else box, 50.0)
    expect = np.clip(pts, [50.0, 50.0], [950.0, 450.0])
    np.testing.assert_allclose(out, expect, atol=1e-9)
    np.testing.assert_array_equal(moved, np.any(pts != expect, axis=1))


@pytest.mark.parametrize("polygon", [
    [[0, 0], [1000, 0], [1000, 300], [300, 300], [300, 1000], [0, 1000]],  # concave "L"
    [[0, 0], [1000, 0], [500, 300]],  # corners of 31°
], ids=["L", "sharp"])
def test_references_kept_inside_the_fence_are_the_nearest_such_points(
        polygon: list[list[float]]) -> None:
    """Against a brute-force grid (3 m): every moved point lands inside, the margin from every
    edge, and no grid point that does is nearer; points already there stay, NaN stays NaN."""
    from planner.envelope import boundary_distance, inside_fence, inside_polygon

    poly = np.array(polygon, dtype=float)
    pts = np.random.default_rng(1).uniform(-300.0, 1300.0, (120, 2))
    out, moved = inside_fence(pts, poly, 50.0)
    assert moved.any() and not moved.all()
    np.testing.assert_array_equal(out[~moved], pts[~moved])
    assert inside_polygon(out, poly).all()
    assert boundary_distance(out, poly).min() >= 50.0 - 1e-6
    reach = np.hypot(*(out[moved] - pts[moved]).T)
    assert np.all(reach <= _nearest_by_grid(pts[moved], poly, 50.0, 3.0) + 1e-6)
    nan_out, nan_moved = inside_fence(np.array([[np.nan, 5.0]]), poly, 50.0)
    assert np.isnan(nan_out[0, 0]) and not nan_moved[0]


def test_a_fence_with_no_room_moves_nothing() -> None:
    """Nowhere 50 m inside a 60 m-high triangle: the points stay (the emulators' fence is
    the last line), and say they were not moved."""
    from planner.envelope import inside_fence

    thin = np.array([[0.0, 0.0], [1000.0, 0.0], [500.0, 60.0]])
    pts = np.array([[500.0, 20.0], [500.0, -40.0]])
    out, moved = inside_fence(pts, thin, 50.0)
    np.testing.assert_array_equal(out, pts)
    assert not moved.any()


def test_geofence_breaches_count_each_exit() -> None:
    from gcs.metrics import geofence_breaches

    sc = load_scenario("scenarios/paper.toml")
    fenced = sc.model_copy(update={"envelope": sc.envelope.model_copy(update={
        "geofence_xy_m": ((0.0, -50.0), (100.0, -50.0), (100.0, 50.0), (0.0, 50.0))})})
    x = np.array([10.0, 50.0, 120.0, 130.0, 60.0, np.nan, 150.0, 40.0])  # out, in, out
    pos = np.stack([x, np.zeros_like(x), np.full_like(x, 300.0)], -1)[:, None, :]
    two = np.concatenate([pos, pos + np.array([200.0, 0.0, 0.0])], axis=1)  # UAV 2 starts out
    assert geofence_breaches(pos, fenced) == 2
    assert geofence_breaches(two, fenced) == 2 + 1
    assert geofence_breaches(two, sc) == 0  # no geofence, nothing to breach


def test_references_are_clamped_into_the_band() -> None:
    """Issue 16: references clamped into the envelope. With the band's top (270 m) below the
    UAVs' assigned 300 m, every reference altitude flown is the band's edge, not 300 m."""
    sc = with_overrides(PAPER, ["envelope.altitude_max_m=280.0", "envelope.altitude_min_m=150.0",
                                "scenario.duration_s=5.0"])
    _, rec = simulate(sc, seed=1)
    ref = rec.arrays()["reference"][:, :, 2]
    flown = ref[np.isfinite(ref)]
    assert flown.size > 0 and np.all(flown <= altitude_band(sc)[1] + 1e-9)


def test_references_are_moved_out_of_an_obstacles_margin_radially() -> None:
    """Closed forms: a point inside ``r + clearance`` goes to the edge along the ray from the
    centre, one outside stays, one at the centre leaves along +x."""
    obstacles = [(0.0, 0.0, 30.0), (100.0, 0.0, 20.0)]
    pts = np.array([[10.0, 0.0], [0.0, -35.0], [60.0, 0.0], [100.0, 25.0], [0.0, 0.0]])
    out = clear_of_obstacles(pts, obstacles, 10.0)
    np.testing.assert_allclose(out[0], [40.0, 0.0])
    np.testing.assert_allclose(out[1], [0.0, -40.0])
    np.testing.assert_allclose(out[2], [60.0, 0.0])  # outside both margins: stays
    np.testing.assert_allclose(out[3], [100.0, 30.0])
    np.testing.assert_allclose(np.hypot(*out[4]), 40.0)
    # [N+1, I, 2] arrays keep their shape; nothing inside any margin afterwards
    grid = np.stack(np.meshgrid(np.linspace(-60, 160, 23), np.linspace(-60, 60, 13)), -1)
    moved = clear_of_obstacles(grid, obstacles, 10.0)
    assert moved.shape == grid.shape
    for ox, oy, r in obstacles:
        assert np.all(np.hypot(moved[..., 0] - ox, moved[..., 1] - oy) >= r + 10.0 - 1e-6)
