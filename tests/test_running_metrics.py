"""The metrics so far, folded step by step (``gcs/running_metrics.py``), against the batch
computation over the whole recording (``gcs.metrics.compute_metrics``), and the view feed
that carries them across processes (``gcs/view_feed.py``). Issue 14, "What broke" 11: the
metrics route recomputed over the whole mission on every call."""

from __future__ import annotations

import math
import pickle
from typing import Any

import numpy as np
import pytest

from gcs.metrics import compute_metrics
from gcs.running_metrics import RunningMetrics
from planner.config import load_scenario
from swarmtrack.offline import simulate

pytestmark = pytest.mark.unit

APPROXIMATE = ("solve_time_median_ms", "solve_time_p99_ms")


@pytest.fixture(scope="module")
def recording() -> tuple[Any, dict[str, np.ndarray]]:
    scenario = load_scenario("scenarios/paper_obstacles.toml")
    _, rec = simulate(scenario, duration_s=40.0)
    a = {k: np.array(v, float) for k, v in rec.arrays().items()}
    # the hard parts: a UAV without data, a track not yet confirmed, a radar blackout long
    # enough to lose the target twice, and a truth gap
    a["uav_est"][50:80, 1] = np.nan
    a["target_est"][:12] = np.nan
    a["visible"][100:170] = 0.0
    a["visible"][220:290] = 0.0
    a["target_true"][300:305] = np.nan
    a["formation"][320:330, 1] -= 20.0  # an avoidance manoeuvre, and its settling after
    # two pairs inside the minimum separation (one of them twice): two breaches
    a["uav_true"][350:353, 2, :3] = a["uav_true"][350:353, 0, :3] + [8.0, 0.0, 0.0]
    a["uav_true"][360:362, 2, :3] = a["uav_true"][360:362, 0, :3] + [0.0, 9.0, 0.0]
    a["uav_true"][370, 1, :3] = a["uav_true"][370, 2, :3] + [0.0, 0.0, 14.0]
    # a geofence the swarm flies out of (issue 16's geofence_breaches)
    fenced = scenario.model_copy(update={"envelope": scenario.envelope.model_copy(update={
        "geofence_xy_m": ((-500.0, -500.0), (400.0, -500.0), (400.0, 500.0), (-500.0, 500.0))})})
    return fenced, a


def _chunks(n: int, rng: np.random.Generator) -> list[tuple[int, int]]:
    cuts = sorted(set(rng.integers(1, n, size=40).tolist()))
    edges = [0, *cuts, n]
    return list(zip(edges[:-1], edges[1:], strict=True))


def _same(batch: dict[str, Any], running: dict[str, Any]) -> None:
    assert set(running) <= set(batch)
    for key, value in running.items():
        expect = batch[key]
        if key in APPROXIMATE:
            assert value == pytest.approx(expect, rel=0.02), key
        elif isinstance(expect, float) and math.isnan(expect):
            assert math.isnan(value), key
        else:
            assert value == pytest.approx(expect, rel=1e-9, abs=1e-9), key


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_folding_in_any_cuts_gives_the_batch_figures(
        recording: tuple[Any, dict[str, np.ndarray]], seed: int) -> None:
    scenario, a = recording
    batch = compute_metrics(a, scenario)
    assert batch["lost_events"] >= 2 and batch["avoidance_s"] > 0  # the cases are exercised
    assert batch["geofence_breaches"] >= 3
    assert batch["separation_breaches"] == 2 and batch["min_pair_distance_m"] == 8.0
    running = RunningMetrics(scenario)
    n = len(a["t_s"])
    for lo, hi in _chunks(n, np.random.default_rng(seed)):
        running.fold({k: v[lo:hi] for k, v in a.items()})
        if hi == n // 2:  # and so far, at any step
            _same(compute_metrics({k: v[:hi] for k, v in a.items()}, scenario),
                  running.figures())
    figures = running.figures()
    assert set(figures) == set(batch)
    _same(batch, figures)


def test_a_fold_costs_its_steps_not_the_mission(
        recording: tuple[Any, dict[str, np.ndarray]]) -> None:
    """The state kept does not grow with the steps folded (the histogram is fixed)."""
    scenario, a = recording
    running = RunningMetrics(scenario)
    running.fold({k: v[:10] for k, v in a.items()})
    size = len(pickle.dumps(running))
    for lo in range(10, len(a["t_s"]), 10):
        running.fold({k: v[lo:lo + 10] for k, v in a.items()})
    assert len(pickle.dumps(running)) <= size + 2048


def test_no_steps_no_figures() -> None:
    assert RunningMetrics(load_scenario("scenarios/paper.toml")).figures() == {}
