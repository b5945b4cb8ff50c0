"""The station's two clock policies: when a control step runs, and on which mission time.

- :class:`LockstepClock`: the emulators' world steps only when the station has acknowledged
  each vehicle's ``SWARMTRACK_SIM_STEP`` (the handshake of :mod:`vehicle_sim.world`); a step
  runs once every awaited vehicle has delivered its step, a vehicle that lags more than
  ``lag_timeout_s`` (wall) is no longer waited for (a ``vehicle_lagging`` event).
- :class:`RealtimeClock`: a step every ``dt_s`` of mission time, as the vehicles' data move
  the mission clock; it waits up to ``realtime_grace_s`` (wall) for every member's data of the
  tick, and counts the ticks it had to skip because a step ran late.

Both run until the mission's duration or :meth:`GroundStation.stop`, and set
``end_reason``; the step itself is :meth:`gcs.control_step.ControlStep.run`.
"""

from __future__ import annotations

import asyncio
import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from gcs.station import GroundStation


class LockstepClock:
    """Steps in lockstep with the emulators (see the module docstring)."""

    def __init__(self, station: GroundStation) -> None:
        self.st = station
        self.lagging: set[int] = set()
        self.acked: dict[int, int] = {}

    async def run(self) -> None:
        half = self.st.dt_s / 2
        while not self.st._stop.is_set():
            t_k = await self.next_step(half)
            if t_k is None:
                continue
            record = await self.st.control.run(t_k, wait_commands=True)
            try:
                # the world may compute the next step while this one is written to the store
                await self.ack_steps()
            finally:
                record()
            if self.st._ended(t_k):
                self.st.end_reason = "duration"
                return

    async def next_step(self, half: float) -> float | None:
        """Mission time of the next step once every awaited vehicle delivered it."""
        loop = asyncio.get_running_loop()
        first_ready: float | None = None
        while not self.st._stop.is_set():
            await self.ack_steps(only_covered=True)
            last = self.st.control.last_t
            ready, waiting = [], []
            for i, v in self.st.fusion.vehicles.items():
                if v.step_t_s is not None and (last is None or v.step_t_s > last + half):
                    ready.append(i)
                    self.lagging.discard(i)
                elif i not in self.lagging and v.step_t_s is not None:
                    waiting.append(i)
            if ready and not waiting:
                return max(self.st.fusion.vehicles[i].step_t_s or 0.0 for i in ready)
            if ready:
                first_ready = first_ready or loop.time()
                if loop.time() - first_ready >= self.st.config.lag_timeout_s:
                    for i in waiting:
                        self.lagging.add(i)
                        self.st.event(None, "vehicle_lagging", {"system_id": i + 1})
                    continue
                await self.st._wait_tick(self.st.config.lag_timeout_s)
            else:
                await self.st._wait_tick(1.0)
        return None

    async def ack_steps(self, only_covered: bool = False) -> None:
        """SWARMTRACK_SIM_STEP_ACK{step, system id} on each vehicle's link for its last step
        (``only_covered``: just the steps at or before the last processed time)."""
        last = self.st.control.last_t
        for i, v in self.st.fusion.vehicles.items():
            if v.step is None or self.acked.get(i) == v.step or i not in self.st.links:
                continue
            if only_covered and (last is None or v.step_t_s is None
                                 or v.step_t_s > last + self.st.dt_s / 2):
                continue
            link = self.st.links[i]
            uav = link.vehicles.get(i + 1)
            if uav is None:
                continue
            await uav.send(link.codec.factory.swarmtrack_sim_step_ack_encode(v.step, i + 1))
            self.acked[i] = v.step


class RealtimeClock:
    """Steps on the mission clock in real time (see the module docstring)."""

    def __init__(self, station: GroundStation) -> None:
        self.st = station

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        next_tick: float | None = None
        while not self.st._stop.is_set():
            now = self.st.fusion.now_s
            if now is None:
                await self.st._wait_tick(1.0)
                continue
            if next_tick is None:
                next_tick = math.ceil(now / self.st.dt_s - 1e-6) * self.st.dt_s
            if now + 1e-6 < next_tick:
                await self.st._wait_tick(1.0)
                continue
            grace_end = loop.time() + self.st.config.realtime_grace_s
            while loop.time() < grace_end and not self.all_posed(next_tick):
                await self.st._wait_tick(max(0.0, grace_end - loop.time()))
            now = self.st.fusion.now_s or next_tick
            t_k = round(math.floor(now / self.st.dt_s + 1e-6) * self.st.dt_s, 6)
            self.st.skipped_ticks += max(0, int(round((t_k - next_tick) / self.st.dt_s)))
            (await self.st.control.run(t_k, wait_commands=False))()
            next_tick = t_k + self.st.dt_s
            if self.st._ended(t_k):
                self.st.end_reason = "duration"
                return

    def all_posed(self, t_s: float) -> bool:
        """Every member's data of ``t_s`` is in: its SWARMTRACK_SIM_STEP of ``t_s`` (sent after
        the step's telemetry and radar) if it sends them, else its pose of ``t_s``."""
        for i in self.st.fusion.members(t_s):
            v = self.st.fusion.vehicles[i]
            if v.step_t_s is not None:
                if v.step_t_s < t_s - 1e-6:
                    return False
            elif not v.poses or v.poses[-1].t_s < t_s - 1e-6:
                return False
        return True
