"""Mission phases and the search (issue 15), offline: the pure decision, the sweep's geometry,
and whole missions that acquire, lose and reacquire their target."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.phases import ASSEMBLED_M, DISASSEMBLED_M, PHASE_CODES, Phase, next_phase
from gcs.pipeline import TrackingPipeline
from planner.config import load_scenario, resolve_scenario_path, with_overrides
from planner.search import (
    SearchRegion,
    ground_reach_m,
    revolution_s,
    search_orbit,
    sweep_centre,
    sweep_centres,
)
from swarmtrack.offline import simulate

pytestmark = pytest.mark.unit

PAPER = load_scenario(resolve_scenario_path("paper"))
A, S, T, R, H = Phase.ACQUIRE, Phase.ASSEMBLE, Phase.TRACK, Phase.REACQUIRE, Phase.HOLD


@pytest.mark.parametrize(("phase", "tracked", "lost", "rms", "expected"), [
    (A, False, False, None, A),
    (A, True, False, ASSEMBLED_M + 1, S),
    (A, True, False, ASSEMBLED_M - 1, T),
    (S, True, False, ASSEMBLED_M + 1, S),
    (S, True, False, ASSEMBLED_M, T),
    (T, True, False, DISASSEMBLED_M - 1, T),  # hysteresis: a spike is no re-assembly
    (T, True, False, DISASSEMBLED_M + 1, S),
    (T, True, True, 2.0, R),
    (R, True, True, None, R),
    (R, True, False, 3.0, T),
    (R, True, False, 50.0, S),
    (H, True, False, 1.0, H),
    (H, False, False, None, H),
])
def test_next_phase(phase: Phase, tracked: bool, lost: bool, rms: float | None,
                    expected: Phase) -> None:
    assert next_phase(phase, tracked, lost, rms) is expected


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


def _phases(rec_phase: list[float], t: list[float]) -> list[tuple[float, str]]:
    names = {code: p.value for p, code in PHASE_CODES.items()}
    out = []
    for k, code in enumerate(rec_phase):
        if not out or out[-1][1] != names[int(code)]:
            out.append((round(t[k], 1), names[int(code)]))
    return out


def test_a_target_600_m_off_cued_300_m_wrong_is_found_then_tracked() -> None:
    sc = with_overrides(PAPER, ["target.initial_xy_m=[0.0, -700.0]",
                                "target.cue_xy_m=[212.0, -912.0]", "target.cue_sigma_m=300.0"])
    metrics, rec = simulate(sc, duration_s=90.0)
    phases = _phases(rec.phase, rec.t_s)
    print("far target:", phases, {k: metrics[k] for k in (
        "acquisition_s", "assembly_s", "estimation_error_rms_m", "tracking_error_rms_m",
        "min_pair_distance_m", "tracked_fraction")})
    assert [p for _, p in phases] == ["acquire", "assemble", "track"]
    assert metrics["outcome"] == "completed"
    assert metrics["acquisition_s"] < 40.0 and metrics["assembly_s"] < 30.0
    assert metrics["estimation_error_rms_m"] <= 2.0
    assert metrics["tracking_error_rms_m"] <= 3.0
    assert metrics["min_pair_distance_m"] >= sc.formation.separation_min_m
    assert metrics["tracking_error_rms_run_m"] > metrics["tracking_error_rms_m"]  # the sweep


def test_a_10_s_radar_blackout_is_lost_then_reacquired() -> None:
    sc = with_overrides(PAPER, ["radar.outages_s=[[30.0, 40.0]]"])
    metrics, rec = simulate(sc, duration_s=60.0)
    phases = _phases(rec.phase, rec.t_s)
    assert [p for _, p in phases] == ["acquire", "track", "reacquire", "track"]
    lost_at, back_at = phases[2][0], phases[3][0]
    assert lost_at == pytest.approx(30.0 + sc.tracker.lost_after_s, abs=0.3)
    assert 40.0 <= back_at <= 42.0
    assert metrics["outcome"] == "completed_with_losses" and metrics["lost_events"] == 1
    assert metrics["estimation_error_max_m"] <= 4.0


def test_a_target_never_in_view_is_searched_for_at_the_cue() -> None:
    sc = with_overrides(PAPER, ["target.initial_xy_m=[30000.0, 30000.0]",
                                "target.cue_xy_m=[500.0, 500.0]", "target.cue_sigma_m=50.0"])
    metrics, rec = simulate(sc, duration_s=60.0)
    assert metrics["outcome"] == "target_not_acquired" and metrics["acquisition_s"] is None
    assert {p for _, p in _phases(rec.phase, rec.t_s)} == {"acquire"}
    end = np.asarray(rec.uav_true)[-1, :, :2]
    assert np.all(np.hypot(*(end - [500.0, 500.0]).T) < 100.0)  # sweeping about the cue
    assert metrics["min_pair_distance_m"] >= sc.formation.separation_min_m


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
