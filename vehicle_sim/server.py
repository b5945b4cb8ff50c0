"""The simulator process: a selector loop that runs a :class:`~vehicle_sim.world.World` and
all its vehicles' MAVLink links, in real time (scaled) or in lockstep.

One process serves any number of vehicles: one thread, one selector over every socket.
Construct with a :class:`SimOptions`, call :meth:`SimServer.run` (blocking; returns when the
duration is reached or :meth:`SimServer.stop` is called). For tests,
:meth:`SimServer.start_thread` runs it in a background thread.
"""

from __future__ import annotations

import json
import logging
import math
import selectors
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import IO, Any

from planner.config import Scenario
from planner.frames import enu_to_ned, yaw_enu_to_ned
from swarmlink import SIM_COMPONENT_ID, SIM_SYSTEM_ID
from swarmlink import swarmtrack as mavlink
from vehicle_sim.link import Endpoint
from vehicle_sim.ports import PortLayout
from vehicle_sim.protocol import AUTOPILOT_COMPONENT_ID, FAST_STREAMS, VehicleNode
from vehicle_sim.signing import Signing, advance_to_wall_clock
from vehicle_sim.telemetry import TelemetryBuilder, sim_step
from vehicle_sim.vehicle import Vehicle
from vehicle_sim.world import PHYSICS_DT_S, LockstepGate, RadarSample, World

log = logging.getLogger(__name__)

LOCKSTEP_REPEAT_S = 0.5
#: Repeat period while no acknowledgement was ever received (a station that starts after the
#: world sent step 0 learns it at once).
LOCKSTEP_FIRST_REPEAT_S = 0.05
SIGNING_PERSIST_S = 10.0

M = mavlink
_HB = M.MAVLINK_MSG_ID_HEARTBEAT


@dataclass
class SimOptions:
    """How to run a scenario (the ``swarmtrack sim`` flags)."""

    seed: int
    duration_s: float
    lockstep: bool = False
    speed: float = 1.0
    lockstep_timeout_s: float = 2.0
    vehicles: list[int] | None = None
    ports: PortLayout = field(default_factory=PortLayout)
    telemetry_hz: float = 10.0
    physics_dt_s: float = PHYSICS_DT_S
    out_dir: Path | None = None
    signing: Signing | None = None


@dataclass
class SimStats:
    steps: int = 0
    wall_s: float = 0.0
    lockstep_timeouts: int = 0
    lockstep_acks: int = 0
    late_substeps: int = 0
    radar_measurements: int = 0
    handler_errors: int = 0


