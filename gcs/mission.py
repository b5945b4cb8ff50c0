"""A mission's records: the SQLite store, the per-step arrays for metrics, truth kept apart.

:class:`MissionRecorder` writes every control step to the :class:`~gcs.records.MissionStore`
(target and UAV estimates, formation, references, commands, solve times), events and link
figures, and keeps the same step in arrays shaped like
:meth:`gcs.records.recording.Recording.arrays`
so :func:`gcs.metrics.compute_metrics` gives the figures ``swarmtrack simulate`` prints.

Truth (the simulator channel's SWARMTRACK_TARGET_TRUTH / SWARMTRACK_UAV_TRUTH) goes only to
the store's truth tables and to the ``*_true`` arrays, joined by step at the end: nothing in
the estimation path reads it. :func:`truth_target_enu` and :func:`truth_uav_enu` convert it to
the planner's ENU states.

:func:`find_resumable` reads the store of a previous ground-station process: the latest
mission of the scenario that did not end, with its start time and last state (no truth).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gcs.phases import PHASE_CODES
from gcs.pipeline import StepOutput
from gcs.records import MissionSnapshot, MissionStore, latest_state, list_missions, rows
from planner.angles import FloatArray
from planner.config import Scenario
from planner.frames import ned_to_enu, yaw_ned_to_enu

ENDED_STATES = ("done", "aborted")


def truth_target_enu(msg: Any) -> FloatArray:
    """SWARMTRACK_TARGET_TRUTH (NED) as the tracker's ``[x, y, θ, V, ω]`` (ENU, ω CCW)."""
    p = ned_to_enu([msg.x_m, msg.y_m, msg.z_m])
    return np.array([p[0], p[1], float(yaw_ned_to_enu(float(msg.yaw_rad))),
                     float(msg.speed_mps), -float(msg.yaw_rate_radps)])


def truth_uav_enu(msg: Any) -> FloatArray:
    """SWARMTRACK_UAV_TRUTH (NED) as the UAV state ``[x, y, z, φ, β]`` (ENU)."""
    p = ned_to_enu([msg.x_m, msg.y_m, msg.z_m])
    return np.array([p[0], p[1], p[2], float(msg.pitch_rad),
                     float(yaw_ned_to_enu(float(msg.yaw_rad)))])


@dataclass(frozen=True)
class Resumable:
    """A mission a restarted station carries on: its id, start time and last state."""

    mission_id: int
    start_t_s: float
    snapshot: MissionSnapshot


def find_resumable(path: Path, scenario_name: str) -> Resumable | None:
    """The latest mission of ``scenario_name`` in the store at ``path`` that has not ended."""
    if not path.exists():
        return None
    missions = [m for m in list_missions(path) if m["scenario_name"] == scenario_name]
    if not missions or missions[-1]["state"] in ENDED_STATES or missions[-1]["state"] is None:
        return None
    mid = int(missions[-1]["id"])
    running = [r for r in rows(path, "mission_states", mid) if r["state"] == "running"]
    if not running:
        return None
    return Resumable(mid, float(running[0]["t_s"]), latest_state(path, mid))


