"""One discovered vehicle on a link: its commands, setpoints, telemetry and health (in NED).

Everything sent carries this vehicle's own target ids. Commands are COMMAND_LONG with retries:
each attempt waits ``timeout_s`` for a COMMAND_ACK from this system that names the same
command (and, when the ACK fills them, our system/component as target); a retry repeats the
command with ``confirmation`` incremented, as the MAVLink command protocol asks.
MAV_RESULT_IN_PROGRESS keeps waiting without resending. Timeouts run on the event loop's
monotonic clock; every *figure* (heartbeat age, RTT) uses the ``clock`` the link was given.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass
from typing import Any

from gcs.links.codec import MavCodec
from gcs.links.errors import CommandDenied, CommandTimeout
from gcs.links.health import LinkHealth, SequenceTracker, TimesyncRtt
from gcs.links.telemetry import Subscribers, Subscription, Telemetry
from gcs.links.transport import Address
from swarmlink.px4 import ARM_FORCE_MAGIC, VELOCITY_YAW_RATE_TYPE_MASK

SendFn = Callable[[Any, Address], Awaitable[None]]

MAV_RESULT_ACCEPTED = 0
MAV_RESULT_IN_PROGRESS = 5


@dataclass(frozen=True)
class CommandAck:
    """An accepted command: which, with what result, after how many sends."""

    command: int
    result: int
    result_name: str
    attempts: int
    progress: int = 0


class VehicleLink:
    """A vehicle (system id) heard on a link at ``address``; created by :class:`GcsLink`."""

    def __init__(
        self, *, system_id: int, component_id: int, address: Address, codec: MavCodec,
        send: SendFn, clock: Callable[[], float], command_timeout_s: float = 0.5,
        command_retries: int = 3,
    ) -> None:
        self.system_id = system_id
        self.component_id = component_id
        self.address = address
        self.command_timeout_s = command_timeout_s
        self.command_retries = command_retries
        self.telemetry = Telemetry()
        self.sequences = SequenceTracker()
        self.timesync = TimesyncRtt()
        self.conflicts = 0
        self._codec = codec
        self._send = send
        self._clock = clock
        self._t0_s = clock()
        self._last_heartbeat_s: float | None = None
        self.last_heard_wall_s = 0.0  # any accepted message, by the link's wall clock
        self._subscribers = Subscribers()
        self._pending: dict[int, asyncio.Queue[Any]] = {}
        self._command_locks: dict[int, asyncio.Lock] = {}

    # -- incoming ---------------------------------------------------------------------------
    def handle(self, msg: Any, t_s: float) -> list[Any]:
        """Account one accepted message from this vehicle; returns replies to send."""
        self.sequences.observe(msg.get_srcSystem(), msg.get_srcComponent(), msg.get_seq())
        name = msg.get_type()
        replies: list[Any] = []
        if name == "HEARTBEAT" and msg.get_srcComponent() == self.component_id:
            self._last_heartbeat_s = t_s
        elif name == "COMMAND_ACK":
            self._on_ack(msg)
        elif name == "TIMESYNC":
            now_ns = int(t_s * 1e9)
            if msg.tc1 == 0:  # the vehicle asks: answer with our clock
                replies.append(self._codec.factory.timesync_encode(now_ns, msg.ts1))
            else:
                self.timesync.response(int(msg.ts1), now_ns)
        self.telemetry.update(msg, t_s)
        self._subscribers.publish(msg)
        return replies

    def _on_ack(self, ack: Any) -> None:
        target_system = getattr(ack, "target_system", 0)
        target_component = getattr(ack, "target_component", 0)
        if target_system not in (0, self._codec.system_id):
            return
        if target_component not in (0, self._codec.component_id):
            return
        queue = self._pending.get(int(ack.command))
        if queue is not None:
            queue.put_nowait(ack)

    # -- commands ---------------------------------------------------------------------------
    async def command_long(
        self, command: int, *params: float, timeout_s: float | None = None,
        retries: int | None = None, component_id: int | None = None,
    ) -> CommandAck:
        """Send COMMAND_LONG ``command`` with up to 7 ``params``; wait for its ACK.

        Raises :class:`CommandDenied` (with the MAV_RESULT) or :class:`CommandTimeout`.
        """
        if len(params) > 7:
            raise ValueError(f"COMMAND_LONG takes at most 7 params, got {len(params)}")
        p = tuple(float(x) for x in params) + (0.0,) * (7 - len(params))
        timeout = self.command_timeout_s if timeout_s is None else timeout_s
        attempts = 1 + (self.command_retries if retries is None else retries)
        target_comp = self.component_id if component_id is None else component_id
        lock = self._command_locks.setdefault(command, asyncio.Lock())
        async with lock:
            queue: asyncio.Queue[Any] = asyncio.Queue()
            self._pending[command] = queue
            try:
                for attempt in range(attempts):
                    msg = self._codec.factory.command_long_encode(
                        self.system_id, target_comp, command, min(attempt, 255), *p
                    )
                    await self._send(msg, self.address)
                    ack = await self._await_final_ack(queue, timeout)
                    if ack is None:
                        continue
                    result = int(ack.result)
                    if result == MAV_RESULT_ACCEPTED:
                        return CommandAck(command, result, self._result_name(result),
                                          attempt + 1, int(getattr(ack, "progress", 0)))
                    raise CommandDenied(
                        result=result, result_name=self._result_name(result),
                        system_id=self.system_id, component_id=target_comp, command=command,
                        params=p,
                    )
            finally:
                self._pending.pop(command, None)
        raise CommandTimeout(attempts=attempts, timeout_s=timeout, system_id=self.system_id,
                             component_id=target_comp, command=command, params=p)

    @staticmethod
    async def _await_final_ack(queue: asyncio.Queue[Any], timeout_s: float) -> Any | None:
        """The next ACK that is not IN_PROGRESS; each IN_PROGRESS restarts the wait."""
        while True:
            try:
                ack = await asyncio.wait_for(queue.get(), timeout_s)
            except TimeoutError:
                return None
            if int(ack.result) != MAV_RESULT_IN_PROGRESS:
                return ack

    def _result_name(self, result: int) -> str:
        entry = self._codec.dialect.enums.get("MAV_RESULT", {}).get(result)
        return entry.name if entry is not None else f"MAV_RESULT({result})"

    async def arm(self, force: bool = False, **kw: Any) -> CommandAck:
        """MAV_CMD_COMPONENT_ARM_DISARM with param1 = 1 (param2 = ARM_FORCE_MAGIC forces)."""
        return await self.command_long(
            self._codec.dialect.MAV_CMD_COMPONENT_ARM_DISARM, 1.0,
            ARM_FORCE_MAGIC if force else 0.0, **kw)

    async def disarm(self, force: bool = False, **kw: Any) -> CommandAck:
        """MAV_CMD_COMPONENT_ARM_DISARM with param1 = 0."""
        return await self.command_long(
            self._codec.dialect.MAV_CMD_COMPONENT_ARM_DISARM, 0.0,
            ARM_FORCE_MAGIC if force else 0.0, **kw)

    async def set_px4_mode(self, main: int, sub: int = 0, **kw: Any) -> CommandAck:
        """MAV_CMD_DO_SET_MODE(custom mode enabled, main, sub); HEARTBEAT then reports
        ``custom_mode = main << 16 | sub << 24``."""
        d = self._codec.dialect
        return await self.command_long(
            d.MAV_CMD_DO_SET_MODE, float(d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main),
            float(sub), **kw)

    async def request_message_interval(self, message: int | str, rate_hz: float,
                                       **kw: Any) -> CommandAck:
        """MAV_CMD_SET_MESSAGE_INTERVAL for ``message`` (id or name) at ``rate_hz``
        (``rate_hz <= 0`` stops the stream)."""
        d = self._codec.dialect
        msg_id = message if isinstance(message, int) else getattr(d, f"MAVLINK_MSG_ID_{message}")
        interval_us = -1.0 if rate_hz <= 0 else 1e6 / rate_hz
        return await self.command_long(d.MAV_CMD_SET_MESSAGE_INTERVAL, float(msg_id),
                                       interval_us, **kw)

    # -- streams out ------------------------------------------------------------------------
    async def send_velocity_ned(self, vn_mps: float, ve_mps: float, vd_mps: float,
                                yaw_rate_rad_s: float) -> None:
        """SET_POSITION_TARGET_LOCAL_NED: velocity (NED, m/s) and yaw rate (rad/s, NED sense)."""
        d = self._codec.dialect
        time_boot_ms = int((self._clock() - self._t0_s) * 1000.0) % (1 << 32)
        msg = self._codec.factory.set_position_target_local_ned_encode(
            time_boot_ms, self.system_id, self.component_id, d.MAV_FRAME_LOCAL_NED,
            VELOCITY_YAW_RATE_TYPE_MASK, 0.0, 0.0, 0.0, float(vn_mps), float(ve_mps),
            float(vd_mps), 0.0, 0.0, 0.0, 0.0, float(yaw_rate_rad_s))
        await self._send(msg, self.address)

    async def send(self, msg: Any) -> None:
        """Send any message built with ``link.codec.factory`` to this vehicle's address."""
        await self._send(msg, self.address)

    async def send_timesync(self) -> None:
        """TIMESYNC request (tc1 = 0, ts1 = now in ns by the link's clock)."""
        ts1 = self.timesync.request(int(self._clock() * 1e9))
        await self._send(self._codec.factory.timesync_encode(0, ts1), self.address)

    # -- streams in -------------------------------------------------------------------------
    def subscribe(self, *msg_types: str, maxsize: int = 256) -> Subscription:
        """A :class:`Subscription` to this vehicle's messages of ``msg_types`` (all if none)."""
        return self._subscribers.subscribe(*msg_types, maxsize=maxsize)

    async def messages(self, *msg_types: str, maxsize: int = 256) -> AsyncIterator[Any]:
        """Async generator over this vehicle's messages; unsubscribes when closed.

        Like any async generator it subscribes on its first ``__anext__``; to be sure of every
        message from a given moment on, take :meth:`subscribe` then and iterate that."""
        sub = self.subscribe(*msg_types, maxsize=maxsize)
        try:
            async for msg in sub:
                yield msg
        finally:
            sub.close()

    def close(self) -> None:
        """End every subscription (the link is closing)."""
        self._subscribers.close_all()

    # -- health -----------------------------------------------------------------------------
    @property
    def heartbeat_age_s(self) -> float | None:
        """Seconds since this vehicle's last HEARTBEAT by the link's clock; None before any."""
        if self._last_heartbeat_s is None:
            return None
        return self._clock() - self._last_heartbeat_s

    def health(self) -> LinkHealth:
        """This vehicle's link figures now."""
        seq = self.sequences.totals(self.system_id)
        rejected = self._codec.rejections()
        return LinkHealth(
            t_s=self._clock(), heartbeat_age_s=self.heartbeat_age_s,
            packets_received=seq.received, packets_lost=seq.lost,
            loss_fraction=seq.loss_fraction, duplicates=seq.duplicates,
            rtt_s=self.timesync.rtt_s, rtt_smoothed_s=self.timesync.rtt_smoothed_s,
            rejected_frames=rejected.total + self.conflicts, conflicts=self.conflicts,
            rejected_by_reason=(*rejected.by_reason().items(), ("conflict", self.conflicts)),
        )
