"""The ground-control process: MAVLink links to every vehicle around the tracking pipeline.

:class:`GroundStation` opens one link per UAV (vehicle ``k`` streams to ``127.0.0.1:B + k``,
PX4 SITL's convention, ``B = 14540``) and, if given, the simulator channel (``B − 20``, truth
for evaluation only). One task per link consumes its messages in order into the
:class:`~gcs.fusion.Fusion` (beliefs from ODOMETRY, radar, SWARMTRACK_SIM_STEP) — no decision
reads the wall clock: control steps run on the mission clock taken from the messages.

Clock modes (chosen from the vehicles' SWARMTRACK_SIM_STEP ``lockstep`` flag):

- **lockstep**: step ``k`` runs once every vehicle still streaming delivered its
  SIM_STEP{k} (all its data up to ``t_k`` precede it on its link); then the pipeline runs,
  setpoints and lifecycle commands go out (commands are awaited, so runs are reproducible),
  and only then each vehicle gets SWARMTRACK_SIM_STEP_ACK{its step, its system id} on its own
  link (so one world process or one per vehicle both work, see :mod:`vehicle_sim.world`).
  A vehicle that does not deliver within ``lag_timeout_s`` of wall time is no longer waited
  for until it speaks again (a killed process must not stall the swarm).
- **realtime**: a step runs each time the mission clock passes the next ``dt`` tick, after a
  short wall-time grace (``realtime_grace_s``) for the other vehicles' data of that tick (up
  to their SWARMTRACK_SIM_STEP of the tick, which follows its radar, if they send one).

Per step: formation members = vehicles heard within the silence timeout (a silent one leaves,
a returning one rejoins, and each joining one is asked to slow the state streams the fusion
does not read, ``stream_rates_hz``); every report and radar return is fused at its own time on
the fusion horizon (the radar's latency behind the step, plus ``realtime_horizon_s`` in real
time; late ones within it fused in order, older ones dropped, outliers gated) and the
estimate predicted to the step (:mod:`gcs.control_step`); each command ``[V, φ̇, β̇]``
becomes a velocity + yaw-rate setpoint via :func:`gcs.links.boundary.uav_input_to_ned`, at
the belief with its pitch led by ``pitch_lead_s · φ̇`` (a velocity setpoint carries no pitch
rate; the vehicle's pitch loop follows the flight-path angle of the velocity). Then the lifecycle
(:mod:`gcs.lifecycle`) arms / enters OFFBOARD as needed, and the step is recorded
(:mod:`gcs.mission`). At the end (duration reached) or on :meth:`GroundStation.stop` every
vehicle is switched to hold (AUTO.LOITER) or RTL.

A restarted station finds the unfinished mission in its store and carries it on (same mission
id, the target track restored from the last estimate if it is recent enough).
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from gcs.clocks import LockstepClock, RealtimeClock
from gcs.control_step import ControlStep
from gcs.fusion import Fusion, FusionConfig
from gcs.lifecycle import (
    Goal,
    VehicleLifecycle,
    VehicleStatus,
)
from gcs.links import GcsLink, SigningConfig
from gcs.links.telemetry import Subscription
from gcs.links.vehicle import VehicleLink
from gcs.metrics import compute_metrics
from gcs.mission import (
    MissionRecorder,
    Resumable,
    find_resumable,
    truth_target_enu,
    truth_uav_enu,
)
from gcs.outcome import mission_outcome
from gcs.phases import Phase
from gcs.pipeline import TrackingPipeline
from gcs.records import MissionStore, TlogWriter
from gcs.view import StationView, TrackLog, view_of
from planner.angles import FloatArray
from planner.config import Scenario
from swarmlink import SIM_SYSTEM_ID
from swarmlink.signing import secret

log = logging.getLogger(__name__)

DEFAULT_BASE_PORT = 14540
SIM_CHANNEL_OFFSET = -20
VEHICLE_MESSAGES = ("ODOMETRY", "SWARMTRACK_RADAR", "SWARMTRACK_SIM_STEP", "HEARTBEAT",
                    "STATUSTEXT")
TRUTH_MESSAGES = ("SWARMTRACK_TARGET_TRUTH", "SWARMTRACK_UAV_TRUTH")
#: State streams the fusion never reads (ODOMETRY carries all it takes), asked down to 1 Hz on
#: each vehicle's link when it joins: at the emulators' 10 Hz they were 3 of the 8 datagrams a
#: vehicle sends per step, each one decoded and written to the tlog
QUIET_STREAMS_HZ = {"ATTITUDE": 1.0, "LOCAL_POSITION_NED": 1.0, "GLOBAL_POSITION_INT": 1.0}


@dataclass
class StationConfig:
    """Where the vehicles are and how the station runs (times: sim seconds unless *wall*)."""

    urls: list[str]
    sim_url: str | None = None
    duration_s: float | None = None
    mission_dir: Path | None = None
    signing_key: bytes | None = None  # SecretBytes once made: repr never shows it
    controller: str | None = None
    resume: bool = True
    end_goal: Goal = Goal.HOLD
    discover_timeout_s: float = 10.0  # wall
    lag_timeout_s: float = 0.5  # wall
    realtime_grace_s: float = 0.03  # wall
    # the fusion horizon behind the step in real time: radar latency (to 40 ms), link jitter
    # (the fault tests' 50 ms) and one report interval of a 10 Hz stream
    realtime_horizon_s: float = 0.2
    pitch_lead_s: float = 0.5
    stream_rates_hz: dict[str, float] = field(default_factory=lambda: dict(QUIET_STREAMS_HZ))
    fusion: FusionConfig = field(default_factory=FusionConfig)

    def __post_init__(self) -> None:
        self.signing_key = secret(self.signing_key)

    @classmethod
    def local(cls, n_vehicles: int, base_port: int = DEFAULT_BASE_PORT,
              host: str = "127.0.0.1", sim_channel: bool = True, **kw: Any) -> StationConfig:
        """PX4 SITL layout: vehicle ``k`` on ``udpin://host:base+k``, simulator on base−20."""
        urls = [f"udpin://{host}:{base_port + k}" for k in range(n_vehicles)]
        sim = f"udpin://{host}:{base_port + SIM_CHANNEL_OFFSET}" if sim_channel else None
        return cls(urls=urls, sim_url=sim, **kw)


