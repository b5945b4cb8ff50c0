"""The vehicles' MAVLink streams, fused into what one control step needs, on the mission clock.

No sockets and no wall clock: :class:`Fusion` is fed decoded messages (``ODOMETRY``,
``SWARMTRACK_RADAR``, ``SWARMTRACK_SIM_STEP``) per UAV index and answers, for a control step
at mission time ``t_k``, which UAVs are in the formation, each one's navigation belief (ENU)
and the radar observations of the step.

Mission clock
    Every decision uses *sim time* taken from the messages' own timestamps. Vehicle ``i``'s
    time maps to mission time as ``t = t_vehicle + offset_i``. The first vehicle heard sets
    the clock (``offset = 0``, so mission time is the world's time and a restarted ground
    station continues on it). A vehicle whose time is more than ``clock_jump_s`` behind the
    mission clock — a vehicle that rebooted (its ``time_usec`` restarts at 0), or a late
    joiner on another clock — gets ``offset = now − t_vehicle`` and an event.
    ``now_s`` is the latest mission time heard.

Radar alignment
    A measurement stamped ``t`` belongs to the first step with ``t_k ≥ t``. One that arrives
    after its step was processed but is at most ``late_window_s`` old at the next step is
    still fused there (one step late, counted in ``radar_late_used``); older ones are dropped
    (``radar_stale_dropped``). Each observation carries the UAV's belief at the measurement
    time: the pose nearest in time (within ``pose_tolerance_s``), moved along its velocity
    and yaw rate to the measurement time.

Gating
    A measurement whose inverted ground fix lies farther from the predicted target than
    ``gate_floor_m + gate_sigma · σ`` is dropped and counted (``radar_gated``), where ``σ²``
    sums the target's position variance, the UAV's horizontal navigation variance and the
    radar's cross-range variance. This keeps a vehicle whose world restarted (a rebooted
    emulator sees a different target) or a faulty radar from pulling the track.

Formation membership
    UAV ``i`` is a member at ``t_k`` while it has a pose and was heard (a timestamped message)
    less than ``silence_timeout_s`` of sim time ago; one silent that long leaves, and rejoins when
    heard again.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gcs.links.boundary import odometry_to_enu
from gcs.links.errors import BoundaryError
from planner.angles import FloatArray, wrap_angle
from planner.models import world_from_measurement
from planner.target_ukf import RadarObservation

_EPS_S = 1e-6


@dataclass(frozen=True)
class FusionConfig:
    """Alignment, silence and gating figures (seconds of sim time, metres)."""

    dt_s: float = 0.1
    late_window_s: float = 0.3
    silence_timeout_s: float = 3.0
    pose_tolerance_s: float = 0.15
    clock_jump_s: float = 2.0
    gate_sigma: float = 5.0
    gate_floor_m: float = 30.0
    pose_history: int = 40


@dataclass
class FusionCounters:
    """What happened to the radar measurements, and clock resets."""

    radar_received: int = 0
    radar_used: int = 0
    radar_late_used: int = 0
    radar_stale_dropped: int = 0
    radar_no_pose: int = 0
    radar_gated: int = 0
    radar_not_member: int = 0
    clock_resets: int = 0
    odometry_rejected: int = 0  # frames or a quaternion the boundary does not take


@dataclass(frozen=True)
class Pose:
    """A navigation belief at mission time ``t_s``: ``mean [5]``, ``cov [5, 5]`` (ENU),
    ``velocity_mps [3]`` and ``yaw_rate_rad_s`` for short extrapolation."""

    t_s: float
    mean: FloatArray
    cov: FloatArray
    velocity_mps: FloatArray
    yaw_rate_rad_s: float

    @property
    def speed_mps(self) -> float:
        """The navigation unit's speed."""
        return float(np.linalg.norm(self.velocity_mps))

    def age_s(self, t_s: float) -> float:
        """How far :meth:`at` extrapolates to reach ``t_s``."""
        return abs(t_s - self.t_s)

    def at(self, t_s: float) -> FloatArray:
        """The mean moved to ``t_s`` along the velocity and yaw rate."""
        dt = t_s - self.t_s
        out = self.mean.copy()
        out[:3] += self.velocity_mps * dt
        out[4] = float(wrap_angle(out[4] + self.yaw_rate_rad_s * dt))
        return out


@dataclass
class RadarFix:
    """A radar measurement waiting for its step: mission time, ``z [3]``, cross-range var,
    and the variances it came with (range, azimuth, elevation: the records keep them)."""

    t_s: float
    z: FloatArray
    angle_var_rad2: float
    variances: tuple[float, float, float] = (math.nan, math.nan, math.nan)


