"""The stress scenarios over several seeds, offline, full length (issue 16): the envelope
holds whatever the target does. (Standoff orbits, and with them the tracking aims of these
scenarios, are not built yet: only the safety figures are asserted.)"""

from __future__ import annotations

import pytest

from planner.config import load_scenario
from planner.envelope import altitude_band
from swarmtrack.offline import simulate

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("seed", [5, 6, 7])
def test_stop_and_go_keeps_the_altitude_envelope(seed: int) -> None:
    scenario = load_scenario("scenarios/stress/stop_and_go.toml")
    metrics, _ = simulate(scenario, seed=seed)
    lo, hi = altitude_band(scenario)
    m = scenario.envelope.margin_m
    assert lo - m <= metrics["min_altitude_m"] <= metrics["max_altitude_m"] <= hi + m, metrics
    assert metrics["ground_collisions"] == 0 and metrics["collisions"] == 0
    assert metrics["outcome"] != "failed"
