"""How a mission ended, in one word, and the exit code that says it (a pure decision).

A step is *tracking* when the target has a confirmed track (``target_est`` finite) that has
had a radar fix (a UAV saw it: ``visible``) within ``tracker.lost_after_s``. From the
recorded arrays alone, so the offline loop and the station decide alike:

- ``acquisition_s``: mission time from the first step to the first tracking step (None:
  never acquired);
- ``tracked_fraction``: the tracking share of the steps from acquisition on;
- ``lost_events``: how often tracking stopped after acquisition.

Outcomes, first that applies:

=========================  ===================================================  ====
outcome                    when                                                 exit
=========================  ===================================================  ====
``failed``                 the station raised, a UAV hit an obstacle or the     1
                           ground (``collisions``, ``ground_collisions``), or
                           two came closer than ``separation_min_m``
                           (``separation_breaches``: what the envelope never
                           allows, collision or not)
``aborted``                stopped before its duration (operator, signal)       5
``target_not_acquired``    the duration passed without a confirmed track        3
``completed_with_losses``  lost at least once, or tracked below                 0 / 4
                           ``scenario.min_tracked_fraction`` (then exit 4)
``completed``              tracked throughout after acquisition                 0
=========================  ===================================================  ====

Exit 2 stays the commands' "bad arguments".
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from planner.config import Scenario

OUTCOMES = ("completed", "completed_with_losses", "target_not_acquired", "aborted", "failed")
#: the metrics that fail a mission whatever else it did
SAFETY_BREACHES = ("collisions", "ground_collisions", "separation_breaches")
EXIT_FAILED = 1
EXIT_TARGET_NOT_ACQUIRED = 3
EXIT_BELOW_MIN_TRACKED = 4
EXIT_ABORTED = 5


def tracking_steps(a: Mapping[str, np.ndarray], lost_after_s: float) -> np.ndarray:
    """``[T]`` bool: the steps with a confirmed track fixed within ``lost_after_s``."""
    t = np.asarray(a["t_s"], float)
    if not len(t):
        return np.zeros(0, bool)
    confirmed = np.isfinite(np.asarray(a["target_est"], float)[:, 0])
    seen = np.any(np.asarray(a["visible"], float) > 0.5, axis=1) & confirmed
    last_seen = np.maximum.accumulate(np.where(seen, t, -np.inf))
    out: np.ndarray = confirmed & (t - last_seen <= lost_after_s + 1e-9)
    return out


def tracking_figures(a: Mapping[str, np.ndarray], scenario: Scenario) -> dict[str, Any]:
    """``acquisition_s``, ``tracked_fraction``, ``lost_events`` (see the module docstring)."""
    t = np.asarray(a["t_s"], float)
    tracking = tracking_steps(a, scenario.tracker.lost_after_s)
    if not tracking.any():
        return {"acquisition_s": None, "tracked_fraction": 0.0, "lost_events": 0}
    first = int(np.argmax(tracking))
    after = tracking[first:]
    lost = int(np.sum(after[:-1] & ~after[1:]))
    return {"acquisition_s": round(float(t[first] - t[0]), 3),
            "tracked_fraction": round(float(np.mean(after)), 4), "lost_events": lost}


def mission_outcome(metrics: Mapping[str, Any], end_reason: str | None,
                    scenario: Scenario, error: str | None = None) -> str:
    """The outcome of a run whose metrics (with :func:`tracking_figures`) are ``metrics``."""
    if error is not None or any(metrics.get(k, 0) for k in SAFETY_BREACHES):
        return "failed"
    if end_reason != "duration":
        return "aborted"
    if metrics.get("acquisition_s") is None:
        return "target_not_acquired"
    fraction = float(metrics.get("tracked_fraction") or 0.0)
    if metrics.get("lost_events", 0) or fraction < scenario.scenario.min_tracked_fraction:
        return "completed_with_losses"
    return "completed"


def exit_code(outcome: str, metrics: Mapping[str, Any], scenario: Scenario) -> int:
    """The command's exit status for ``outcome`` (table in the module docstring)."""
    if outcome == "failed":
        return EXIT_FAILED
    if outcome == "aborted":
        return EXIT_ABORTED
    if outcome == "target_not_acquired":
        return EXIT_TARGET_NOT_ACQUIRED
    fraction = float(metrics.get("tracked_fraction") or 0.0)
    if fraction < scenario.scenario.min_tracked_fraction:
        return EXIT_BELOW_MIN_TRACKED
    return 0


def exit_code_of(summary: Mapping[str, Any], scenario: Scenario) -> int:
    """The exit status of a station's or a run's summary (no step flown: failed)."""
    if summary.get("error") or not summary.get("control_steps"):
        return EXIT_FAILED
    outcome = summary.get("outcome") or mission_outcome(summary, summary.get("end_reason"),
                                                        scenario)
    return exit_code(str(outcome), summary, scenario)
