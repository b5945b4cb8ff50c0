"""Whole missions offline that acquire, lose and reacquire their target (issue 15): a target
600 m off cued 300 m wrong, a 10 s radar blackout, a target never in view. 60–90 s each."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.phases import phase_spans
from planner.config import load_scenario, resolve_scenario_path, with_overrides
from swarmtrack.offline import simulate

pytestmark = pytest.mark.slow

PAPER = load_scenario(resolve_scenario_path("paper"))


def _phases(rec_phase: list[float], t: list[float]) -> list[tuple[float, str]]:
    return [(round(t0, 1), name) for name, t0, _ in phase_spans(t, rec_phase)]


@pytest.mark.parametrize("seed", [None, 12])
def test_a_target_600_m_off_cued_300_m_wrong_is_found_then_tracked(seed: int | None) -> None:
    """Seed 12 came out of the sweep with UAV 3 behind UAV 1 in the lane to its slot: by UAV
    number it had to pass, the separation guard held it back, and it never assembled
    (tracking 32 m RMS) until the slots were assigned by position (planner.assignment)."""
    sc = with_overrides(PAPER, ["target.initial_xy_m=[0.0, -700.0]",
                                "target.cue_xy_m=[212.0, -912.0]", "target.cue_sigma_m=300.0"])
    metrics, rec = simulate(sc, duration_s=90.0, seed=seed)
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
