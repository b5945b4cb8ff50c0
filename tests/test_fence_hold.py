"""The geofence as the planner's (issue 16, item 3): a target that leaves the fence and comes
back. The references stay ``geofence_margin_m`` inside it, and while the target is nearer the
fence than the formation fits the swarm holds a phase-spaced orbit inside instead of piling
its slots onto the fence (before: every UAV flew out, 3 breaches; with the slots only clamped,
they bunched at the fence, 15.8 m apart against the 20 m minimum)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from gcs.records.recording import Recording
from planner.config import Scenario, load_scenario
from planner.envelope import boundary_distance, inside_polygon
from swarmtrack.offline import simulate

pytestmark = pytest.mark.slow

FENCE = ((-500.0, -800.0), (1000.0, -800.0), (1000.0, 800.0), (-500.0, 800.0))


def _out_and_back() -> Scenario:
    """12 m/s east across the fence at x = 1000 m (at 83 s), a half turn, then west inside."""
    sc = load_scenario("scenarios/stress/slow_12.toml")
    leg = sc.target.route[0]
    route = tuple(leg.model_copy(update=u) for u in (
        {"duration_s": 80.0, "turn_rate_radps": 0.0},
        {"duration_s": 20.0, "turn_rate_radps": math.pi / 20.0},
        {"duration_s": 100.0, "turn_rate_radps": 0.0}))
    return sc.model_copy(update={
        "envelope": sc.envelope.model_copy(update={"geofence_xy_m": FENCE}),
        "target": sc.target.model_copy(update={"route": route})})


@pytest.fixture(scope="module")
def run() -> tuple[Scenario, dict[str, Any], Recording]:
    sc = _out_and_back()
    metrics, rec = simulate(sc, seed=3)
    return sc, metrics, rec


def test_no_uav_leaves_the_fence_nor_comes_near_another(
        run: tuple[Scenario, dict[str, Any], Recording]) -> None:
    sc, m, rec = run
    assert m["geofence_breaches"] == 0 and m["collisions"] == 0, m
    assert m["min_pair_distance_m"] >= sc.formation.separation_min_m + 5.0, m
    pos = np.asarray(rec.uav_true)[:, :, :2].reshape(-1, 2)
    pos = pos[np.all(np.isfinite(pos), axis=1)]
    fence = np.array(FENCE)
    assert inside_polygon(pos, fence).all()
    assert boundary_distance(pos, fence).min() >= 10.0


def test_the_hold_is_reported_and_let_go_when_the_target_is_back(
        run: tuple[Scenario, dict[str, Any], Recording]) -> None:
    """The hold lasts while the target is beyond the room the formation needs (68–118 s with
    the hysteresis), not to the end; then the swarm tracks again. What the fence cost is
    said: the target was lost from the fence, and the outcome says so."""
    _, m, rec = run
    assert 30.0 <= m["geofence_hold_s"] <= 80.0, m
    assert m["lost_events"] >= 1 and m["outcome"] == "completed_with_losses", m
    t = np.asarray(rec.t_s)
    late = t > 150.0
    seen = np.asarray(rec.visible)[late].sum(axis=1) >= 2
    assert seen.mean() >= 0.9
    err = np.hypot(*(np.asarray(rec.target_est)[late, :2]
                     - np.asarray(rec.target_true)[late, :2]).T)
    assert float(np.sqrt(np.mean(err**2))) <= 2.5


def test_cilqg_keeps_the_fence_where_the_references_come_near(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """The references only 10 m inside the fence (a careless ``geofence_margin_m``): CILQG's
    fence row (``geofence_clearance_m``, 20 m) keeps every UAV inside, 16.7 m from the fence
    at the closest; without the row (its slots left unused) two UAVs breach it."""
    import gcs.pipeline
    from planner.tracking_problem import FAR_AWAY_M

    base = _out_and_back()
    sc = base.model_copy(update={"envelope": base.envelope.model_copy(
        update={"geofence_margin_m": 10.0})})
    fence = np.array(FENCE)

    def closest_m(rec: Recording) -> float:
        pos = np.asarray(rec.uav_true)[:, :, :2].reshape(-1, 2)
        return float(boundary_distance(pos[np.all(np.isfinite(pos), axis=1)], fence).min())

    m, rec = simulate(sc, seed=3)
    assert m["geofence_breaches"] == 0 and closest_m(rec) >= 10.0, (m, closest_m(rec))

    def unused(paths: np.ndarray, polygon: np.ndarray, clearance_m: float) -> np.ndarray:
        out = np.zeros((*paths.shape[:-1], 4))
        out[..., :3] = FAR_AWAY_M
        return out

    monkeypatch.setattr(gcs.pipeline, "fence_slots", unused)
    m, rec = simulate(sc, seed=3)
    assert m["geofence_breaches"] >= 1 and closest_m(rec) < 10.0, (m, closest_m(rec))
