"""The simulated world: truth of the target and the UAVs, its clock, and the lockstep handshake.

Clock
-----
The world advances in *steps* of the scenario's ``dt_s`` (0.1 s in the paper), each made of
``n_sub`` physics sub-steps of ``dt_s / n_sub`` with ``n_sub = round(dt_s / 0.02)`` (50 Hz
for the paper). Step ``k`` ends at simulation time ``t_k = k·dt_s``; step 0 is the initial
state. Every MAVLink time field is simulation time; nothing depends on the wall clock except
the pacing in real-time mode (``speed`` × real time).

Per step: the UAVs' process noise is drawn once and held over the sub-steps (the paper's
per-ΔT noise, see :mod:`vehicle_sim.vehicle`); each sub-step moves every UAV, sends the
telemetry that is due and takes the radar measurements that are due (at ``radar.phase_s`` and
every ``1 / radar.rate_hz`` s after, only inside the field of view and range,
:func:`vehicle_sim.truth.sample_radar`), each to be sent after its sensor latency (uniform in
``radar.latency_s``, its own random stream; none inside ``radar.outages_s``), stamped with the
time it was taken; at the end of the step the target (:class:`vehicle_sim.truth.TargetTruth`)
and the navigation errors advance by ``dt_s``. Within a step the radar sees the target
extrapolated from ``t_k`` along its heading at its speed.

Random streams are independent per entity, drawn from
``SeedSequence(seed, spawn_key=...)`` (target ``(0,)``; vehicle i process noise ``(1, i, 0)``,
navigation ``(1, i, 1)``, radar ``(1, i, 2)``), so a process that runs one vehicle
(``--vehicle K``) produces the same target truth and the same vehicle K as the whole swarm.

Lockstep handshake (``--lockstep``)
-----------------------------------
1. After step ``k``'s state is computed the world sends, for every vehicle, the telemetry,
   radar and STATUSTEXT due at ``t_k`` on its links, then ``SWARMTRACK_SIM_STEP{step=k,
   time_usec=t_k, dt_usec, lockstep=1}`` on the vehicle's API link (from system = vehicle,
   component ``SIM_COMPONENT_ID``) as the last message of the step on that link. On the
   simulator channel it sends the truth (SWARMTRACK_TARGET_TRUTH, one SWARMTRACK_UAV_TRUTH
   per vehicle) and then SWARMTRACK_SIM_STEP from (``SIM_SYSTEM_ID``, ``SIM_COMPONENT_ID``).
2. The ground station uses the data up to ``t_k``, sends its setpoints and commands for the
   step, and *then* sends ``SWARMTRACK_SIM_STEP_ACK{step=k, target_system}`` — on the vehicle's
   API (or GCS) link or on the simulator channel; the world listens on all of them.
   ``target_system = 0`` acknowledges step k for every vehicle of the receiving world process;
   ``target_system = s`` acknowledges it for vehicle ``s`` only. With one process per vehicle
   (``--vehicle K``) send the acknowledgement on each vehicle's link.
3. The world waits until step ``k`` is acknowledged for every vehicle it simulates (crashed
   ones included), then reads every datagram already waiting on its sockets (loopback UDP
   delivers a datagram before ``sendto`` returns, so everything the station sent before
   the acknowledgement is there), applies them, and computes step ``k+1``. Commands are
   applied at ``t_k``. Acknowledgements of other steps are ignored.
4. If no acknowledgement arrives within ``lockstep_timeout_s`` of wall time (0: wait forever)
   the world advances anyway and counts a timeout (such a run is no longer reproducible).
   While waiting it repeats, on every vehicle's links, the last HEARTBEAT sent, the state
   telemetry sent at ``t_k`` (ODOMETRY, ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT,
   rebuilt from the unchanged state) and SWARMTRACK_SIM_STEP — every 0.05 s of wall time
   until the first acknowledgement of the run, every 0.5 s after — so a station that starts
   late (its sockets opened after step 0 was sent) still gets everything step ``k`` carried
   but the radar (none is due at step 0) and runs step ``k`` itself: the station's first
   control step is step 0 whichever of the two starts first. A repeat carries nothing a
   station that heard the step did not already know.

With the same seed and a deterministic station, two lockstep runs produce identical truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planner.angles import FloatArray
from planner.config import Scenario
from planner.frames import enu_to_ned, yaw_enu_to_ned
from vehicle_sim.truth import TargetTruth, UavStreams, sample_radar, target_rng
from vehicle_sim.vehicle import Vehicle

PHYSICS_DT_S = 0.02


@dataclass(frozen=True)
class RadarSample:
    vehicle_index: int
    t_s: float
    measurement: FloatArray
    send_s: float = 0.0  # when the sensor's latency has passed


class World:
    """Truth of one scenario for the vehicles ``indices`` (all of them by default)."""

    def __init__(self, scenario: Scenario, seed: int, indices: list[int] | None = None,
                 physics_dt_s: float = PHYSICS_DT_S) -> None:
        self.scenario = scenario
        self.seed = seed
        self.indices = list(range(len(scenario.uavs))) if indices is None else list(indices)
        self.dt_s = scenario.scenario.dt_s
        self.n_sub = max(1, int(round(self.dt_s / physics_dt_s)))
        self.physics_dt_s = self.dt_s / self.n_sub
        self.target = TargetTruth(scenario.target, target_rng(seed))
        streams = [UavStreams.of(seed, i) for i in self.indices]
        self.vehicles = [Vehicle(scenario, i, st.process, st.navigation)
                         for i, st in zip(self.indices, streams, strict=True)]
        self._radar_rng = [st.radar for st in streams]
        self._latency_rng = [st.latency for st in streams]
        self.radar_period_s = 1.0 / scenario.radar.rate_hz
        self.radar_phase_s = scenario.radar.phase_s
        # the first measurement at the phase, or one period in (none at t = 0)
        first = self.radar_phase_s if self.radar_phase_s > 0 else self.radar_period_s
        self._radar_due = [first for _ in self.indices]
        self.step = 0
        self.substep = 0

    @property
    def t_s(self) -> float:
        """Simulation time of the current state (from integer counters, no drift)."""
        return (self.step * self.n_sub + self.substep) * self.physics_dt_s

    def begin_step(self) -> None:
        for v in self.vehicles:
            v.draw_process_noise()

    def advance_substep(self) -> list[RadarSample]:
        """Move every UAV by one physics step; return the radar measurements due now."""
        self.substep += 1
        t = self.t_s
        tau = self.substep * self.physics_dt_s
        theta = float(self.target.state[2])
        target_xy = self.target.xy_m + self.target.speed_mps * tau * np.array(
            [math.cos(theta), math.sin(theta)])
        out: list[RadarSample] = []
        radar = self.scenario.radar
        for j, v in enumerate(self.vehicles):
            v.step(self.physics_dt_s, t)
            if t + 1e-9 < self._radar_due[j]:
                continue
            period, phase = self.radar_period_s, self.radar_phase_s
            self._radar_due[j] = phase + (math.floor((t - phase + 1e-9) / period) + 1) * period
            if v.crashed:
                continue
            z = sample_radar(v.state, target_xy, radar, self._radar_rng[j])
            if any(a <= t <= b for a, b in radar.outages_s):
                z = None  # drawn all the same: an outage changes no later draw
            lo, hi = radar.latency_s
            latency = lo if hi <= lo else float(self._latency_rng[j].uniform(lo, hi))
            if z is not None:
                out.append(RadarSample(j, t, z, t + latency))
        return out

    def end_step(self) -> None:
        self.target.step(self.dt_s)
        for v in self.vehicles:
            v.step_navigation(self.dt_s)
        self.step += 1
        self.substep = 0

    # ------------------------------------------------------------------ truth
    def target_truth_ned(self) -> dict[str, float]:
        st = self.target
        theta = float(st.state[2])
        p = enu_to_ned([st.state[0], st.state[1], 0.0])
        v = enu_to_ned([st.speed_mps * math.cos(theta), st.speed_mps * math.sin(theta), 0.0])
        return {"x_m": float(p[0]), "y_m": float(p[1]), "z_m": 0.0, "vx_mps": float(v[0]),
                "vy_mps": float(v[1]), "yaw_rad": float(yaw_enu_to_ned(theta)),
                "speed_mps": st.speed_mps, "yaw_rate_radps": -st.turn_rate_radps}

    def truth_record(self) -> dict[str, Any]:
        """One line of the truth log (ENU, the planner's frame), for evaluation."""
        st = self.target
        return {
            "step": self.step,
            "t_s": self.t_s,
            "target": {"x_m": float(st.state[0]), "y_m": float(st.state[1]),
                       "heading_rad": float(st.state[2]), "speed_mps": st.speed_mps,
                       "turn_rate_radps": st.turn_rate_radps},
            "uavs": [
                {"system_id": v.system_id, "x_m": float(v.state[0]), "y_m": float(v.state[1]),
                 "z_m": float(v.state[2]), "pitch_rad": float(v.state[3]),
                 "yaw_rad": float(v.state[4]), "speed_mps": float(v.u_applied[0]),
                 "nav_error": [float(e) for e in v.nav.error], "mode": v.mode.name,
                 "armed": v.armed, "crashed": v.crashed}
                for v in self.vehicles
            ],
        }


@dataclass
class LockstepGate:
    """Which vehicles still have to acknowledge the current step (see the module docstring)."""

    system_ids: list[int]
    step: int = 0
    pending: set[int] = field(default_factory=set)
    timeouts: int = 0
    acks: int = 0

    def expect(self, step: int) -> None:
        self.step = step
        self.pending = set(self.system_ids)

    def ack(self, step: int, target_system: int) -> None:
        if step != self.step:
            return
        self.acks += 1
        if target_system == 0:
            self.pending.clear()
        else:
            self.pending.discard(target_system)

    @property
    def ready(self) -> bool:
        return not self.pending