#: what became of a radar return at its step (the store's ``radar_returns.status``)
RADAR_VERDICTS = ("used", "used_late", "gated", "stale", "no_pose", "not_member")


@dataclass
class VehicleStream:
    """What the fusion knows of one UAV (index ``i``, MAVLink system ``i + 1``)."""

    index: int
    offset_s: float = 0.0
    last_t_s: float | None = None
    poses: deque[Pose] = field(default_factory=deque)
    radar: list[RadarFix] = field(default_factory=list)
    step: int | None = None
    step_t_s: float | None = None
    lockstep: bool = False
    odometry_rejected: int = 0

    @property
    def system_id(self) -> int:
        return self.index + 1


class Fusion:
    """Per-UAV streams on one mission clock; see the module docstring."""

    def __init__(self, config: FusionConfig, default_nav_cov: FloatArray) -> None:
        self.config = config
        self.default_nav_cov = np.asarray(default_nav_cov, dtype=float)
        self.vehicles: dict[int, VehicleStream] = {}
        self.now_s: float | None = None
        self.counters = FusionCounters()
        self.last_step_s: float | None = None
        self.events: list[tuple[float | None, str, dict[str, Any]]] = []
        self.verdicts: list[tuple[int, RadarFix, str]] = []

    # -- clock ------------------------------------------------------------------------------
    def stream(self, index: int) -> VehicleStream:
        v = self.vehicles.get(index)
        if v is None:
            v = self.vehicles[index] = VehicleStream(index)
        return v

    def to_mission(self, index: int, vehicle_t_s: float) -> float:
        """Map vehicle ``index``'s timestamp to mission time (re-basing after a reboot)."""
        v = self.stream(index)
        if self.now_s is None:
            self.now_s = vehicle_t_s
            v.offset_s = 0.0
        t = vehicle_t_s + v.offset_s
        if t < self.now_s - self.config.clock_jump_s:
            v.offset_s = self.now_s - vehicle_t_s
            v.poses.clear()
            v.radar.clear()
            v.step = v.step_t_s = None
            self.counters.clock_resets += 1
            self.events.append((self.now_s, "vehicle_clock_reset",
                                {"system_id": v.system_id, "vehicle_t_s": vehicle_t_s,
                                 "offset_s": v.offset_s}))
            t = self.now_s
        t = round(t, 6)
        v.last_t_s = t if v.last_t_s is None else max(v.last_t_s, t)
        self.now_s = max(self.now_s, t)
        return t

    # -- input ------------------------------------------------------------------------------
    def on_message(self, index: int, msg: Any) -> str | None:
        """Take one message of UAV ``index``; returns its type if it was used."""
        kind = msg.get_type()
        if kind == "ODOMETRY":
            try:
                pose = odometry_to_enu(msg)
            except BoundaryError as err:
                self.counters.odometry_rejected += 1
                v = self.stream(index)
                if not v.odometry_rejected:  # one event per vehicle: it may send them at 10 Hz
                    self.events.append((self.now_s, "odometry_rejected",
                                        {"system_id": v.system_id, "reason": str(err)}))
                v.odometry_rejected += 1
                return None
            t = self.to_mission(index, pose.time_s)
            cov = self.default_nav_cov if pose.covariance is None else pose.covariance
            vel = np.zeros(3) if pose.velocity_mps is None else pose.velocity_mps
            v = self.stream(index)
            v.poses.append(Pose(t, pose.state, cov, vel, pose.yaw_rate_rad_s or 0.0))
            while len(v.poses) > self.config.pose_history:
                v.poses.popleft()
        elif kind == "SWARMTRACK_RADAR":
            t = self.to_mission(index, float(msg.time_usec) * 1e-6)
            self.counters.radar_received += 1
            z = np.array([msg.range_m, msg.azimuth_rad, msg.elevation_rad], dtype=float)
            if np.all(np.isfinite(z)):
                self.stream(index).radar.append(RadarFix(
                    t, z, float(msg.azimuth_var_rad2),
                    (float(msg.range_var_m2), float(msg.azimuth_var_rad2),
                     float(msg.elevation_var_rad2))))
        elif kind == "SWARMTRACK_SIM_STEP":
            t = self.to_mission(index, float(msg.time_usec) * 1e-6)
            v = self.stream(index)
            v.step, v.step_t_s, v.lockstep = int(msg.step), t, bool(msg.lockstep)
        else:
            return None
        return str(kind)

    # -- queries ----------------------------------------------------------------------------
    def members(self, t_s: float) -> list[int]:
        """UAV indices in the formation at ``t_s`` (posed, heard within the silence timeout)."""
        out = []
        for i, v in sorted(self.vehicles.items()):
            if v.poses and v.last_t_s is not None and (
                    t_s - v.last_t_s < self.config.silence_timeout_s - _EPS_S):
                out.append(i)
        return out

    def _pose_near(self, v: VehicleStream, t_s: float) -> Pose | None:
        best = min(v.poses, key=lambda p: abs(p.t_s - t_s), default=None)
        if best is None or abs(best.t_s - t_s) > self.config.pose_tolerance_s + _EPS_S:
            return None
        return best

    def belief(self, index: int, t_s: float) -> tuple[FloatArray, FloatArray] | None:
        """UAV ``index``'s belief at ``t_s``: the latest pose up to ``t_s``, moved to ``t_s``."""
        pose = self.latest_pose(index, t_s)
        return None if pose is None else (pose.at(t_s), pose.cov)

    def latest_pose(self, index: int, t_s: float) -> Pose | None:
        """UAV ``index``'s latest pose up to ``t_s`` (its first, if all are later): what
        :meth:`belief` moves to ``t_s``; its speed and age are the pose's."""
        v = self.vehicles.get(index)
        if v is None or not v.poses:
            return None
        past = [p for p in v.poses if p.t_s <= t_s + _EPS_S]
        return past[-1] if past else v.poses[0]

    def observations(self, t_s: float, members: list[int],
                     target: tuple[FloatArray, FloatArray] | None = None,
                     ) -> tuple[list[RadarObservation], set[int]]:
        """Radar observations for the step at ``t_s`` and the UAVs they came from.

        ``target``: predicted target position ``[2]`` and its covariance ``[2, 2]`` for the
        gate (None: no gate, e.g. before a track exists)."""
        c = self.config
        prev = self.last_step_s
        self.last_step_s = t_s
        out: list[RadarObservation] = []
        seen: set[int] = set()
        for i, v in sorted(self.vehicles.items()):
            due = [r for r in v.radar if r.t_s <= t_s + _EPS_S]
            v.radar = [r for r in v.radar if r.t_s > t_s + _EPS_S]
            for r in due:
                if r.t_s < t_s - c.late_window_s - _EPS_S:
                    self.counters.radar_stale_dropped += 1
                    self.verdicts.append((i, r, "stale"))
                    continue
                if i not in members:
                    self.counters.radar_not_member += 1
                    self.verdicts.append((i, r, "not_member"))
                    continue
                pose = self._pose_near(v, r.t_s)
                if pose is None:
                    self.counters.radar_no_pose += 1
                    self.verdicts.append((i, r, "no_pose"))
                    continue
                mean = pose.at(r.t_s)
                if target is not None and not self._inside_gate(mean, pose.cov, r, target):
                    self.counters.radar_gated += 1
                    self.verdicts.append((i, r, "gated"))
                    continue
                late = prev is not None and r.t_s <= prev + _EPS_S
                if late:
                    self.counters.radar_late_used += 1
                self.counters.radar_used += 1
                self.verdicts.append((i, r, "used_late" if late else "used"))
                out.append(RadarObservation(r.z, mean, pose.cov, i))
                seen.add(i)
        return out, seen

    def take_verdicts(self) -> list[tuple[int, RadarFix, str]]:
        """What became of each radar return decided since the last call: ``(UAV index,
        return, verdict)``, verdict one of :data:`RADAR_VERDICTS` (for the records)."""
        verdicts, self.verdicts = self.verdicts, []
        return verdicts

    def _inside_gate(self, uav_mean: FloatArray, uav_cov: FloatArray, r: RadarFix,
                     target: tuple[FloatArray, FloatArray]) -> bool:
        fix = world_from_measurement(uav_mean, r.z)[:2]
        xy, cov = target
        var = (float(np.trace(cov)) + float(uav_cov[0, 0] + uav_cov[1, 1])
               + 2.0 * float(r.z[0]) ** 2 * max(r.angle_var_rad2, 0.0))
        distance = float(np.hypot(*(fix - np.asarray(xy, dtype=float))))
        return distance <= self.config.gate_floor_m + self.config.gate_sigma * math.sqrt(var)

    def take_events(self) -> list[tuple[float | None, str, dict[str, Any]]]:
        events, self.events = self.events, []
        return events
