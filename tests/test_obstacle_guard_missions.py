"""Obstacles no formation or orbit can keep clear of, offline, seeded: the layouts of the
hostile sweep of 2026-12-24 (shipped stress scenarios with only their obstacles changed),
which flew one to three UAVs into a wall before the obstacle guard
(:mod:`planner.obstacle_guard`): the references slid along an obstacle's margin and stopped
there, and a UAV at ``V_min`` could no longer turn away; a roof 0.5 m under the cruise
height was "flown over" with the UAVs' height varying by metres."""

from __future__ import annotations

from typing import Any

import pytest

from planner.config import load_scenario, parse_scenario
from swarmtrack.offline import simulate

pytestmark = pytest.mark.slow


def _with_obstacles(name: str, obstacles: list[tuple[float, float, float, float]]) -> Any:
    data = load_scenario(f"scenarios/stress/{name}.toml").model_dump()
    data["obstacles"] = [{"center_xy_m": [x, y], "height_m": h, "radius_m": r}
                         for x, y, h, r in obstacles]
    return parse_scenario(data, f"{name} with other obstacles")


CASES = {
    # a wall 102 m wide right of the path (two discs of 26 m), where the slots are: was 3
    # collisions, clearance −23.8 m
    "wall": ("gap", [(1500.0, -50.0, 400.0, 26.0), (1500.0, -100.0, 400.0, 26.0)], 31, 100.0),
    # a target that stops among three towers, every orbit radius crossing one: was 3
    # collisions, clearance −11.9 m, 51.8 s infeasible
    "parked_among_towers": ("stop_and_go", [(350.0, -50.0, 400.0, 15.0),
                                            (420.0, 40.0, 400.0, 15.0),
                                            (300.0, -120.0, 400.0, 15.0)], 123, 120.0),
    # roofs 0.5 m below and above the lowest UAV's 300 m: was 1 collision (then 8 guard
    # interventions; since the separation guard holds its escapes the swarm flies past
    # them clear, 3.7 m, without the obstacle guard: the roofs count as in the way for the
    # formation and the references' clamp too)
    "low_roofs": ("gap", [(1000.0, -70.0, 299.5, 30.0), (2000.0, -70.0, 300.5, 30.0)], 77,
                  120.0),
}
# the layouts only the obstacle guard keeps the UAVs out of
GUARD_NEEDED = {"wall", "parked_among_towers"}


@pytest.mark.parametrize("case", sorted(CASES))
def test_no_uav_flies_into_an_obstacle_it_cannot_avoid_by_the_formation(case: str) -> None:
    name, obstacles, seed, duration = CASES[case]
    scenario = _with_obstacles(name, obstacles)
    m, _ = simulate(scenario, seed=seed, duration_s=duration)
    assert m["collisions"] == 0 and m["outcome"] != "failed", m
    assert m["min_obstacle_clearance_m"] >= 2.0, m  # horizontal, whatever the height
    assert m["min_pair_distance_m"] >= scenario.formation.separation_min_m, m
    if case in GUARD_NEEDED:
        assert m["obstacle_interventions"] > 0  # the guard, not luck
