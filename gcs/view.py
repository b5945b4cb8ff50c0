"""What the ground station shows of itself: one immutable view per control step.

The station (:class:`gcs.station.GroundStation`) replaces :attr:`GroundStation.view` with a
new :class:`StationView` at the end of each step and when its state changes (started,
paused, ended), and calls its ``on_publish`` hook. Reading the attribute is atomic and nothing
in a view is mutated after it is published, so an observer on another thread never sees half
a step and never makes the control loop wait; one in another process gets the views as
:mod:`gcs.view_feed` packets. Two parts grow with the mission and are shared, append-only,
instead of copied: the track (:class:`TrackLog`, read by page) and the recording (read
through :meth:`StationView.arrays`, cut at the view's step count; not in a packet).

Shapes: beliefs ``mean [5]`` (x, y, z, φ, β), ``cov [5, 5]``; target ``mean [5]`` (x, y, θ, V,
ω), ``cov [5, 5]``; positions ENU metres about the scenario's origin.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from gcs.links.health import LinkHealth
from planner.config import FormationConfig, Scenario
from planner.formation import FormationResult

if TYPE_CHECKING:
    from gcs.station import GroundStation

FloatArray = np.ndarray
# wall seconds of silence after which a vehicle reads as stale and leaves the formation, even
# when the mission clock (which its data drive) has stopped
STALE_AFTER_S = 3.0


@dataclass(frozen=True)
class VehicleView:
    system_id: int
    mode: tuple[int, int] | None  # PX4 (main, sub) from the last HEARTBEAT
    armed: bool | None
    in_formation: bool
    belief_t_s: float | None
    mean: FloatArray | None
    cov: FloatArray | None
    reference_enu_m: tuple[float, float, float] | None
    health: LinkHealth | None
    silent_s: float | None = None  # wall seconds since anything was heard from it
    stale: bool = False  # silent for more than STALE_AFTER_S: not a member, whatever it said
    operator_goal: str | None = None  # "hold" | "rtl" while the operator keeps it out


@dataclass(frozen=True)
class TargetView:
    tracking: bool
    lost: bool
    t_s: float | None
    mean: FloatArray | None
    cov: FloatArray | None
    truth: tuple[float, FloatArray] | None  # simulator truth (t_s, [x, y, θ, …]), evaluation
    phase: str = "acquire"  # gcs.phases.Phase


@dataclass(frozen=True)
class FormationView:
    """The applied configuration and what its Fisher information needs (computed by the
    reader, off the control loop: :func:`planner.formation.fim_logdet` of ``frame``)."""

    cfg: FormationConfig
    members: tuple[int, ...]  # system ids
    result: FormationResult | None  # flown (the last feasible one when the solve is not)
    solved: FormationResult | None  # what the optimiser found at the last step
    frame: FloatArray | None  # the formation frame's target state [5]
    altitudes_m: FloatArray | None  # of the members, in order
    dt_s: float
    horizon: int


class TrackLog:
    """The target estimate's history, append-only; :meth:`page` costs the page, not the
    mission. Appended by the station's thread, read by any (a list's append and slice are
    atomic; the length is read first, so a page never includes a half-written point)."""

    def __init__(self) -> None:
        self._points: list[tuple[float, FloatArray, FloatArray]] = []
        self._lock = threading.Lock()  # writers only: readers never wait

    def append(self, t_s: float, mean: FloatArray, cov_xy: FloatArray) -> None:
        with self._lock:
            self._points.append((t_s, np.array(mean, float), np.array(cov_xy, float)))

    def __len__(self) -> int:
        return len(self._points)

    def page(self, offset: int, limit: int) -> list[tuple[float, FloatArray, FloatArray]]:
        n = len(self._points)
        return self._points[min(offset, n):min(offset + limit, n)]


@dataclass(frozen=True)
class StationView:
    """The station at the end of step ``steps`` (see the module docstring)."""

    steps: int
    t_s: float | None
    mission_time_s: float | None
    mode: str | None  # "lockstep" | "realtime" | None before discovery
    paused: bool
    ended: bool  # the run returned: this is the station's last view
    vehicles: tuple[VehicleView, ...]
    target: TargetView
    formation: FormationView
    obstacles: tuple[Any, ...]  # planner.config.ObstacleConfig, as the pipeline flies them
    counters: dict[str, float]
    track: TrackLog | None  # None in a gcs.view_feed packet (the observer keeps its own)
    steps_recorded: int = 0
    _arrays: Callable[[int], dict[str, np.ndarray]] | None = field(default=None, repr=False)

    def arrays(self) -> dict[str, np.ndarray] | None:
        """The recording up to this view's steps (None before the mission started)."""
        return None if self._arrays is None else self._arrays(self.steps_recorded)