class MissionRecorder:
    """Store writer and metric arrays for one mission of ``scenario`` (``I`` UAV slots)."""

    def __init__(self, scenario: Scenario, store: MissionStore | None, mission_id: int | None,
                 link_figures_period_s: float = 1.0) -> None:
        self.scenario = scenario
        self.store = store
        self.mission_id = mission_id
        self.count = len(scenario.uavs)
        self.dt_s = scenario.scenario.dt_s
        self.link_figures_period_s = link_figures_period_s
        self._last_link_s: float | None = None
        self.events: list[dict[str, Any]] = []
        self.steps: dict[str, list[Any]] = {k: [] for k in (
            "t_s", "target_est", "target_cov", "uav_est", "reference", "inputs", "visible",
            "solve_ms", "formation", "phase")}
        self._truth_target: dict[int, FloatArray] = {}
        self._truth_uav: dict[tuple[int, int], FloatArray] = {}

    @classmethod
    def create(cls, scenario: Scenario, store: MissionStore | None, t_s: float,
               resume: Resumable | None = None) -> MissionRecorder:
        """A new mission in ``store`` (state ``running`` at ``t_s``), or carry on ``resume``."""
        if store is None:
            return cls(scenario, None, None)
        if resume is not None:
            rec = cls(scenario, store, resume.mission_id)
            rec.event(t_s, "mission_resumed", {"start_t_s": resume.start_t_s,
                                               "last_t_s": resume.snapshot.last_t_s})
            return rec
        mid = store.create_mission(scenario.scenario.name,
                                   json.loads(scenario.model_dump_json()))
        store.set_state(mid, t_s, "running")
        return cls(scenario, store, mid)

    # -- rows -------------------------------------------------------------------------------
    def event(self, t_s: float, kind: str, detail: dict[str, Any] | None = None) -> None:
        self.events.append({"t_s": t_s, "kind": kind, **(detail or {})})
        if self.store is not None and self.mission_id is not None:
            self.store.insert_event(self.mission_id, t_s, kind, detail)

    def set_state(self, t_s: float, state: str, detail: Any | None = None) -> None:
        if self.store is not None and self.mission_id is not None:
            self.store.set_state(self.mission_id, t_s, state, detail)

    def radar(self, t_s: float, system_id: int, z: FloatArray, variances: FloatArray,
              status: str | None = None) -> None:
        """One received radar return and what became of it (the store's
        ``radar_returns``)."""
        if self.store is not None and self.mission_id is not None:
            self.store.insert_radar(self.mission_id, t_s, system_id, z, variances, status)

    def link_health(self, t_s: float, system_id: int, health: Any) -> None:
        if self.store is None or self.mission_id is None:
            return
        self.store.insert_link_health(self.mission_id, system_id, health, t_s=t_s)

    def link_figures_due(self, t_s: float) -> bool:
        if self._last_link_s is None or t_s - self._last_link_s >= self.link_figures_period_s:
            self._last_link_s = t_s
            return True
        return False

    def step(self, t_s: float, out: StepOutput, beliefs: dict[int, tuple[FloatArray, FloatArray]],
             visible: set[int], commands: dict[int, FloatArray]) -> None:
        """Record one control step (indices are UAV indices; the store uses system ids)."""
        nan5 = np.full(5, np.nan)
        n = self.count
        s = self.steps
        s["t_s"].append(t_s)
        s["target_est"].append(out.target_mean if out.target_mean is not None else nan5)
        s["target_cov"].append(out.target_cov if out.target_cov is not None
                               else np.full((5, 5), np.nan))
        s["uav_est"].append(np.stack([beliefs[i][0] if i in beliefs else nan5 for i in range(n)]))
        s["reference"].append(np.stack([out.references.get(i, nan5) for i in range(n)]))
        s["inputs"].append(np.stack([commands.get(i, np.full(3, np.nan)) for i in range(n)]))
        s["visible"].append([i in visible for i in range(n)])
        s["solve_ms"].append([out.solve_time_s.get(i, np.nan) * 1e3 for i in range(n)])
        s["formation"].append(out.formation_row)
        s["phase"].append(PHASE_CODES[out.phase])
        f = out.formation
        if self.store is None or self.mission_id is None:
            return
        st, mid = self.store, self.mission_id
        if out.target_mean is not None and out.target_cov is not None:
            st.insert_estimate(mid, t_s, "target", out.target_mean, out.target_cov)
        for i, (mean, cov) in sorted(beliefs.items()):
            st.insert_estimate(mid, t_s, f"uav{i + 1}", mean, cov)
        if f is not None:
            solved = out.formation_solved or f
            st.insert_formation(mid, t_s, f.alpha_rad, f.range_m, f.rotation_rad,
                                f.fim_logdet, solved.feasible, f.mode)
        for i, ref in sorted(out.references.items()):
            st.insert_reference(mid, t_s, i + 1, ref)
        for i, u in sorted(commands.items()):
            st.insert_command(mid, t_s, i + 1, u)
        for i, dur in sorted(out.solve_time_s.items()):
            res = out.results.get(i)
            st.insert_solve_time(mid, t_s, "cilqg", dur, i + 1,
                                 None if res is None else res.iterations,
                                 None if res is None else res.converged)
        st.insert_solve_time(mid, t_s, "ukf", out.ukf_time_s)
        if out.formation is not None:
            st.insert_solve_time(mid, t_s, "formation", out.formation_time_s)

    # -- truth (evaluation only) ------------------------------------------------------------
    def _key(self, t_s: float) -> int:
        return int(round(t_s / self.dt_s))

    def truth_target(self, t_s: float, state: FloatArray) -> None:
        self._truth_target[self._key(t_s)] = state
        if self.store is not None and self.mission_id is not None:
            self.store.insert_truth_target(self.mission_id, t_s, state)

    def truth_uav(self, t_s: float, index: int, state: FloatArray) -> None:
        self._truth_uav[(self._key(t_s), index)] = state
        if self.store is not None and self.mission_id is not None:
            self.store.insert_truth_uav(self.mission_id, t_s, index + 1, state)

    def arrays(self, upto: int | None = None, start: int = 0) -> dict[str, np.ndarray]:
        """The run's arrays (``T`` steps, ``I`` UAVs) with truth joined by step (NaN: none);
        steps ``start`` to ``upto`` only (a reader on another thread, while steps are
        appended, takes the count it was shown; an observer takes the new ones)."""
        n_steps = len(self.steps["t_s"]) if upto is None else upto
        steps = {k: v[start:n_steps] for k, v in self.steps.items()}
        out = {k: np.asarray(v, dtype=float) for k, v in steps.items()}
        if not steps["t_s"]:
            n = self.count
            out.update(target_est=np.zeros((0, 5)), target_cov=np.zeros((0, 5, 5)),
                       uav_est=np.zeros((0, n, 5)), reference=np.zeros((0, n, 5)),
                       inputs=np.zeros((0, n, 3)), visible=np.zeros((0, n)),
                       solve_ms=np.zeros((0, n)), formation=np.zeros((0, 4)),
                       phase=np.zeros(0))
        nan5 = np.full(5, np.nan)
        keys = [self._key(t) for t in steps["t_s"]]
        out["target_true"] = np.asarray([self._truth_target.get(k, nan5) for k in keys],
                                        dtype=float).reshape(len(keys), 5)
        out["uav_true"] = np.asarray(
            [[self._truth_uav.get((k, i), nan5) for i in range(self.count)] for k in keys],
            dtype=float).reshape(len(keys), self.count, 5)
        return out

    def close(self) -> None:
        if self.store is not None:
            self.store.commit()
