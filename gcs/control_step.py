"""One control step of the ground station: members, beliefs, pipeline, setpoints, lifecycle.

:meth:`ControlStep.run` at mission time ``t_k`` (a clock policy, :mod:`gcs.clocks`, decides
when):

1. formation members = the vehicles the fusion hears within its silence timeout, minus
   those the operator released; a silent one leaves (``vehicle_left_formation``), a new or
   returning one joins and is asked to slow the streams the fusion does not read;
2. the fusion instants up to the fusion horizon (:meth:`gcs.fusion.Fusion.instants`: every
   report and radar return at its own time, gated) go to the target filter
   (:meth:`gcs.pipeline.TrackingPipeline.fuse`), and each member's belief at ``t_k`` (its
   latest report moved to ``t_k``) to :meth:`gcs.pipeline.TrackingPipeline.command`, which
   predicts the estimate to ``t_k``;
3. each command ``[V, φ̇, β̇]`` becomes a velocity + yaw-rate setpoint
   (:func:`gcs.links.boundary.uav_input_to_ned`) at the belief with its pitch led by
   ``pitch_lead_s · φ̇`` (a velocity setpoint carries no pitch rate);
4. the lifecycle (:mod:`gcs.lifecycle`) arms / enters OFFBOARD as needed — awaited in
   lockstep (reproducible runs), in the background in real time;
5. it returns the step's recording, which the clock runs next (store rows, the track, the
   published view): it touches nothing the vehicles see.

The step owns its figures: the per-step wall timings (:class:`StepTiming`, for benches,
never for decisions) and the radar-to-setpoint latencies.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable, Coroutine
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from gcs.lifecycle import Action, perform, request_streams
from gcs.links import uav_input_to_ned
from gcs.pipeline import StepOutput
from gcs.view import view_of
from planner.angles import FloatArray

if TYPE_CHECKING:
    from gcs.station import GroundStation

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class StepTiming:
    """Wall-clock figures of one step (for benches; never used for decisions)."""

    t_s: float
    decode_s: float
    ukf_s: float
    formation_s: float
    cilqg_s: float
    encode_s: float
    wall_s: float = 0.0  # perf_counter when the step's last setpoint left


class ControlStep:
    """The station's control step and what it keeps between steps (module docstring)."""

    def __init__(self, station: GroundStation) -> None:
        self.st = station
        self.last_t: float | None = None  # mission time of the last step
        self.timings: list[StepTiming] = []
        self.latencies_s: list[float] = []  # radar arrival → the step's last setpoint, wall
        self.durations_s: list[float] = []  # the step's start → its last setpoint, wall
        self.radar_wall: list[tuple[float, float]] = []  # (mission t, wall) awaiting a step
        self.decode_s = 0.0  # wall seconds spent decoding since the last step
        self.streams_due: set[int] = set()
        self.actions: set[asyncio.Task[None]] = set()
        self._formation_feasible = True

    def note_radar(self, t_s: float, wall_s: float) -> None:
        self.radar_wall.append((t_s, wall_s))

    async def run(self, t_k: float, wait_commands: bool) -> Callable[[], None]:
        """Decide and send the step's setpoints and commands; returns the step's recording
        (run it next: it touches nothing the vehicles see)."""
        st = self.st
        t_start = time.perf_counter()
        dt = st.dt_s if self.last_t is None else max(t_k - self.last_t, 1e-6)
        st.report_rebinds()
        members = self._update_members(t_k)
        beliefs: dict[int, tuple[FloatArray, FloatArray]] = {}
        for i in members:
            pose = st.fusion.latest_pose(i, t_k)
            if pose is not None:
                beliefs[i] = (pose.at(t_k), pose.cov)
        visible: set[int] = set()
        for inst in st.fusion.instants(t_k, members, st.pipeline.target_at):
            # the speeds flown, not the commanded ones: a vehicle not in OFFBOARD (loitering
            # before the mission starts, or in its failsafe) flies its own
            st.pipeline.fuse(inst.t_s, inst.observations, inst.means, inst.speeds_mps,
                             inst.ages_s)
            visible.update(o.sensor_id for o in inst.observations)
        if st.recorder is not None:  # each return with what became of it (issue 18)
            for i, fix, verdict in st.fusion.take_verdicts():
                st.recorder.radar(fix.t_s, i + 1, fix.z, np.array(fix.variances), verdict)
        out = st.pipeline.command(t_k, beliefs, dt)
        self.last_t = t_k
        t_enc = time.perf_counter()
        sent: dict[int, FloatArray] = {}
        lim = st.scenario.airframe.pitch_limit_rad
        for i, u in sorted(out.commands.items()):
            uav = st.uav(i)
            if uav is None or st.paused:
                continue
            state = beliefs[i][0].copy()
            state[3] = float(np.clip(state[3] + u[1] * st.config.pitch_lead_s, -lim, lim))
            sp = uav_input_to_ned(state, u)
            await uav.send_velocity_ned(sp.vn_mps, sp.ve_mps, sp.vd_mps, sp.yaw_rate_rad_s)
            st.lifecycles[i].note_setpoint()
            sent[i] = np.asarray(u, dtype=float)
        t_sent = time.perf_counter()
        self._note_latency(t_k, t_sent)
        self.durations_s.append(t_sent - t_start)
        self.timings.append(StepTiming(t_k, self.decode_s, out.ukf_time_s,
                                       out.formation_time_s, sum(out.solve_time_s.values()),
                                       t_sent - t_enc, t_sent))
        self.decode_s = 0.0
        self._note_target(t_k, out)
        self._note_formation(t_k, out)
        if out.phase is not st.phase:
            st.event(t_k, "phase_changed", {"from": st.phase.value, "to": out.phase.value})
            st.phase = out.phase
        await self._service_lifecycles(t_k, members, wait_commands)
        await self._request_streams(wait_commands)
        st.steps += 1

        def record() -> None:
            assert st.recorder is not None
            st.recorder.step(t_k, out, beliefs, visible, sent)
            est = st.pipeline.estimate
            if st.pipeline.ukf is not None and est is not None and np.all(np.isfinite(est[0])):
                st.track.append(t_k, est[0], est[1][:2, :2])
            st.view = view_of(st)
            if st.recorder.link_figures_due(t_k):
                for i in members:
                    uav = st.uav(i)
                    if uav is not None:
                        st.recorder.link_health(t_k, i + 1, uav.health())
        return record

    # -- the step's parts -------------------------------------------------------------------
    def _update_members(self, t_s: float) -> list[int]:
        st = self.st
        members = [i for i in st.fusion.members(t_s) if i in st.links and i not in st.released]
        left = sorted(set(st.members) - set(members))
        st.members = [i for i in st.members if i in members]
        for i in left:
            v = st.fusion.vehicles[i]
            st.leave(i, t_s, {"silent_s": None if v.last_t_s is None
                              else round(t_s - v.last_t_s, 3)})
        for i in sorted(set(members) - set(st.members)):
            st.event(t_s, "vehicle_joined_formation",
                     {"system_id": i + 1, "members": [m + 1 for m in members]})
            self.streams_due.add(i)  # a restarted vehicle streams its defaults
        st.members = members
        return members

    def _note_latency(self, t_k: float, wall_s: float) -> None:
        keep = []
        for t_msg, wall in self.radar_wall:
            if t_msg <= t_k + 1e-6:
                self.latencies_s.append(wall_s - wall)
            else:
                keep.append((t_msg, wall))
        self.radar_wall = keep

    def _note_formation(self, t_k: float, out: StepOutput) -> None:
        """An event when the optimiser stops finding a feasible formation, and when it finds
        one again (the station flies the last feasible one in between)."""
        solved = out.formation_solved
        if solved is None:
            return
        if not solved.feasible and self._formation_feasible:
            self.st.event(t_k, "formation_infeasible", {"violations": list(solved.violations)})
        elif solved.feasible and not self._formation_feasible:
            self.st.event(t_k, "formation_feasible", {})
        self._formation_feasible = solved.feasible

    def _note_target(self, t_k: float, out: StepOutput) -> None:
        st = self.st
        if out.target_mean is None:
            return
        if out.target_lost and not st.target_lost:
            st.event(t_k, "target_lost", {"last_seen_s": st.pipeline.last_seen_s,
                                          "predicted_xy_m": out.target_mean[:2].tolist()})
        elif not out.target_lost and st.target_lost:
            st.event(t_k, "target_reacquired", {})
        st.target_lost = out.target_lost

    # -- commands ---------------------------------------------------------------------------
    async def _service_lifecycles(self, t_k: float, members: list[int],
                                  wait_commands: bool) -> None:
        st = self.st
        jobs = []
        for i in [*members, *sorted(set(st.released) - set(members))]:
            lc = st.lifecycles[i]
            action = lc.next_action(st.status.get(i), t_k)
            if action is None:
                continue
            lc.started(action)
            jobs.append(self.do_action(i, action))
        if not jobs:
            return
        if wait_commands:
            await asyncio.gather(*jobs)
        else:
            for job in jobs:
                self._background(job)

    def _background(self, job: Coroutine[Any, Any, None]) -> None:
        task = asyncio.create_task(job)
        self.actions.add(task)
        task.add_done_callback(self._finished_action)

    def _finished_action(self, task: asyncio.Task[None]) -> None:
        self.actions.discard(task)
        if not task.cancelled() and task.exception() is not None:
            log.error("station task failed", exc_info=task.exception())
            self.st.event(None, "station_task_failed", {"error": repr(task.exception())})

    async def _request_streams(self, wait_commands: bool) -> None:
        """Ask the vehicles that joined (or whose clock restarted) for ``stream_rates_hz``:
        awaited in lockstep, so a run's tlog and events do not depend on wall timing."""
        due, self.streams_due = sorted(self.streams_due), set()
        if not self.st.config.stream_rates_hz:
            return
        jobs = [self._set_streams(i) for i in due]
        if wait_commands:
            await asyncio.gather(*jobs)
        else:
            for job in jobs:
                self._background(job)

    async def _set_streams(self, index: int) -> None:
        uav = self.st.uav(index)
        if uav is not None:
            for kind, detail in await request_streams(uav, self.st.config.stream_rates_hz):
                self.st.event(None, kind, detail)

    async def do_action(self, index: int, action: Action) -> None:
        """One lifecycle command to vehicle ``index`` and its outcome as an event."""
        st = self.st
        uav = st.uav(index)
        lc = st.lifecycles[index]
        if uav is None:
            lc.finished(action, False, st.clock_s())
            return
        accepted, kind, detail = await perform(uav, action)
        lc.finished(action, accepted, st.clock_s())
        st.event(None, kind, detail)