def initial_view(scenario: Scenario, n_vehicles: int) -> StationView:
    """A station's view before it has heard anything (what ``view_of`` of a new station
    gives), built without a station: an observer's first view of one it has just launched."""
    vehicles = tuple(VehicleView(system_id=i + 1, mode=None, armed=None, in_formation=False,
                                 belief_t_s=None, mean=None, cov=None, reference_enu_m=None,
                                 health=None) for i in range(n_vehicles))
    counters = dict.fromkeys(COUNTER_NAMES, 0.0)
    counters["latency_median_s"] = math.nan
    return StationView(
        steps=0, t_s=None, mission_time_s=None, mode=None, paused=False, ended=False,
        vehicles=vehicles,
        target=TargetView(tracking=False, lost=True, t_s=None, mean=None, cov=None, truth=None),
        formation=FormationView(cfg=scenario.formation, members=(), result=None, solved=None,
                                frame=None, altitudes_m=None, dt_s=scenario.control.dt_s,
                                horizon=scenario.control.horizon),
        obstacles=tuple(scenario.obstacles), counters=counters, track=TrackLog())


def view_of(station: GroundStation) -> StationView:
    """The station's view now (call it on the station's thread)."""
    st = station
    now = st.fusion.now_s
    members = set(st.members)
    rec = st.recorder
    last_ref = rec.steps["reference"][-1] if rec is not None and rec.steps["reference"] else None
    vehicles = []
    for i in range(len(st.config.urls)):
        status = st.status.get(i)
        link = st.links.get(i)
        uav = None if link is None else link.vehicles.get(i + 1)
        belief = None if now is None else st.fusion.belief(i, now)
        silent = None if uav is None or link is None else link.wall_clock() - uav.last_heard_wall_s
        stale = silent is not None and silent > STALE_AFTER_S
        ref = None
        if last_ref is not None:
            r = np.asarray(last_ref[i], float)[:3]
            ref = (float(r[0]), float(r[1]), float(r[2])) if np.all(np.isfinite(r)) else None
        vehicles.append(VehicleView(
            system_id=i + 1, mode=None if status is None else status.mode,
            armed=None if status is None else status.armed,
            in_formation=i in members and not stale,
            belief_t_s=now if belief is not None else None,
            mean=None if belief is None else np.array(belief[0], float),
            cov=None if belief is None else np.array(belief[1], float),
            reference_enu_m=ref, health=None if uav is None else uav.health(),
            silent_s=None if silent is None else round(silent, 3), stale=stale,
            operator_goal=st.released[i].value if i in st.released else None))
    est = None if st.pipeline.ukf is None else st.pipeline.estimate
    target = TargetView(
        tracking=est is not None, lost=est is None or st.target_lost,
        t_s=None if est is None else st.last_step_t_s,
        mean=None if est is None else np.array(est[0], float),
        cov=None if est is None else np.array(est[1], float),
        truth=None if st.truth_target_latest is None else (
            st.truth_target_latest[0], np.array(st.truth_target_latest[1], float)),
        phase=st.pipeline.phase.value)
    p = st.pipeline
    # in slot order (planner.assignment): angles_rad and the FIM are the slots'
    member_list = (list(p.slot_ids) if sorted(p.slot_ids) == sorted(st.members)
                   else list(st.members))
    formation = FormationView(
        cfg=p.formation.cfg, members=tuple(i + 1 for i in member_list),
        result=p.last_formation, solved=p.last_solve,
        frame=None if p.frame is None else np.array(p.frame, float),
        altitudes_m=np.array([p.altitudes.get(i, 300.0 + i) for i in member_list], float)
        if member_list else None, dt_s=st.scenario.control.dt_s,
        horizon=st.scenario.control.horizon)
    mission_t = None if st.start_t_s is None or now is None else max(0.0, now - st.start_t_s)
    return StationView(
        steps=st.steps, t_s=now, mission_time_s=mission_t, mode=st.mode, paused=st.paused,
        ended=st.ended,
        vehicles=tuple(vehicles), target=target, formation=formation,
        obstacles=tuple(p.obstacles), counters=counters_of(st), track=st.track,
        steps_recorded=0 if rec is None else len(rec.steps["t_s"]),
        _arrays=None if rec is None else rec.arrays)


COUNTER_NAMES = ("control_steps", "skipped_ticks", "radar_received", "radar_used",
                 "radar_gated", "radar_stale_dropped", "clock_resets", "command_refusals",
                 "formation_members", "target_lost", "latency_median_s")


def counters_of(st: GroundStation) -> dict[str, float]:
    """The station's running figures (every one a count or a gauge: cheap to take)."""
    c = st.fusion.counters
    lat = st.control.latencies_s[-200:]
    return {
        "control_steps": float(st.steps), "skipped_ticks": float(st.skipped_ticks),
        "radar_received": float(c.radar_received), "radar_used": float(c.radar_used),
        "radar_gated": float(c.radar_gated), "radar_stale_dropped":
        float(c.radar_stale_dropped), "clock_resets": float(c.clock_resets),
        "command_refusals": float(sum(lc.refusals for lc in st.lifecycles.values())),
        "formation_members": float(len(st.members)),
        "target_lost": float(st.target_lost),
        "latency_median_s": float(np.median(lat)) if lat else math.nan,
    }
