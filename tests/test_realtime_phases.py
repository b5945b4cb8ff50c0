"""A start that always acquires, in real time over UDP on 127.0.0.1 (issue 15): a station
started after its emulators, a target far from the swarm cued wrong, a radar blackout, a
target never in view. Each mission says in its phases, events and outcome what happened."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gcs.outcome import EXIT_TARGET_NOT_ACQUIRED, exit_code_of
from planner.config import with_overrides
from swarmtrack.launch import free_base_port, launch_sim
from tests.support.station import events, run_station, scenario

pytestmark = pytest.mark.integration


CHI2_2DOF_999 = 13.82  # the χ² point of 2 degrees of freedom at 0.999


def _target_errors(station: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per recorded step with a track: its time, the position NEES ``dᵀ P⁻¹ d`` against the
    emulator's truth, and the position error ``|d|`` in metres (the station's arrays, as
    :func:`gcs.metrics.compute_metrics` reads them)."""
    a = station.arrays()
    tracked = np.isfinite(a["target_est"][:, 0])
    d = (a["target_est"] - a["target_true"])[tracked, :2]
    p = a["target_cov"][tracked, :2, :2]
    nees = np.einsum("ti,ti->t", d, np.linalg.solve(p, d[..., None])[..., 0])
    return a["t_s"][tracked], nees, np.hypot(d[:, 0], d[:, 1])


def _phases(station: Any) -> list[str]:
    return [e["to"] for e in events(station, "phase_changed")]


def _fly(tmp_path: Path, sets: list[str], duration_s: float, delay_s: float = 0.0,
         ) -> tuple[Any, dict[str, Any], Any]:
    sc = with_overrides(scenario(), sets) if sets else scenario()
    base = free_base_port(3)
    extra = ["--duration", "0"] + [a for s in sets for a in ("--set", s)]
    with launch_sim("paper", base, extra):
        time.sleep(delay_s)
        station, summary = run_station(base, duration_s, tmp_path / "mission", sc=sc)
    print(sets, delay_s, _phases(station), {k: summary.get(k) for k in (
        "outcome", "acquisition_s", "assembly_s", "estimation_error_rms_m",
        "tracking_error_rms_m", "tracked_fraction", "lost_events", "min_pair_distance_m")})
    return station, summary, sc


def test_a_station_started_10_s_after_its_emulators_acquires_and_tracks(
        tmp_path: Path) -> None:
    """The swarm loitered while the target drove 200 m on: acquired, assembled, tracked. The
    beams lose it for a moment while the swarm catches up from behind (lost at about 22 s,
    reacquired within 0.5 s, in most runs: ``completed_with_losses``), never the mission."""
    station, summary, sc = _fly(tmp_path, [], 30.0, delay_s=10.0)
    assert summary["mode"] == "realtime"
    assert summary["outcome"] in ("completed", "completed_with_losses")
    assert summary["tracked_fraction"] >= sc.scenario.min_tracked_fraction
    assert station.start_t_s is not None and station.start_t_s >= 9.0  # the world ran on
    assert _phases(station)[-2:] == ["track", "hold"]
    assert summary["acquisition_s"] < 5.0
    assert summary["estimation_error_rms_m"] <= 2.5
    assert summary["tracking_error_rms_m"] <= 3.0


def test_a_target_600_m_off_cued_with_300_m_of_error_is_acquired_then_tracked(
        tmp_path: Path) -> None:
    sets = ["target.initial_xy_m=[0.0, -700.0]", "target.cue_xy_m=[212.0, -912.0]",
            "target.cue_sigma_m=300.0"]
    station, summary, sc = _fly(tmp_path, sets, 70.0)
    phases = _phases(station)
    # the beams may lose it for a moment while the swarm flies from the sweep to its slots
    assert phases[0] == "assemble" and phases[-2:] == ["track", "hold"]
    assert set(phases) <= {"assemble", "reacquire", "track", "hold"}
    assert summary["outcome"] in ("completed", "completed_with_losses")
    assert summary["tracked_fraction"] >= sc.scenario.min_tracked_fraction
    assert summary["acquisition_s"] < 45.0
    assert summary["estimation_error_rms_m"] <= 2.5
    assert summary["tracking_error_rms_m"] <= 4.0
    assert summary["min_pair_distance_m"] >= sc.formation.separation_min_m


def test_a_10_s_radar_blackout_is_lost_then_reacquired(tmp_path: Path) -> None:
    station, summary, sc = _fly(tmp_path, ["radar.outages_s=[[15.0, 25.0]]"], 40.0)
    phases = _phases(station)
    assert phases[-3:] == ["reacquire", "track", "hold"]
    assert events(station, "target_lost") and events(station, "target_reacquired")
    assert summary["outcome"] == "completed_with_losses" and summary["lost_events"] == 1
    lost = events(station, "phase_changed")[-3]
    assert 19.5 <= lost["t_s"] <= 21.5  # 5 s (lost_after_s) after the last return
    # How far the coast drifts depends on what the target does in those 10 s (4.8-5.1 m at
    # the loss in real time); what must hold is that the filter knows: every estimate of the
    # coast inside its own 99.9 % ellipse (the point is each sample's; the samples are
    # correlated, so a run's miss rate is somewhat above 0.1 %; 6.7 was the worst seen), and
    # the error under 3 m from 2 s after the last return to the end.
    t_s, nees, err_m = _target_errors(station)
    coast = (t_s > 15.0) & (t_s <= 25.0)
    assert coast.sum() >= 80 and nees[coast].max() <= CHI2_2DOF_999
    back = events(station, "target_reacquired")[-1]["t_s"]
    assert back <= 26.0 and err_m[t_s >= back + 2.0].max() <= 3.0


def test_a_target_never_in_view_is_not_acquired_and_says_so(tmp_path: Path) -> None:
    sets = ["target.initial_xy_m=[30000.0, 30000.0]", "target.cue_xy_m=[400.0, 300.0]"]
    station, summary, sc = _fly(tmp_path, sets, 20.0)
    assert summary["outcome"] == "target_not_acquired"
    assert exit_code_of(summary, sc) == EXIT_TARGET_NOT_ACQUIRED
    assert _phases(station) == ["hold"]  # from acquire, never out of it
    assert station.pipeline.search is not None  # it was sweeping the cue's region
