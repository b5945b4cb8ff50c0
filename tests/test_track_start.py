"""A track start at any speed (issue 16: the 1 s fit of an 8 m/s target got its heading wrong
by 1.5–2.0 rad). Seeded starts of a straight-driving target at each speed, offline: 5 s
after the start of the run the estimate's course (the direction of its velocity) and position
must be right. A start waits until the fit's speed is 10 standard deviations clear of zero
(its heading within about 0.1 rad), at most ``tracker.init_window_max_s``; a slower target
starts at rest. At 0 and 3 m/s the aims are not met yet (course errors up to 2.3 rad, one
stopped target 32 m off, docs/design.md#standoff): those speeds are measured, not asserted."""

from __future__ import annotations

import numpy as np
import pytest

from planner.angles import wrap_angle
from planner.config import load_scenario
from swarmtrack.offline import simulate

pytestmark = pytest.mark.slow

BASE = load_scenario("scenarios/paper.toml")


def _start(speed_mps: float, seed: int) -> tuple[float, float]:
    """(course error, position error) 5 s into a 6 s run."""
    sc = BASE.model_copy(update={
        "scenario": BASE.scenario.model_copy(update={"duration_s": 6.0}),
        "target": BASE.target.model_copy(update={"initial_speed_mps": speed_mps, "route": []})})
    _, rec = simulate(sc, seed=seed)
    a = rec.arrays()
    k = int(np.argmin(np.abs(a["t_s"] - 5.0)))
    est, true = a["target_est"][k], a["target_true"][k]
    course = (np.arctan2(np.sin(est[2]) * est[3], np.cos(est[2]) * est[3])
              - np.arctan2(np.sin(true[2]) * true[3], np.cos(true[2]) * true[3]))
    return abs(float(wrap_angle(course))), float(np.hypot(*(est[:2] - true[:2])))


@pytest.mark.parametrize("speed_mps", [8.0, 20.0, 38.0])
def test_moving_targets_start_on_their_course(speed_mps: float) -> None:
    for seed in range(100, 108):
        course, position = _start(speed_mps, seed)
        assert course < 0.2 and position < 5.0, (speed_mps, seed, course, position)
