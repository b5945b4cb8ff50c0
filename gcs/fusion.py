"""The vehicles' MAVLink streams, fused into what one control step needs, on the mission clock.

No sockets and no wall clock: :class:`Fusion` is fed decoded messages (``ODOMETRY``,
``SWARMTRACK_RADAR``, ``SWARMTRACK_SIM_STEP``) per UAV index and answers, for a control step
at mission time ``t_k``, which UAVs are in the formation, each one's navigation belief (ENU)
and the radar observations of the step.

Mission clock
    Every decision uses *sim time* taken from the messages' own timestamps. Vehicle ``i``'s
    time maps to mission time as ``t = t_vehicle + offset_i``. A vehicle that sends
    SWARMTRACK_SIM_STEP (the emulators) is mapped exactly: step ``k`` of ``dt`` ends at the
    world's time ``k·dt``, so ``offset_i = k·dt − time_usec`` whatever its clock (booted
    seconds before the world, or rebooted), and what it sent before is moved onto the
    mission clock with it. Otherwise the first vehicle heard sets the clock (``offset = 0``,
    so mission time is the world's time and a restarted ground station continues on it).
    Another vehicle without SIM_STEP (a PX4 autopilot, its clock counting from its own boot)
    is mapped through the station's monotonic clock: with ``a`` a message's arrival time, the
    least ``a − t_vehicle`` seen (the least-delayed message) estimates each clock against the
    station's, ``offset_i = min(a − t_i) − min(a − t_ref) + offset_ref`` — NTP's and
    TIMESYNC's minimum-delay filter, here on every timestamped message, so it errs by the
    difference of the two links' least delays (exact for equal links; the station gives
    arrival times in real time only, where sim time runs with the wall). Once steps have run,
    a SIM_STEP that would move a vehicle by more than ``clock_jump_s`` comes from another
    world (an emulator restarted at step 0) and is not followed. Without arrival
    times, a vehicle whose time is more than ``clock_jump_s`` off the mission clock — a
    vehicle that rebooted (its ``time_usec`` restarts at 0), or a late joiner on another
    clock — gets ``offset = now − t_vehicle`` and an event; a reboot (time behind by that
    much) always resets the mapping. ``now_s`` is the latest mission time heard.

Delayed fusion horizon
    Samples are fused at their own timestamps, in time order, on a horizon ``horizon_s``
    behind the control step (PX4 EKF2's fusion time horizon; ETH MSF's time-delay
    compensation): the step at ``t_k`` asks :meth:`Fusion.instants` for every fusion instant in
    ``(t_f', t_f]``, ``t_f = t_k − horizon_s`` (``t_f'`` the last call's), each a mission time
    at which a member's navigation unit reported (ODOMETRY) or its radar measured. At an
    instant every member's belief is its report of that time where it made one (a *fix*, age
    0), else the two reports around it interpolated (age: the distance to the nearer, so no
    fix), else its latest report moved along its velocity and yaw rate; a radar return
    carries its UAV's belief at the return's time. A sample stamped at or before ``t_f'``
    when it arrives can no longer be fused in order: a radar return is dropped
    (``radar_stale_dropped``), an ODOMETRY is kept for beliefs but fixes nothing
    (``odometry_late``); a return that arrived after a control step passed its time but
    inside the horizon is fused in order (``radar_late_used``). The caller predicts the
    fused estimate forward to ``t_k``. In lockstep every sample of ``t_k`` is in when step
    ``k`` runs, so ``horizon_s = 0``: one instant per step, at ``t_k``.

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
from bisect import bisect_left, insort
from collections.abc import Callable
from dataclasses import dataclass, field, replace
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
    horizon_s: float = 0.0  # the station sets it by clock mode (lockstep 0)
    silence_timeout_s: float = 3.0
    pose_tolerance_s: float = 0.15
    clock_jump_s: float = 2.0
    gate_sigma: float = 5.0
    gate_floor_m: float = 30.0
    pose_history_s: float = 4.0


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
    odometry_late: int = 0  # behind the fusion horizon when it arrived: no fix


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
    after_step: bool = False  # it arrived after a control step at or past its time ran


@dataclass(frozen=True)
class Belief:
    """A UAV's believed state ``mean [5]`` (ENU) at an instant, its covariance, the speed it
    flew, ``age_s``: how far it is from a report of the navigation unit (0: the report), and
    ``spread_s``: the variance, in seconds of the navigation error's random walk, of the true
    report about this one — ``(t − t_a)(t_b − t)/(t_b − t_a)`` between reports at ``t_a``,
    ``t_b`` (a Brownian bridge), the age beyond the last, 0 for a report."""

    mean: FloatArray
    cov: FloatArray
    speed_mps: float
    age_s: float
    spread_s: float = 0.0


@dataclass
class FusionInstant:
    """One mission time on the fusion horizon: the radar observations of ``t_s`` (each with
    its UAV's belief then) and every member's belief then (see the module docstring)."""

    t_s: float
    observations: list[RadarObservation]
    beliefs: dict[int, Belief]

    @property
    def means(self) -> dict[int, FloatArray]:
        return {i: b.mean for i, b in self.beliefs.items()}

    @property
    def speeds_mps(self) -> dict[int, float]:
        return {i: b.speed_mps for i, b in self.beliefs.items()}

    @property
    def ages_s(self) -> dict[int, float]:
        return {i: b.age_s for i, b in self.beliefs.items()}


#: what became of a radar return at its step (the store's ``radar_returns.status``)
RADAR_VERDICTS = ("used", "used_late", "gated", "stale", "no_pose", "not_member")


@dataclass
class VehicleStream:
    """What the fusion knows of one UAV (index ``i``, MAVLink system ``i + 1``)."""

    index: int
    offset_s: float = 0.0
    last_t_s: float | None = None
    poses: list[Pose] = field(default_factory=list)  # in time order
    radar: list[RadarFix] = field(default_factory=list)
    step: int | None = None
    step_t_s: float | None = None
    lockstep: bool = False
    odometry_rejected: int = 0
    synced: bool = False  # its offset comes from its SWARMTRACK_SIM_STEP
    least_lag_s: float | None = None  # least (arrival − its time) seen, station clock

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
        self.fused_s: float | None = None  # the fusion horizon reached so far
        self.reference: int | None = None  # the vehicle whose clock set the mission clock
        self.events: list[tuple[float | None, str, dict[str, Any]]] = []
        self.verdicts: list[tuple[int, RadarFix, str]] = []

    # -- clock ------------------------------------------------------------------------------
    def stream(self, index: int) -> VehicleStream:
        v = self.vehicles.get(index)
        if v is None:
            v = self.vehicles[index] = VehicleStream(index)
        return v

    def to_mission(self, index: int, vehicle_t_s: float, arrival_s: float | None = None) -> float:
        """Map vehicle ``index``'s timestamp to mission time (re-basing after a reboot);
        ``arrival_s``: when the message arrived, on the station's monotonic clock."""
        v = self.stream(index)
        if self.now_s is None:
            self.now_s = vehicle_t_s
            v.offset_s = 0.0
            self.reference = index
        if arrival_s is not None:
            self._map_by_arrival(index, v, vehicle_t_s, arrival_s)
        t = vehicle_t_s + v.offset_s
        jump = self.config.clock_jump_s
        # behind: a reboot (even of a synced clock); ahead: a late joiner on its own clock
        if t < self.now_s - jump or (t > self.now_s + jump and not v.synced
                                      and not self._alone(index)):
            v.synced = False
            v.least_lag_s = None
            v.offset_s = self.now_s - vehicle_t_s
            if v.last_t_s is None:  # its first message: another clock, not a reset
                self.events.append((self.now_s, "vehicle_clock_synced",
                                    {"system_id": v.system_id, "offset_s": v.offset_s}))
                return self._heard(v, self.now_s)
            v.poses.clear()
            v.radar.clear()
            v.step = v.step_t_s = None
            self.counters.clock_resets += 1
            self.events.append((self.now_s, "vehicle_clock_reset",
                                {"system_id": v.system_id, "vehicle_t_s": vehicle_t_s,
                                 "offset_s": v.offset_s}))
            t = self.now_s
        return self._heard(v, t)

    def _heard(self, v: VehicleStream, t_s: float) -> float:
        t = round(t_s, 6)
        v.last_t_s = t if v.last_t_s is None else max(v.last_t_s, t)
        self.now_s = t if self.now_s is None else max(self.now_s, t)
        return t

    def _map_by_arrival(self, index: int, v: VehicleStream, vehicle_t_s: float,
                        arrival_s: float) -> None:
        """The minimum-delay estimate of an unsynced vehicle's offset (module docstring)."""
        lag = arrival_s - vehicle_t_s
        v.least_lag_s = lag if v.least_lag_s is None else min(v.least_lag_s, lag)
        ref = self.vehicles.get(self.reference) if self.reference is not None else None
        if v.synced or ref is None or index == self.reference or ref.least_lag_s is None:
            return
        want = round(v.least_lag_s - ref.least_lag_s + ref.offset_s, 6)
        if v.last_t_s is None:
            v.offset_s = want
        elif abs(want - v.offset_s) >= _EPS_S:
            self._move(v, want)

    def _move(self, v: VehicleStream, offset_s: float) -> None:
        """Vehicle ``v`` onto ``offset_s``, what it already sent moved by the change."""
        delta = offset_s - v.offset_s
        v.offset_s = offset_s
        v.poses = [replace(p, t_s=round(p.t_s + delta, 6)) for p in v.poses]
        for r in v.radar:
            r.t_s = round(r.t_s + delta, 6)
        if v.last_t_s is not None:
            v.last_t_s = round(v.last_t_s + delta, 6)
        heard = [u.last_t_s for u in self.vehicles.values() if u.last_t_s is not None]
        self.now_s = max(heard) if heard else None

    def _alone(self, index: int) -> bool:
        """No vehicle but ``index`` has been heard (its clock is the mission's)."""
        return all(i == index or v.last_t_s is None for i, v in self.vehicles.items())

    def sync(self, index: int, offset_s: float) -> None:
        """Put vehicle ``index`` on the mission clock with ``offset_s`` (from its
        SWARMTRACK_SIM_STEP), moving what it already sent by the change."""
        v = self.stream(index)
        delta = offset_s - v.offset_s
        if abs(delta) < _EPS_S:
            v.synced = True
            return
        if abs(delta) > self.config.clock_jump_s and self.last_step_s is not None:
            # steps ran on the mission clock, and this vehicle's world is another one (an
            # emulator process restarted at step 0): it stays on the clock the jump rule gave
            v.synced = False
            return
        v.synced = True
        if abs(delta) > self.config.clock_jump_s:
            self.events.append((self.now_s, "vehicle_clock_synced",
                                {"system_id": v.system_id, "offset_s": round(offset_s, 6)}))
        self._move(v, offset_s)

    # -- input ------------------------------------------------------------------------------
    def on_message(self, index: int, msg: Any, arrival_s: float | None = None) -> str | None:
        """Take one message of UAV ``index`` (``arrival_s``: when it arrived, on the
        station's monotonic clock); returns its type if it was used."""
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
            t = self.to_mission(index, pose.time_s, arrival_s)
            cov = self.default_nav_cov if pose.covariance is None else pose.covariance
            vel = np.zeros(3) if pose.velocity_mps is None else pose.velocity_mps
            v = self.stream(index)
            k = bisect_left(v.poses, t - _EPS_S, key=lambda p: p.t_s)
            if k < len(v.poses) and v.poses[k].t_s <= t + _EPS_S:
                return str(kind)  # a repeat (a lockstep world resends its step's telemetry)
            if self.fused_s is not None and t <= self.fused_s + _EPS_S:
                self.counters.odometry_late += 1
            insort(v.poses, Pose(t, pose.state, cov, vel, pose.yaw_rate_rad_s or 0.0),
                   key=lambda p: p.t_s)
            keep_after = v.poses[-1].t_s - self.config.pose_history_s
            while len(v.poses) > 2 and v.poses[0].t_s < keep_after:
                v.poses.pop(0)
        elif kind == "SWARMTRACK_RADAR":
            t = self.to_mission(index, float(msg.time_usec) * 1e-6, arrival_s)
            self.counters.radar_received += 1
            z = np.array([msg.range_m, msg.azimuth_rad, msg.elevation_rad], dtype=float)
            if np.all(np.isfinite(z)):
                self.stream(index).radar.append(RadarFix(
                    t, z, float(msg.azimuth_var_rad2),
                    (float(msg.range_var_m2), float(msg.azimuth_var_rad2),
                     float(msg.elevation_var_rad2)),
                    self.last_step_s is not None and t <= self.last_step_s + _EPS_S))
        elif kind == "SWARMTRACK_SIM_STEP":
            vehicle_t = float(msg.time_usec) * 1e-6
            self.sync(index, round(int(msg.step) * int(msg.dt_usec) * 1e-6 - vehicle_t, 6))
            t = self.to_mission(index, vehicle_t, arrival_s)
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

    def belief_at(self, index: int, t_s: float) -> Belief | None:
        """UAV ``index``'s belief at ``t_s`` from its reports (see the module docstring)."""
        v = self.vehicles.get(index)
        if v is None or not v.poses:
            return None
        k = bisect_left(v.poses, t_s - _EPS_S, key=lambda p: p.t_s)
        after = v.poses[k] if k < len(v.poses) else None
        if after is not None and after.t_s <= t_s + _EPS_S:
            return Belief(after.mean, after.cov, after.speed_mps, 0.0)
        before = v.poses[k - 1] if k > 0 else None
        if before is not None and after is not None:
            w = (t_s - before.t_s) / (after.t_s - before.t_s)
            mean = before.mean + w * (after.mean - before.mean)
            mean[4] = float(wrap_angle(before.mean[4] + w * float(
                wrap_angle(after.mean[4] - before.mean[4]))))
            speed = before.speed_mps + w * (after.speed_mps - before.speed_mps)
            return Belief(mean, before.cov if w < 0.5 else after.cov, speed,
                          min(t_s - before.t_s, after.t_s - t_s),
                          (t_s - before.t_s) * (after.t_s - t_s) / (after.t_s - before.t_s))
        pose = before if before is not None else after
        assert pose is not None
        return Belief(pose.at(t_s), pose.cov, pose.speed_mps, pose.age_s(t_s), pose.age_s(t_s))

    def _belief_for_radar(self, index: int, t_s: float) -> Belief | None:
        """The belief a radar return at ``t_s`` is fused with: reports around it at most
        ``2 pose_tolerance_s`` apart, or one within ``pose_tolerance_s``; else None."""
        b = self.belief_at(index, t_s)
        if b is None or b.age_s > self.config.pose_tolerance_s + _EPS_S:
            return None
        return b

    def instants(self, t_k: float, members: list[int],
                 target_at: Callable[[float], tuple[FloatArray, FloatArray] | None]
                 | None = None) -> list[FusionInstant]:
        """The fusion instants up to ``t_k − horizon_s`` not fused yet, in time order.

        ``target_at(t)``: the predicted target position ``[2]`` and its covariance ``[2, 2]``
        at ``t`` for the gate (None, or returning None: no gate, e.g. before a track)."""
        c = self.config
        t_f = round(t_k - c.horizon_s, 6)
        start = self.fused_s if self.fused_s is not None else t_f - max(c.horizon_s, c.dt_s)
        self.last_step_s = t_k if self.last_step_s is None else max(self.last_step_s, t_k)
        if t_f <= start + _EPS_S:
            return []
        self.fused_s = t_f
        radar_at: dict[float, list[tuple[int, RadarFix]]] = {}
        times: set[float] = set()
        for i, v in sorted(self.vehicles.items()):
            keep = []
            for r in v.radar:
                if r.t_s > t_f + _EPS_S:
                    keep.append(r)
                elif r.t_s <= start + _EPS_S:
                    self.counters.radar_stale_dropped += 1
                    self.verdicts.append((i, r, "stale"))
                elif i not in members:
                    self.counters.radar_not_member += 1
                    self.verdicts.append((i, r, "not_member"))
                else:
                    radar_at.setdefault(r.t_s, []).append((i, r))
            v.radar = keep
            if i in members:
                times.update(p.t_s for p in v.poses if start + _EPS_S < p.t_s <= t_f + _EPS_S)
        out = []
        for t in sorted(times | set(radar_at)):
            beliefs = {i: b for i in members if (b := self.belief_at(i, t)) is not None}
            target = target_at(t) if target_at is not None else None
            obs = []
            for i, r in radar_at.get(t, []):
                b = self._belief_for_radar(i, t)
                if b is None:
                    self.counters.radar_no_pose += 1
                    self.verdicts.append((i, r, "no_pose"))
                elif target is not None and not self._inside_gate(b.mean, b.cov, r, target):
                    self.counters.radar_gated += 1
                    self.verdicts.append((i, r, "gated"))
                else:
                    self.counters.radar_used += 1
                    self.counters.radar_late_used += int(r.after_step)
                    self.verdicts.append((i, r, "used_late" if r.after_step else "used"))
                    obs.append(RadarObservation(r.z, b.mean, b.cov, i, b.spread_s))
            out.append(FusionInstant(t, obs, beliefs))
        return out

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