class SimServer:
    """Owns the world, the endpoints, the truth log; runs the loop."""

    def __init__(self, scenario: Scenario, options: SimOptions,
                 on_event: Callable[[dict[str, Any]], None] | None = None) -> None:
        self.scenario = scenario
        self.options = options
        self.on_event = on_event
        self.world = World(scenario, options.seed, options.vehicles, options.physics_dt_s)
        self.stats = SimStats()
        self._radar_waiting: list[RadarSample] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.selector = selectors.DefaultSelector()
        ports = options.ports
        signing = options.signing
        ts0 = signing.initial_timestamp() if signing is not None else 0
        self.nodes: list[VehicleNode] = []
        self.endpoints: list[Endpoint] = []
        self._owner: dict[int, VehicleNode | None] = {}
        try:
            for j, v in enumerate(self.world.vehicles):
                k = v.index
                api_remote, api_local = ports.api(k)
                gcs_remote, gcs_local = ports.gcs(k)
                api = Endpoint(f"api{v.system_id}", api_local, api_remote, v.system_id,
                               AUTOPILOT_COMPONENT_ID, signing, 2 * j, ts0)
                gcs = Endpoint(f"gcs{v.system_id}", gcs_local, gcs_remote, v.system_id,
                               AUTOPILOT_COMPONENT_ID, signing, 2 * j + 1, ts0)
                node = VehicleNode(v, TelemetryBuilder(scenario, v), api, gcs,
                                   options.telemetry_hz, self._vehicle_event)
                self.nodes.append(node)
                for ep in (api, gcs):
                    self._register(ep, node)
            sim_remote, sim_local = ports.sim()
            self.sim_ep = Endpoint("sim", sim_local, sim_remote, SIM_SYSTEM_ID, SIM_COMPONENT_ID,
                                   signing, 255, ts0)
            self._register(self.sim_ep, None)
        except OSError:
            self.close()
            raise
        self.gate = LockstepGate([v.system_id for v in self.world.vehicles])
        self._truth_log: IO[str] | None = None
        self._event_log: IO[str] | None = None
        if options.out_dir is not None:
            options.out_dir.mkdir(parents=True, exist_ok=True)
            self._truth_log = (options.out_dir / "truth.jsonl").open("w", encoding="utf-8")
            self._event_log = (options.out_dir / "events.jsonl").open("w", encoding="utf-8")
        self._last_persist_wall = time.monotonic()
        self._last_heartbeat: dict[int, mavlink.MAVLink_message] = {}

    def _register(self, ep: Endpoint, node: VehicleNode | None) -> None:
        self.endpoints.append(ep)
        self._owner[ep.fileno()] = node
        self.selector.register(ep.sock, selectors.EVENT_READ, ep)

    # ------------------------------------------------------------------ events
    def _vehicle_event(self, vehicle: Vehicle, severity: int, text: str) -> None:
        record = {"event": "statustext", "t_s": self.world.t_s, "system_id": vehicle.system_id,
                  "severity": severity, "text": text}
        if self._event_log is not None:
            self._event_log.write(json.dumps(record) + "\n")
        if self.on_event is not None:
            self.on_event(record)

    def start_info(self) -> dict[str, Any]:
        o = self.options
        return {
            "event": "start", "scenario": self.scenario.scenario.name,
            "vehicles": [v.system_id for v in self.world.vehicles],
            "mode": "lockstep" if o.lockstep else "realtime", "speed": o.speed,
            "seed": o.seed, "duration_s": o.duration_s, "dt_s": self.world.dt_s,
            "physics_dt_s": self.world.physics_dt_s, "signing": o.signing is not None,
            "ports": o.ports.describe([v.index for v in self.world.vehicles]),
        }

    # ------------------------------------------------------------------ I/O
    def _dispatch(self, ep: Endpoint) -> None:
        node = self._owner.get(ep.fileno())
        t = self.world.t_s
        for msg, _addr in ep.receive():
            if msg.get_msgId() == M.MAVLINK_MSG_ID_SWARMTRACK_SIM_STEP_ACK:
                ack: Any = msg
                self.gate.ack(ack.step, ack.target_system)
                continue
            if node is not None:
                try:
                    node.handle(ep, msg, t)
                except Exception:  # a hostile message must never stop the world
                    self.stats.handler_errors += 1
                    log.exception("error handling %s on %s", msg.get_type(), ep.name)

    def _poll(self, timeout_s: float) -> None:
        for key, _ in self.selector.select(max(0.0, timeout_s)):
            ep = key.data
            assert isinstance(ep, Endpoint)
            self._dispatch(ep)

    def drain(self) -> None:
        """Handle every datagram already waiting on any socket."""
        for ep in self.endpoints:
            self._dispatch(ep)

    # ------------------------------------------------------------------ publishing
    def _publish_substep(self, radar: list[Any]) -> None:
        t = self.world.t_s
        for node in self.nodes:
            hb = node.api.streams
            hb_due = hb.next_due_s.get(_HB, math.inf) <= t + 1e-9 and \
                hb.intervals_s.get(_HB, math.inf) < math.inf
            node.publish(t)
            if hb_due:  # the latest HEARTBEAT, as sent (repeated while waiting, see below)
                self._last_heartbeat[node.system_id] = node.builder.heartbeat()
        self.stats.radar_measurements += len(radar)
        # each return leaves once its sensor latency has passed, stamped when it was taken
        waiting = self._radar_waiting + radar
        due = sorted((r for r in waiting if r.send_s <= t + 1e-9), key=lambda r: r.send_s)
        self._radar_waiting = [r for r in waiting if r.send_s > t + 1e-9]
        for sample in due:
            self.nodes[sample.vehicle_index].send_radar(sample.t_s, sample.measurement)

    def _publish_step_end(self) -> None:
        """Truth on the simulator channel and SWARMTRACK_SIM_STEP everywhere (step ended)."""
        w = self.world
        t = w.t_s
        us = int(round(t * 1e6))
        tt = w.target_truth_ned()
        if w.step % max(1, int(round(1.0 / w.dt_s))) == 0:
            self.sim_ep.send(M.MAVLink_heartbeat_message(
                M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0,
                M.MAV_STATE_ACTIVE, 3))
        self.sim_ep.send(M.MAVLink_swarmtrack_target_truth_message(
            us, 0, tt["x_m"], tt["y_m"], tt["z_m"], tt["vx_mps"], tt["vy_mps"],
            tt["yaw_rad"], tt["speed_mps"], tt["yaw_rate_radps"]))
        for v in w.vehicles:
            self.sim_ep.send(_uav_truth(v, us))
        for node in self.nodes:
            node.send_sim_step(w.step, t, w.dt_s, self.options.lockstep)
        self.sim_ep.send(sim_step(w.step, t, w.dt_s, self.options.lockstep))
        if self._truth_log is not None:
            self._truth_log.write(json.dumps(w.truth_record()) + "\n")
        self.stats.steps = w.step

    def _resend_step(self) -> None:
        """While waiting for an acknowledgement: HEARTBEAT, the state telemetry of ``t_k``
        (the fast streams enabled on each link, ODOMETRY among them) and SWARMTRACK_SIM_STEP
        again, so a station that missed the step (it opened its sockets late) has all it
        needs to run it. Only what was sent at ``t_k`` is repeated, as it was (the HEARTBEAT
        is the last one sent, not one showing a mode a command changed since), so a repeat
        adds nothing a station that heard the step knew. Radar is never repeated."""
        w = self.world
        t = w.t_s
        for node in self.nodes:
            if node.vehicle.is_down(t):  # rebooting: silent but for the simulator's step
                node.send_sim_step(w.step, t, w.dt_s, True)
                continue
            hb = self._last_heartbeat.get(node.system_id) or node.builder.heartbeat()
            for ep in node.links:
                ep.send(hb)
                for msg_id in FAST_STREAMS:
                    interval = ep.streams.intervals_s.get(msg_id, math.inf)
                    sent_at = ep.streams.next_due_s.get(msg_id, math.inf) - interval
                    if interval == math.inf or abs(sent_at - t) > 1e-6:
                        continue  # not sent at t_k: repeating it would add information
                    msg = node.build(msg_id, t)
                    if msg is not None:
                        ep.send(msg)
            node.send_sim_step(w.step, t, w.dt_s, True)
        self.sim_ep.send(sim_step(w.step, t, w.dt_s, True))

    def _advance_signing(self) -> None:
        # every step and every lockstep repeat: between advances the outgoing timestamp grows
        # by one 10 µs unit a frame, falls behind the wall clock, and jumps when it is
        # advanced or pulled up to the station's; frames sent just before a jump and
        # overtaken by one after it are then older than the station's replay window
        if self.options.signing is not None:
            for ep in self.endpoints:
                advance_to_wall_clock(ep.mav)

    def _maintain_signing(self) -> None:
        signing = self.options.signing
        if signing is None:
            return
        self._advance_signing()
        now = time.monotonic()
        if now - self._last_persist_wall < SIGNING_PERSIST_S:
            return
        self._last_persist_wall = now
        self._persist_signing()

    def _persist_signing(self) -> None:
        if self.options.signing is not None:
            self.options.signing.persist(max(ep.mav.signing.timestamp for ep in self.endpoints))

    # ------------------------------------------------------------------ loop
    def _wait_for_ack(self) -> None:
        self.gate.expect(self.world.step)
        timeout = self.options.lockstep_timeout_s
        start = time.monotonic()

        def period() -> float:
            return LOCKSTEP_REPEAT_S if self.gate.acks else LOCKSTEP_FIRST_REPEAT_S

        next_repeat = start + period()
        while not self.gate.ready and not self._stop.is_set():
            now = time.monotonic()
            if timeout > 0 and now - start >= timeout:
                self.stats.lockstep_timeouts += 1
                break
            if now >= next_repeat:
                self._advance_signing()  # the wait for a station's first ack lasts seconds
                self._resend_step()
                next_repeat = now + period()
            wait = next_repeat - now
            if timeout > 0:
                wait = min(wait, start + timeout - now)
            self._poll(wait)
        self.drain()
        self.stats.lockstep_acks = self.gate.acks

    def run(self) -> SimStats:
        """Run until the duration is reached or :meth:`stop` is called."""
        w = self.world
        o = self.options
        n_steps = math.inf if math.isinf(o.duration_s) else int(round(o.duration_s / w.dt_s))
        wall0 = time.monotonic()
        self.drain()
        self._publish_substep([])
        self._publish_step_end()
        sub_wall = w.physics_dt_s / o.speed if o.speed > 0 else 0.0
        sub_index = 0
        try:
            while w.step < n_steps and not self._stop.is_set():
                if o.lockstep:
                    self._wait_for_ack()
                w.begin_step()
                for _ in range(w.n_sub):
                    if not o.lockstep:
                        sub_index += 1
                        deadline = wall0 + sub_index * sub_wall
                        while True:
                            remaining = deadline - time.monotonic()
                            if remaining <= 0:
                                break
                            self._poll(remaining)
                        if remaining < -0.1:
                            self.stats.late_substeps += 1
                        self.drain()
                    radar = w.advance_substep()
                    if w.substep < w.n_sub:
                        self._publish_substep(radar)
                    else:
                        w.end_step()
                        self._publish_substep(radar)
                self._publish_step_end()
                self._maintain_signing()
        finally:
            self.stats.wall_s = time.monotonic() - wall0
            self._finish()
        return self.stats

    def link_stats(self) -> dict[str, dict[str, int]]:
        return {ep.name: asdict(ep.stats) for ep in self.endpoints}

    def _finish(self) -> None:
        self._persist_signing()
        if self._event_log is not None:
            self._event_log.close()
            self._event_log = None
        if self._truth_log is not None:
            self._truth_log.close()
            self._truth_log = None
        if self.options.out_dir is not None:
            summary = {"stats": asdict(self.stats), "links": self.link_stats()}
            (self.options.out_dir / "summary.json").write_text(json.dumps(summary, indent=1))

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        for ep in self.endpoints:
            try:
                self.selector.unregister(ep.sock)
            except (KeyError, ValueError):
                pass
            ep.close()
        self.endpoints = []
        self.selector.close()

    def start_thread(self) -> threading.Thread:
        """Run in a daemon thread (tests); :meth:`stop` then join it."""
        self._thread = threading.Thread(target=self.run, name="swarmtrack-sim", daemon=True)
        self._thread.start()
        return self._thread

    def __enter__(self) -> SimServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
        if self._thread is not None:
            self._thread.join(timeout=10)
        self.close()


def _uav_truth(v: Vehicle, time_usec: int) -> mavlink.MAVLink_message:
    p = enu_to_ned(v.state[:3])
    vel = enu_to_ned(v.true_velocity_enu())
    return M.MAVLink_swarmtrack_uav_truth_message(
        time_usec, v.system_id, float(p[0]), float(p[1]), float(p[2]), float(vel[0]),
        float(vel[1]), float(vel[2]), float(v.state[3]), float(yaw_enu_to_ned(v.state[4])),
        float(v.u_applied[0]), int(v.crashed))