class GroundStation:
    """The station for one scenario; ``await station.run()`` returns the run's summary."""

    def __init__(self, scenario: Scenario, config: StationConfig) -> None:
        self.scenario = scenario
        self.config = config
        self.dt_s = scenario.control.dt_s
        self.pipeline = TrackingPipeline(scenario, config.controller)
        self.fusion = Fusion(replace(config.fusion, dt_s=self.dt_s), self.pipeline.nav_cov)
        self.links: dict[int, GcsLink] = {}
        self.sim_link: GcsLink | None = None
        self.status: dict[int, VehicleStatus] = {}
        self.lifecycles = {i: VehicleLifecycle(i + 1) for i in range(len(config.urls))}
        self.recorder: MissionRecorder | None = None
        self.store: MissionStore | None = None
        self.tlog: TlogWriter | None = None
        self.mode: str | None = None
        self.members: list[int] = []
        self.target_lost = False
        self.phase = Phase.ACQUIRE  # the last step's (gcs.phases), events on each change
        self.steps = 0
        self.skipped_ticks = 0
        self.start_t_s: float | None = None
        self.end_reason: str | None = None
        self.resumed: Resumable | None = None
        self._pending_events: list[tuple[float | None, str, dict[str, Any]]] = []
        self._pending_truth: list[Any] = []
        self._tick = asyncio.Event()
        self._stop = asyncio.Event()
        self._tasks: list[asyncio.Task[None]] = []
        self.control = ControlStep(self)
        self.clock: LockstepClock | RealtimeClock | None = None  # chosen at discovery
        self._wall0 = time.perf_counter()
        self.run_wall_s = self._wall0
        self.paused = False
        self.truth_target_latest: tuple[float, FloatArray] | None = None
        # what an observer on another thread may read (gcs.view), and its way in (post)
        self.track = TrackLog()
        self.ended = False
        self._rebinds_seen: dict[int, int] = {}
        # vehicles the operator took out of the formation, with the goal they fly instead
        self.released: dict[int, Goal] = {}
        self._last_watch_s = -math.inf
        self._loop: asyncio.AbstractEventLoop | None = None
        self._posted: list[Callable[[], None]] = []
        self._posted_lock = threading.Lock()
        # called (on the station's thread) each time a new view is published: an observer's
        # wake-up, which must return at once (gcs.view_feed sends from a thread of its own)
        self.on_publish: Callable[[], None] | None = None
        self._view: StationView = view_of(self)

    @property
    def view(self) -> StationView:
        """The last published :class:`~gcs.view.StationView` (any thread may read it)."""
        return self._view

    @view.setter
    def view(self, view: StationView) -> None:
        self._view = view
        if self.on_publish is not None:
            self.on_publish()

    # -- lifecycle of the process -----------------------------------------------------------
    def clock_s(self) -> float:
        return self.fusion.now_s or 0.0

    async def open(self) -> None:
        """Open the records and every link (tlog as packet sink on each)."""
        c = self.config
        if c.mission_dir is not None:
            c.mission_dir.mkdir(parents=True, exist_ok=True)
            db = c.mission_dir / "mission.sqlite"
            if c.resume:
                self.resumed = find_resumable(db, self.scenario.scenario.name)
            self.store = MissionStore(db)
            self.tlog = TlogWriter(c.mission_dir / "mission.tlog")
        for k, url in enumerate(c.urls):
            if k in self.links:  # given in advance (an in-memory link in tests)
                self._attach(self.links[k])
                sub = self.links[k].subscribe(*VEHICLE_MESSAGES, maxsize=8192)
                self._tasks.append(asyncio.create_task(self._consume(k, sub)))
                continue
            signing = None if c.signing_key is None else SigningConfig(c.signing_key, link_id=k)
            link = await GcsLink.open(url, clock=self.clock_s, expected_systems=[k + 1],
                                      signing=signing)
            self._attach(link)
            self.links[k] = link
            sub = link.subscribe(*VEHICLE_MESSAGES, maxsize=8192)
            self._tasks.append(asyncio.create_task(self._consume(k, sub), name=f"gcs-rx{k}"))
        if c.sim_url is not None:
            signing = None if c.signing_key is None else SigningConfig(c.signing_key,
                                                                       link_id=200)
            self.sim_link = await GcsLink.open(c.sim_url, clock=self.clock_s,
                                               expected_systems=(), signing=signing,
                                               heartbeat_period_s=None,
                                               unrouted_systems=(SIM_SYSTEM_ID,))
            self._attach(self.sim_link)
            sub = self.sim_link.subscribe_unrouted(*TRUTH_MESSAGES, maxsize=8192)
            self._tasks.append(asyncio.create_task(self._consume_truth(sub), name="gcs-truth"))

    def _attach(self, link: GcsLink) -> None:
        if self.tlog is not None:
            link.add_packet_sink(self.tlog)

    async def close(self) -> None:
        for task in [*self._tasks, *self.control.actions]:
            task.cancel()
        for task in [*self._tasks, *self.control.actions]:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        for link in [*self.links.values(), *([self.sim_link] if self.sim_link else [])]:
            await link.close()
        if self.recorder is not None:
            self.recorder.close()
        if self.store is not None:
            self.store.close()
        if self.tlog is not None:
            self.tlog.close()

    @property
    def last_step_t_s(self) -> float | None:
        """Mission clock of the last control step."""
        return self.control.last_t

    def post(self, action: Callable[[], None], refresh_view: bool = True) -> None:
        """Run ``action`` on the station's loop between two steps (or while it awaits data),
        then, with ``refresh_view``, publish a fresh view; callable from any thread (the API's
        way to pause, resume, stop, change the formation or the obstacles; the view sender's
        to build its next packet, without a refresh: it is the view's reader). Posted before
        the station starts, it runs when it starts; after the station has ended, never."""
        with self._posted_lock:
            loop = self._loop
            if loop is None:
                self._posted.append(action)  # run when the station starts
                return
        with contextlib.suppress(RuntimeError):  # the loop has closed
            if refresh_view:
                loop.call_soon_threadsafe(self._run_posted, action)
            else:
                loop.call_soon_threadsafe(action)

    def note(self, kind: str, detail: dict[str, Any]) -> None:
        """An event of this mission (the store's events table, the summary's count) raised
        from outside the control step: an operator's change through the API."""
        self.event(self.fusion.now_s, kind, detail)

    def _run_posted(self, action: Callable[[], None]) -> None:
        action()
        self.view = view_of(self)
        self._tick.set()

    def stop(self) -> None:
        """Abort the mission: the run loop switches every vehicle to the end goal and returns."""
        self._stop.set()
        self._tick.set()

    async def run(self) -> dict[str, Any]:
        """Open, discover, track until the duration or :meth:`stop`, hold; returns a summary."""
        self.run_wall_s = time.perf_counter()  # a figure for benches, like the timings
        with self._posted_lock:
            self._loop = asyncio.get_running_loop()
            early, self._posted = self._posted, []
        for action in early:
            action()
        try:
            # the CasADi functions and the swarm's maps are built before any link opens: on
            # the loop they block it for 0.6 s or more, and a frame that waits for the loop
            # that long is overtaken past the replay window by the ones sent after it
            # (tests/test_faults_loss.py refused up to 49 frames at the start in five runs when it
            # was built after the discovery)
            self.pipeline.prepare(len(self.config.urls))
            await self.open()
            await self._discover()
            # samples are fused on a horizon behind the step (gcs.fusion), the estimate
            # predicted to it: the radar's latency in lockstep, where nothing else is late;
            # in real time also the links' delays and jitter
            horizon = self.scenario.radar.latency_s[1]
            if self.mode != "lockstep":
                horizon += self.config.realtime_horizon_s
            self.fusion.config = replace(self.fusion.config, horizon_s=horizon)
            # in real time a setpoint takes effect inside a report interval, not at its start
            self.pipeline.speeds_at_ends = self.mode != "lockstep"
            # what is built so far (modules, CasADi functions, the swarm's) lives as long as
            # the process: a full collection over it took 34–72 ms, most of a control tick
            gc.freeze()
            self._start_mission()
            self.clock = LockstepClock(self) if self.mode == "lockstep" else RealtimeClock(self)
            await self.clock.run()
            await self._finish()
        finally:
            await self.close()
            self.ended = True
            self.view = view_of(self)
        return self.summary()

    # -- incoming ---------------------------------------------------------------------------
    async def _consume(self, index: int, sub: Subscription) -> None:
        async for msg in sub:
            t0 = time.perf_counter()
            kind = msg.get_type()
            if kind == "HEARTBEAT":
                if msg.get_srcComponent() == 1:
                    self.status[index] = VehicleStatus.from_heartbeat(msg)
            elif kind == "STATUSTEXT":
                text = msg.text
                if isinstance(text, bytes | bytearray):
                    text = bytes(text).decode(errors="replace")
                text = str(text).split("\x00", 1)[0]
                self.event(None, "vehicle_statustext", {
                    "system_id": index + 1, "severity": int(msg.severity), "text": text})
            else:
                # arrival times map clocks only in real time (lockstep's sim time is not wall)
                self.fusion.on_message(index, msg, t0 if self.mode == "realtime" else None)
                if kind == "SWARMTRACK_RADAR":
                    self.control.note_radar(self.clock_s(), t0)
                elif kind == "SWARMTRACK_SIM_STEP" and self.mode is None and msg.lockstep:
                    self.mode = "lockstep"
            for t, ev, detail in self.fusion.take_events():
                self.event(t, ev, detail)
                if ev == "vehicle_clock_reset":  # rebooted: back to its default streams
                    self.control.streams_due.add(index)
            self.control.decode_s += time.perf_counter() - t0
            self._tick.set()

    async def _consume_truth(self, sub: Subscription) -> None:
        """Simulator truth into the truth tables only (never into the fusion)."""
        jump = self.config.fusion.clock_jump_s
        async for msg in sub:
            now = self.fusion.now_s
            if self.recorder is None or now is None:
                self._pending_truth = [*self._pending_truth[-999:], msg]
                continue
            for early in self._pending_truth:
                self._truth(early, now, jump)
            self._pending_truth = []
            self._truth(msg, now, jump)

    def _truth(self, msg: Any, now: float, jump: float) -> None:
        """One truth message, on the mission clock (a world whose clock restarted: ignored)."""
        assert self.recorder is not None
        raw = float(msg.time_usec) * 1e-6
        if msg.get_type() == "SWARMTRACK_TARGET_TRUTH":
            if abs(raw - now) <= jump and not self._after_end(raw):
                state = truth_target_enu(msg)
                self.recorder.truth_target(round(raw, 6), state)
                self.truth_target_latest = (raw, state)
            return
        index = int(msg.vehicle_system_id) - 1
        stream = self.fusion.vehicles.get(index)
        t = raw + (stream.offset_s if stream is not None else 0.0)
        if 0 <= index < self.recorder.count and abs(t - now) <= jump and not self._after_end(t):
            self.recorder.truth_uav(round(t, 6), index, truth_uav_enu(msg))

    def event(self, t_s: float | None, kind: str, detail: dict[str, Any]) -> None:
        if self.recorder is None:
            self._pending_events.append((t_s, kind, detail))
            return
        self.recorder.event(self.clock_s() if t_s is None else t_s, kind, detail)
        if kind in ("command_refused", "command_timeout"):
            log.warning("%s: %s", kind, detail)

    # -- start ------------------------------------------------------------------------------
    async def _discover(self) -> None:
        """Wait (bounded, wall) until every link's vehicle answered with a pose, or timeout.

        A lockstep world repeats the telemetry of the step it waits on (HEARTBEAT, ODOMETRY,
        SIM_STEP; see :mod:`vehicle_sim.world`), so a station that opened its sockets after
        the world sent step 0 still gets all of it: nothing is acknowledged here, and the
        first control step is always the world's current step (step 0 for a fresh world)."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.config.discover_timeout_s
        while loop.time() < deadline and not self._stop.is_set():
            posed = [i for i in self.links if self.fusion.belief(i, self.clock_s()) is not None]
            if len(posed) == len(self.links):
                break
            self._tick.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._tick.wait(), max(0.0, deadline - loop.time()))
        # one more wall grace so that a lockstep flag (SIM_STEP after the telemetry) is seen
        grace = loop.time() + 0.5

        def unsettled() -> bool:
            # mode None once every posed vehicle sent SIM_STEP: all said lockstep = 0
            return any(v.step_t_s is None or (v.lockstep and i not in self.status)
                       for i, v in self.fusion.vehicles.items() if v.poses)

        while unsettled() and self.fusion.now_s is not None and loop.time() < grace:
            self._tick.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._tick.wait(), grace - loop.time())
        if self.mode is None:
            self.mode = "realtime"

    def _start_mission(self) -> None:
        # radar heard while discovering waited for the mission, not for a control step: the
        # latency figures are those of the running loop
        self.control.radar_wall = []
        t0 = self.clock_s()
        resume = self.resumed
        self.recorder = MissionRecorder.create(self.scenario, self.store, t0, resume)
        self.start_t_s = resume.start_t_s if resume is not None else t0
        found = sorted(i + 1 for i in self.fusion.vehicles)
        self.recorder.event(t0, "vehicles_discovered", {"system_ids": found, "mode": self.mode})
        for t, kind, detail in self._pending_events:
            self.recorder.event(t0 if t is None else t, kind, detail)
        self._pending_events = []
        if resume is not None:
            self._restore(resume, t0)

    def _restore(self, resume: Resumable, t_s: float) -> None:
        """The stored track, if at most ``tracker.restore_max_age_s`` old: the first step
        predicts it across the gap (``last_t`` = its time), and a gap longer than
        ``lost_after_s`` makes it a lost track, which the swarm flies to and reacquires."""
        est = resume.snapshot.estimates.get("target")
        if est is None:
            return
        age = t_s - est.t_s
        assert self.recorder is not None
        if age > self.scenario.tracker.restore_max_age_s or age < 0:
            self.recorder.event(t_s, "track_not_restored", {"estimate_t_s": est.t_s,
                                                             "age_s": round(age, 3)})
            return
        # the abeam formation flown last (an orbit's row holds its spacing and radius)
        stored = resume.snapshot.formation
        flown = (np.array([stored["alpha_rad"], stored["range_m"], stored["rotation_rad"]])
                 if stored is not None and stored.get("mode") == "optimise" else None)
        self.pipeline.restore_track(est.mean, est.covariance, est.t_s, flown)
        self.control.last_t = est.t_s
        self.recorder.event(t_s, "track_restored", {
            "estimate_t_s": est.t_s, "age_s": round(age, 3),
            "formation": None if flown is None else [round(float(x), 4) for x in flown]})

    # -- loops ------------------------------------------------------------------------------
    def _end_t_s(self) -> float:
        duration = self.config.duration_s
        if duration is None:
            duration = self.scenario.scenario.duration_s
        assert self.start_t_s is not None
        return self.start_t_s + duration

    def _ended(self, t_s: float) -> bool:
        return t_s >= self._end_t_s() - 1e-6

    def _after_end(self, t_s: float) -> bool:
        """Past the mission's last step: the world runs on while the end goal is commanded,
        and how much of that reaches the truth tables is a race, so none of it does."""
        return self.start_t_s is not None and t_s > self._end_t_s() + 1e-6

    async def _wait_tick(self, timeout_s: float | None) -> None:
        self._tick.clear()
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._tick.wait(), timeout_s)
        self._watch_silence()

    def _watch_silence(self) -> None:
        """Between steps (no data drives the mission clock): members silent for longer than
        ``STALE_AFTER_S`` wall seconds leave the formation, and the view says so."""
        loop_now = time.monotonic()
        since = loop_now - self._last_watch_s
        if since < 0.5:
            return
        self._last_watch_s = loop_now
        view = view_of(self)
        # only in real time (in lockstep the vehicles wait for us), and not right after this
        # loop itself stalled: their datagrams may still be queued, unread
        if self.mode != "lockstep" and since < 1.5:
            stale = [v.system_id - 1 for v in view.vehicles
                     if v.stale and v.system_id - 1 in self.members]
            if stale:
                self.members = [i for i in self.members if i not in stale]
                for i in stale:
                    self.leave(i, self.fusion.now_s, {"silent_wall_s": view.vehicles[i].silent_s})
                view = view_of(self)
        self.view = view

    def leave(self, i: int, t_s: float | None, detail: dict[str, Any]) -> None:
        """Vehicle ``i`` is out of the formation (already removed from :attr:`members`)."""
        self.pipeline.forget_uav(i)
        self.lifecycles[i].reset_stream()
        self.event(t_s, "vehicle_left_formation", {
            "system_id": i + 1, **detail, "members": [m + 1 for m in self.members]})

    # -- for the control step ------------------------------------------------------------
    def uav(self, index: int) -> VehicleLink | None:
        link = self.links.get(index)
        return None if link is None else link.vehicles.get(index + 1)

    def report_rebinds(self) -> None:
        """A ``vehicle_rebound`` event per link re-binding (gcs.links.link.Rebind)."""
        for k, link in self.links.items():
            seen = self._rebinds_seen.get(k, 0)
            for r in link.rebinds[seen:]:
                self.event(self.fusion.now_s, "vehicle_rebound", {
                    "system_id": r.system_id, "reason": r.reason,
                    "old_address": list(r.old_address), "new_address": list(r.new_address)})
            self._rebinds_seen[k] = len(link.rebinds)

    # -- end --------------------------------------------------------------------------------
    async def _finish(self) -> None:
        """Switch every vehicle to the end goal (commands awaited, bounded) and close."""
        reason = self.end_reason or "aborted"
        t = self.clock_s()
        self.event(t, "phase_changed", {"from": self.phase.value, "to": Phase.HOLD.value})
        self.phase = self.pipeline.phase = Phase.HOLD
        jobs = []
        for i, lc in self.lifecycles.items():
            lc.set_goal(self.config.end_goal)
            lc.in_flight = None
            action = lc.next_action(self.status.get(i), t)
            if action is not None and self.uav(i) is not None and i in self.members:
                lc.started(action)
                jobs.append(self.control.do_action(i, action))
        await asyncio.gather(*jobs)
        if isinstance(self.clock, LockstepClock):
            await self.clock.ack_steps()
        assert self.recorder is not None
        metrics = compute_metrics(self.recorder.arrays(), self.scenario) \
            if self.recorder.steps["t_s"] else {}
        outcome = mission_outcome(metrics, self.end_reason, self.scenario)
        self.recorder.event(t, "mission_end", {"reason": reason, "outcome": outcome,
                                               "goal": self.config.end_goal.value})
        self.recorder.set_state(t, "done" if reason == "duration" else "aborted",
                                {"outcome": outcome})

    # -- results ----------------------------------------------------------------------------
    def arrays(self) -> dict[str, np.ndarray]:
        assert self.recorder is not None
        return self.recorder.arrays()

    def summary(self) -> dict[str, Any]:
        """Metrics as ``swarmtrack simulate`` prints them, plus the station's own counters."""
        out: dict[str, Any] = {}
        if self.recorder is not None and self.recorder.steps["t_s"]:
            out.update(compute_metrics(self.recorder.arrays(), self.scenario))
        c = self.fusion.counters
        out.update({
            "wall_time_s": round(time.perf_counter() - self._wall0, 3),
            "controller": self.pipeline.controller_name,
            "mode": self.mode,
            "mission_id": None if self.recorder is None else self.recorder.mission_id,
            "control_steps": self.steps,
            "skipped_ticks": self.skipped_ticks,
            "end_reason": self.end_reason or "aborted",
            "outcome": mission_outcome(out, self.end_reason, self.scenario),
            "radar_used": c.radar_used, "radar_late_used": c.radar_late_used,
            "radar_stale_dropped": c.radar_stale_dropped, "radar_gated": c.radar_gated,
            "radar_no_pose": c.radar_no_pose, "clock_resets": c.clock_resets,
            "odometry_rejected": c.odometry_rejected, "odometry_late": c.odometry_late,
            "radar_received": c.radar_received,
            "envelope_interventions": self.pipeline.envelope_interventions,
            "geofence_clamps": self.pipeline.geofence_clamps,
            "geofence_hold_s": round(self.pipeline.fence_hold_s, 3),
            "separation_interventions": self.pipeline.separation_interventions,
            "obstacle_interventions": self.pipeline.obstacle_interventions,
            "slot_reassignments": self.pipeline.slot_reassignments,
            "stacked_swarms": self.pipeline.stacked_swarms,
            "command_refusals": sum(lc.refusals for lc in self.lifecycles.values()),
            "events": 0 if self.recorder is None else len(self.recorder.events),
            # wall seconds from a radar message's arrival to the step's last setpoint leaving
            "latency_p50_s": _percentile(self.control.latencies_s, 50),
            "latency_p99_s": _percentile(self.control.latencies_s, 99),
            # wall seconds from the step's start (its tick's data in) to its last setpoint
            "step_p50_s": _percentile(self.control.durations_s, 50),
            "step_p99_s": _percentile(self.control.durations_s, 99),
        })
        return out


def _percentile(values: list[float], q: float) -> float | None:
    return round(float(np.percentile(values, q)), 6) if values else None
