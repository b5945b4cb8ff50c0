"""Mission phases and the search (issue 15), offline: the pure decision, the sweep's geometry
and a new cue (whole missions: tests/test_phases_missions.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.phases import (
    ASSEMBLED_M,
    DISASSEMBLED_M,
    PHASE_CODES,
    Phase,
    next_phase,
    phase_spans,
)
from gcs.pipeline import TrackingPipeline
from planner.config import load_scenario, resolve_scenario_path
from planner.search import (
    SearchRegion,
    ground_reach_m,
    revolution_s,
    search_orbit,
    sweep_centre,
    sweep_centres,
)

pytestmark = pytest.mark.unit

PAPER = load_scenario(resolve_scenario_path("paper"))
A, S, T, R, H = Phase.ACQUIRE, Phase.ASSEMBLE, Phase.TRACK, Phase.REACQUIRE, Phase.HOLD


@pytest.mark.parametrize(("phase", "tracked", "lost", "errors", "expected"), [
    (A, False, False, None, A),
    (A, True, False, [1.0, ASSEMBLED_M + 1], S),  # every member in its slot, not the mean
    (A, True, False, [ASSEMBLED_M - 1] * 3, T),
    (S, True, False, [ASSEMBLED_M + 1], S),
    (S, True, False, [ASSEMBLED_M, 0.0], T),
    (T, True, False, [DISASSEMBLED_M - 1] * 3, T),  # hysteresis: a spike is no re-assembly
    (T, True, False, [0.0, 0.0, 1.5 * DISASSEMBLED_M], T),  # RMS 0.87 of the limit
    (T, True, False, [DISASSEMBLED_M + 1] * 3, S),
    (T, True, True, [2.0], R),
    (R, True, True, None, R),
    (R, True, False, [3.0], T),
    (R, True, False, [50.0], S),
    (H, True, False, [1.0], H),
    (H, False, False, None, H),
])
def test_next_phase(phase: Phase, tracked: bool, lost: bool,
                                      errors: list[float] | None, expected: Phase) -> None:
    assert next_phase(phase, tracked, lost, errors) is expected


def test_an_assembly_whose_references_reached_the_slots_ends_in_track() -> None:
    """A formation the swarm cannot hold to 10 m (Table 2's case 4) still gets a track
    phase once the assembly's references are in the slots."""
    assert next_phase(S, True, False, [25.0, 3.0], assembled=True) is T
    assert next_phase(A, True, False, [25.0, 3.0], assembled=True) is S  # first, assemble
    assert next_phase(R, True, False, [25.0], assembled=True) is S


@pytest.mark.parametrize("radius_m", [100.0, 900.0, 1500.0, 4000.0])
def test_the_sweep_centres_cover_the_region(radius_m: float) -> None:
    """Every point of the disc lies within one orbit's reach of a centre."""
    region = SearchRegion(np.array([250.0, -40.0]), radius_m)
    orbit_r, reach = 30.0, ground_reach_m(PAPER.radar, 300.0)
    centres = sweep_centres(region, orbit_r, reach)
    g = np.linspace(-radius_m, radius_m, 61)
    pts = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    pts = pts[np.hypot(*pts.T) <= radius_m] + region.centre_xy_m
    d = np.min(np.linalg.norm(pts[:, None, :] - centres[None, :, :], axis=2), axis=1)
    assert np.all(d <= reach - orbit_r)
    assert (len(centres) == 1) == (radius_m <= reach - orbit_r)


def test_the_search_orbit_is_flyable_and_keeps_the_link() -> None:
    sc = PAPER
    pos = np.array([u.initial_position_m[:2] for u in sc.uavs]) + np.array([0.0, -700.0])
    alt = np.array([u.initial_position_m[2] for u in sc.uavs])
    plan = search_orbit(np.array([600.0, 0.0]), pos, alt, 0.0, sc.airframe, sc.formation,
                        sc.radar, [])
    speed = plan.rate_radps * plan.radius_m
    assert plan.feasible
    assert sc.airframe.speed_min_mps < speed <= sc.airframe.speed_max_mps
    assert plan.rate_radps <= sc.airframe.yaw_rate_limit_radps
    chord = 2 * plan.radius_m * math.sin(math.pi / 3)  # 3 UAVs, 120° apart
    f = sc.formation
    assert f.separation_min_m < chord <= f.comm_radius_m - f.comm_margin_m
    # the beam turns at the airframe's limit: a revolution in 2π / (0.9 β̇_max)
    assert revolution_s(plan.radius_m, speed) == pytest.approx(
        2 * math.pi / (0.9 * sc.airframe.yaw_rate_limit_radps))
    region = SearchRegion.of(np.zeros(2), 1000.0)
    reach = ground_reach_m(sc.radar, 300.0)
    rev = revolution_s(plan.radius_m, speed)
    seen = {tuple(sweep_centre(region, 5.0, 5.0 + k * rev + 1.0, plan.radius_m, speed, reach))
            for k in range(len(sweep_centres(region, plan.radius_m, reach)))}
    assert len(seen) == len(sweep_centres(region, plan.radius_m, reach))  # one per revolution


def test_phase_spans_read_a_recording() -> None:
    codes = [PHASE_CODES[p] for p in (A, A, S, T, T, R, T, H)]
    t = [0.1 * k for k in range(1, 9)]
    assert [(p, round(a, 1), round(b, 1)) for p, a, b in phase_spans(t, codes)] == [
        ("acquire", 0.1, 0.2), ("assemble", 0.3, 0.3), ("track", 0.4, 0.5),
        ("reacquire", 0.6, 0.6), ("track", 0.7, 0.7), ("hold", 0.8, 0.8)]


def test_a_new_cue_restarts_the_sweep_about_it() -> None:
    pipe = TrackingPipeline(PAPER)
    beliefs = {i: (np.array([*u.initial_position_m, 0.0, 0.0]), np.eye(5))
               for i, u in enumerate(PAPER.uavs)}
    for k in range(15):
        pipe.fuse(0.1 * k, [], {i: b[0] for i, b in beliefs.items()})
        pipe.command(0.1 * k, beliefs, 0.1)
    assert pipe.search is not None
    assert np.allclose(pipe.search.centre_xy_m, PAPER.target.initial_xy_m)
    pipe.set_cue(np.array([900.0, 900.0]), 40.0)
    assert pipe.search is None
    out = pipe.command(1.6, beliefs, 0.1)
    assert out.phase is Phase.ACQUIRE and out.formation is not None
    assert np.allclose(pipe.search.centre_xy_m, [900.0, 900.0])


def test_no_members_no_sweep_and_no_crash() -> None:
    """Every vehicle silent or released while acquiring: nothing to command (a sweep of no
    UAVs divided by zero)."""
    pipe = TrackingPipeline(PAPER)
    for k in range(30):
        pipe.fuse(0.1 * k, [], {})
        out = pipe.command(0.1 * k, {}, 0.1)
    assert out.phase is Phase.ACQUIRE and out.commands == {} and pipe.search is None
