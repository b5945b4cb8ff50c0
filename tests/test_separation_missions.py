"""Offline missions, seeded, from the hostile sweep of 2026-12-24 (shipped stress scenarios
with only their UAVs changed) that broke the separation minimum or lost the track:

- four UAVs starting 60 m apart and flying at each other (the separation guard then
  resolved one pair at a time, from the commands afresh each step: 5.8–11.8 m apart);
- six UAVs orbiting a parked target, 30 m minimum, a 275–330 m band: the target's heading
  σ grew past 1.4 rad at rest and the track diverged to 4 km (estimation RMS 89 m); with
  the track kept, pairs came 27.9 m (seed 31) and 29.97 m (seed 3) close while assembling:
  the assembly's references crossed (each offset shrunk at the closing speed: the short ones
  arrived first, tests/test_assembly.py) and two UAVs joining the circle at one angle were led
  to one point of it (tests/test_standoff.py);
- six UAVs at one height behind a 25 m/s target in the stress tight turns: the paper's
  widest arc puts neighbours 16.1 m apart, the optimiser flew that least violation, reported
  infeasible for the whole run, and pairs came 12.7–14.4 m close (seeds 1, 2; the guard acting
  6200 times a run); stacked in two layers, none (tests/test_stacking.py)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from planner.config import load_scenario, parse_scenario
from swarmtrack.offline import simulate

pytestmark = pytest.mark.slow


def _with_uavs(name: str, uavs: list[tuple[float, float, float, float]],
               **sections: dict[str, Any]) -> Any:
    data = load_scenario(f"scenarios/stress/{name}.toml").model_dump()
    data["uavs"] = [{"initial_position_m": [x, y, z], "initial_speed_mps": 20.0,
                     "initial_yaw_rad": yaw} for x, y, z, yaw in uavs]
    for section, values in sections.items():
        data[section].update(values)
    return parse_scenario(data, f"{name} with other UAVs")


HEAD_ON = [(-30.0, -80.0, 300.0, 0.0), (30.0, -80.0, 300.0, 3.14159),
           (0.0, -110.0, 300.0, 1.5708), (0.0, -50.0, 300.0, -1.5708)]


@pytest.mark.parametrize("seed", [123, 2024])
def test_four_uavs_starting_at_each_other_keep_the_minimum(seed: int) -> None:
    scenario = _with_uavs("slow_12", HEAD_ON)
    m, _ = simulate(scenario, seed=seed, duration_s=15.0)
    assert m["separation_breaches"] == 0, m
    assert m["min_pair_distance_m"] >= scenario.formation.separation_min_m, m
    assert m["separation_interventions"] > 0  # the guard, not luck


@pytest.mark.parametrize("seed", [31, 3])
def test_six_uavs_orbiting_a_parked_target_keep_the_track_and_the_minimum(seed: int) -> None:
    uavs = [(-50.0, -86.6, 300.0, 0.0), (50.0, -86.6, 301.0, 0.0), (0.0, -100.0, 302.0, 0.0),
            (-100.0, -60.0, 303.0, 0.0), (100.0, -60.0, 304.0, 0.0), (0.0, -150.0, 305.0, 0.0)]
    scenario = _with_uavs("parked", uavs, formation={"separation_min_m": 30.0},
                          envelope={"altitude_min_m": 275.0, "altitude_max_m": 330.0})
    m, _ = simulate(scenario, seed=seed, duration_s=120.0)
    assert m["lost_events"] == 0 and m["estimation_error_rms_m"] <= 2.0, m
    assert m["estimation_error_max_m"] <= 10.0, m
    assert m["separation_breaches"] == 0 and m["min_pair_distance_m"] >= 30.0, m


def test_six_uavs_at_one_height_fly_in_layers_and_keep_the_minimum() -> None:
    data = load_scenario("scenarios/stress/tight_turns.toml").model_dump()
    data["uavs"] = [{"initial_position_m": [x, -90.0, 300.0], "initial_speed_mps": 20.0,
                     "initial_yaw_rad": 0.0} for x in (-75.0, -45.0, -15.0, 15.0, 45.0, 75.0)]
    data["target"]["initial_speed_mps"] = 25.0
    scenario = parse_scenario(data, "tight turns, six UAVs at one height")
    m, rec = simulate(scenario, seed=1, duration_s=120.0)
    assert m["separation_breaches"] == 0 and m["min_pair_distance_m"] >= 15.0, m
    assert m["formation_infeasible_s"] <= 20.0, m  # while the layers climb apart
    assert m["stacked_swarms"] == 1, m
    heights = rec.arrays()["uav_true"][-1, :, 2]
    assert np.ptp(heights) > 20.0, heights
