"""The geofence in CILQG (issue 16: "CILQG keeps the envelope as a constraint"): the fence's
slot is the tangent half-plane at the nearest boundary point, ``geofence_clearance_m`` inside
(:func:`planner.envelope.fence_slots`), and both solvers of the one problem keep it."""

from __future__ import annotations

import numpy as np
import pytest

from planner.cilqg import CILQG
from planner.envelope import FENCE_FAR_M, fence_slots
from planner.tracking_problem import (
    FAR_AWAY_M,
    FENCE_SLOT,
    TrackingProblem,
    no_neighbours,
    obstacle_array,
)
from tests.support.cilqg_cases import assert_position_gradient, tracking_instance

pytestmark = pytest.mark.unit

BOX = np.array([[0.0, 0.0], [1000.0, 0.0], [1000.0, 600.0], [0.0, 600.0]])


@pytest.fixture(scope="module")
def ipopt(problem: TrackingProblem):  # type: ignore[no-untyped-def]
    from planner.ipopt_baseline import IpoptTracker

    return IpoptTracker(problem)


def _row(slot: np.ndarray, p: np.ndarray) -> float:
    """The tracking problem's row ``d − ‖p − q‖`` of a slot ``[4]``."""
    return float(slot[3] - np.linalg.norm(p - slot[:3]))


@pytest.mark.parametrize("p, row", [
    ((970.0, 300.0, 300.0), -10.0),  # 30 m inside the east edge: 10 m to spare
    ((1010.0, 300.0, 280.0), 30.0),  # 10 m outside: the clearance and 10 m
    ((500.0, 15.0, 300.0), 5.0),  # 15 m inside the south edge, 5 m short
    ((1010.0, 610.0, 300.0), 20.0 + 10.0 * np.sqrt(2.0)),  # beyond the corner: to the vertex
])
def test_the_fence_slot_is_the_tangent_half_plane(p: tuple[float, float, float],
                                                  row: float) -> None:
    p_m = np.array(p)
    slot = fence_slots(p_m, BOX, 20.0)
    assert slot.shape == (4,) and slot[2] == p_m[2] and slot[3] == FENCE_FAR_M + 20.0
    assert _row(slot, p_m) == pytest.approx(row, abs=1e-6)
    # moved 50 m along the tangent, the row is the half-plane's to Δ² / 2D
    tangent = np.array([0.0, 1.0, 0.0]) if abs(p_m[1] - 300.0) < 1.0 else np.array(
        [1.0, 0.0, 0.0])
    if p[0] < 1000.0:
        assert abs(_row(slot, p_m + 50.0 * tangent) - row) <= 50.0**2 / (2 * FENCE_FAR_M) + 1e-9
    shaped = fence_slots(np.tile(p_m, (2, 3, 1)), BOX, 20.0)
    assert shaped.shape == (2, 3, 4)
    np.testing.assert_array_equal(shaped[1, 2], slot)
    lost = fence_slots(np.array([[np.nan, 1.0, 300.0], list(p)]), BOX, 20.0)
    assert lost[0, 3] == 0.0 and lost[0, 0] == FAR_AWAY_M  # unused, as no neighbour
    np.testing.assert_array_equal(lost[1], slot)


def _fence_left(b_ref: np.ndarray, side_m: float) -> np.ndarray:
    """A geofence whose boundary runs ``side_m`` left of the reference path, the path inside."""
    start, end = b_ref[0, :2], b_ref[-1, :2]
    d = (end - start) / np.linalg.norm(end - start)
    left = np.array([-d[1], d[0]])
    edge = start + side_m * left
    return np.array([edge - 2000.0 * d, edge - 2000.0 * d - 3000.0 * left,
                     edge + 2000.0 * d - 3000.0 * left, edge + 2000.0 * d])


def _inside_m(fence: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """How far inside :func:`_fence_left`'s edge (the last vertex to the first) points are."""
    a, b = fence[3], fence[0]
    n = np.array([-(b - a)[1], (b - a)[0]]) / np.linalg.norm(b - a)
    return np.asarray((xy - a) @ n)


def _slots(problem: TrackingProblem, b_ref: np.ndarray, side_m: float) -> np.ndarray:
    nbr = no_neighbours(problem.horizon + 1)
    nbr[:, FENCE_SLOT] = fence_slots(b_ref[:, :3], _fence_left(b_ref, side_m), 20.0)
    return nbr


def test_both_solvers_turn_away_from_a_fence(problem: TrackingProblem,
                                             ipopt) -> None:  # type: ignore[no-untyped-def]
    """A UAV flying its reference 20 m inside a fence (on the clearance's edge): CILQG and
    IPOPT turn it right, away, and its path ends farther inside; CILQG's cost (its inputs
    clipped to their bounds, as the pipeline sends them) is IPOPT's optimum to 2e-3. 60 m
    inside, the fence changes nothing. (3 m deeper the barrier is 10⁶ times the tracking cost
    and both saturate the yaw rate.)"""
    b0, b_ref, u_ref = tracking_instance(problem, np.zeros(5))
    obs = obstacle_array([], b0[:2])
    fence = _fence_left(b_ref, 20.0)
    near = _slots(problem, b_ref, 20.0)
    free = CILQG(problem).solve(b0, b_ref, u_ref, obs)

    def inside_m(beliefs: np.ndarray) -> np.ndarray:
        return _inside_m(fence, beliefs[:, :2])

    assert np.all(inside_m(b_ref) > 0)  # the normal points into the fence
    fenced = [CILQG(problem, tolerance=1e-5).solve(b0, b_ref, u_ref, obs, None, near),
              ipopt.solve(b0, b_ref, u_ref, obs, None, near)]
    for res in fenced:
        assert res.inputs[0, 2] < free.inputs[0, 2] - 1e-2  # yaw rate: to the right
        assert inside_m(res.beliefs)[-1] > inside_m(free.beliefs)[-1] + 1e-3
    assert fenced[1].converged, fenced[1].message
    lo, hi = problem.input_bounds
    clipped = np.clip(fenced[0].inputs, lo, hi)
    cost, _ = problem.cost(problem.rollout(b0, clipped), clipped, b_ref, u_ref, obs, near)
    assert cost == pytest.approx(fenced[1].cost, rel=2e-3)
    far = CILQG(problem).solve(b0, b_ref, u_ref, obs, None, _slots(problem, b_ref, 60.0))
    np.testing.assert_allclose(far.inputs, free.inputs, rtol=0.0, atol=1e-12)


def test_the_fence_row_matches_finite_differences(problem: TrackingProblem) -> None:
    """The stage cost's gradient with the fence 19 m off, and the row's value."""
    b0, b_ref, u_ref = tracking_instance(problem, np.array([1.0, -0.5, 0.3, 0.01, 0.02]))
    nbr = _slots(problem, b_ref, 19.0)
    obs = obstacle_array([], b0[:2])
    u = u_ref[0]
    assert_position_gradient(problem, b0, b_ref, u, obs, nbr[0])
    rows = np.asarray(problem.functions["constraints"](b0, u, obs, nbr[0])).ravel()
    inside = _inside_m(_fence_left(b_ref, 19.0), b0[None, :2])[0]
    # c − nᵀ(p − q), to |Δ|² / 2D: b0 is about 1 m along the fence from where its slot was taken
    assert rows[-1] == pytest.approx(20.0 - inside, abs=2.0 / (2 * FENCE_FAR_M))
