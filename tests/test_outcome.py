"""Honest outcomes (issue 15, "Honest outcomes"): every run ends with an outcome and an exit
status that says it; a target never seen is ``target_not_acquired``, never "done"."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.outcome import (
    EXIT_ABORTED,
    EXIT_BELOW_MIN_TRACKED,
    EXIT_FAILED,
    EXIT_TARGET_NOT_ACQUIRED,
    exit_code,
    exit_code_of,
    mission_outcome,
    tracking_figures,
)
from planner.config import load_scenario, with_overrides
from swarmtrack.cli import main
from swarmtrack.offline import simulate
from tests.support.api_memory import AUTH, call, make_app

pytestmark = pytest.mark.unit

PAPER = load_scenario("scenarios/paper.toml")  # lost_after_s 5, min_tracked_fraction 0.9


def _arrays(confirmed: np.ndarray, seen: np.ndarray, dt: float = 0.1) -> dict[str, np.ndarray]:
    n = len(confirmed)
    est = np.full((n, 5), np.nan)
    est[confirmed] = 1.0
    return {"t_s": dt * np.arange(n), "target_est": est,
            "visible": np.stack([seen, np.zeros(n, bool)], axis=1).astype(float)}


def test_acquisition_losses_and_fraction_from_the_arrays() -> None:
    n = 400
    confirmed = np.arange(n) >= 20  # a track from 2.0 s
    seen = confirmed & ~((np.arange(n) >= 100) & (np.arange(n) < 200))  # 10 s blackout
    f = tracking_figures(_arrays(confirmed, seen), PAPER)
    # lost once 5 s have passed since the last fix (steps 150..199), tracked again at 200
    assert f["acquisition_s"] == 2.0 and f["lost_events"] == 1
    assert f["tracked_fraction"] == pytest.approx(1 - 50 / 380, abs=1e-4)
    never = tracking_figures(_arrays(np.zeros(n, bool), np.zeros(n, bool)), PAPER)
    assert never == {"acquisition_s": None, "tracked_fraction": 0.0, "lost_events": 0}


@pytest.mark.parametrize("metrics, end, error, outcome, code", [
    ({"acquisition_s": 1.0, "tracked_fraction": 1.0, "lost_events": 0}, "duration", None,
     "completed", 0),
    ({"acquisition_s": 1.0, "tracked_fraction": 0.95, "lost_events": 1}, "duration", None,
     "completed_with_losses", 0),
    ({"acquisition_s": 1.0, "tracked_fraction": 0.5, "lost_events": 1}, "duration", None,
     "completed_with_losses", EXIT_BELOW_MIN_TRACKED),
    ({"acquisition_s": None, "tracked_fraction": 0.0, "lost_events": 0}, "duration", None,
     "target_not_acquired", EXIT_TARGET_NOT_ACQUIRED),
    ({"acquisition_s": 1.0, "tracked_fraction": 1.0, "lost_events": 0}, None, None,
     "aborted", EXIT_ABORTED),
    ({}, "duration", "RuntimeError: boom", "failed", EXIT_FAILED),
    # two UAVs inside the minimum separation, no collision: tracked throughout, yet failed
    # (the hostile sweep: a pair 6.6 m apart was "completed", exit 0)
    ({"acquisition_s": 1.0, "tracked_fraction": 1.0, "lost_events": 0,
      "separation_breaches": 1}, "duration", None, "failed", EXIT_FAILED),
])
def test_outcomes_and_exit_codes(metrics: dict[str, object], end: str | None,
                                 error: str | None, outcome: str, code: int) -> None:
    got = mission_outcome(metrics, end, PAPER, error)
    assert got == outcome and exit_code(got, metrics, PAPER) == code


def test_no_step_flown_is_a_failure() -> None:
    assert exit_code_of({"control_steps": 0, "outcome": "completed"}, PAPER) == EXIT_FAILED


def test_a_target_never_in_view_is_not_acquired_offline() -> None:
    far = with_overrides(PAPER, ["target.initial_xy_m=[30000.0, 30000.0]"])
    metrics, _rec = simulate(far, duration_s=8.0)
    assert metrics["outcome"] == "target_not_acquired" and metrics["acquisition_s"] is None
    near, _ = simulate(PAPER, duration_s=8.0)
    assert near["outcome"] == "completed" and 0.0 < near["acquisition_s"] < 3.0
    assert near["tracked_fraction"] == 1.0 and near["lost_events"] == 0


def test_simulate_exits_non_zero_when_the_target_is_not_acquired(tmp_path: object) -> None:
    args = ["simulate", "paper", "--duration", "6", "--json", "--output",
            f"{tmp_path}/run.npz", "--set", "target.initial_xy_m=[30000.0, 30000.0]"]
    assert main(args) == EXIT_TARGET_NOT_ACQUIRED


def test_health_is_degraded_while_a_flying_mission_does_not_track() -> None:
    app, _service, launcher = make_app()
    call(app, "POST", "/api/v1/missions", json={"scenario_name": "paper"}, headers=AUTH)
    call(app, "POST", "/api/v1/missions/1/start", headers=AUTH)
    assert call(app, "GET", "/health").json()["status"] == "ok"
    station = launcher.stations[0]
    seen = station.target()
    for phase in ("acquire", "assemble", "reacquire"):
        station.target = (  # type: ignore[method-assign]
            lambda p=phase: seen.model_copy(update={"phase": p}))
        assert call(app, "GET", "/health").json() == {"status": "degraded",
                                                     "mission_state": "running"}
    station.finish("duration")
    mission = call(app, "GET", "/api/v1/missions/1", headers=AUTH).json()
    assert mission["state"] == "done" and mission["outcome"] == "completed"


def test_an_infeasible_formation_is_reported_not_hidden() -> None:
    """Issue 16: the recorded formation read "feasible" at every step while the optimiser
    found nothing feasible; the swarm flies the last feasible one, and now says so."""
    import dataclasses

    from gcs.pipeline import StepOutput, TrackingPipeline
    from gcs.station import GroundStation, StationConfig

    pipeline = TrackingPipeline(PAPER)
    solve = pipeline.formation.solve
    calls = {"n": 0}

    def sometimes_infeasible(*args: object, **kw: object) -> object:
        res = solve(*args, **kw)  # type: ignore[arg-type]
        calls["n"] += 1
        if 30 <= calls["n"] < 50:
            return dataclasses.replace(res, feasible=False, violations=("separation_1_2",))
        return res

    pipeline.formation.solve = sometimes_infeasible  # type: ignore[method-assign]
    metrics, rec = simulate(PAPER, duration_s=8.0, pipeline=pipeline)
    feasible = np.asarray(rec.formation)[:, 3]
    assert np.sum(feasible == 0.0) == 20 and metrics["formation_infeasible_s"] == 2.0
    station = GroundStation(PAPER, StationConfig.local(3))
    bad = dataclasses.replace(pipeline.last_formation, feasible=False, violations=("x",))
    for solved in (pipeline.last_formation, bad, bad, pipeline.last_formation):
        station.control._note_formation(1.0, StepOutput({}, {}, pipeline.last_formation, None, None,
                                                formation_solved=solved))
    kinds = [e[1] for e in station._pending_events]
    assert kinds == ["formation_infeasible", "formation_feasible"]

