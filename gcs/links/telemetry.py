"""Latest decoded telemetry per vehicle, and subscriptions that stream messages to the loop.

:class:`Telemetry` keeps the last message of every type (ODOMETRY, LOCAL_POSITION_NED,
ATTITUDE, HEARTBEAT, the radar message, …) with the clock time it arrived.
:class:`Subscription` is a bounded queue of the message types asked for; iterate it with
``async for`` and close it (or use ``async with``). When the consumer falls behind, the
oldest messages are dropped and counted in ``dropped``: the loop wants fresh data.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Iterable
from types import TracebackType
from typing import Any

from swarmlink.px4 import px4_mode_from_custom

MAV_MODE_FLAG_SAFETY_ARMED = 128


class Telemetry:
    """The last message of each type from one vehicle, and when (clock seconds) it came."""

    def __init__(self) -> None:
        self._latest: dict[str, Any] = {}
        self._t_s: dict[str, float] = {}

    def update(self, msg: Any, t_s: float) -> None:
        """Keep ``msg`` as the latest of its type, received at ``t_s``."""
        name = msg.get_type()
        self._latest[name] = msg
        self._t_s[name] = t_s

    def get(self, msg_type: str) -> Any | None:
        """The latest message of ``msg_type`` (e.g. ``"ODOMETRY"``), or None."""
        return self._latest.get(msg_type)

    def received_at_s(self, msg_type: str) -> float | None:
        """Clock time the latest ``msg_type`` arrived, or None."""
        return self._t_s.get(msg_type)

    @property
    def types(self) -> list[str]:
        """Message types seen so far."""
        return sorted(self._latest)

    @property
    def heartbeat(self) -> Any | None:
        return self._latest.get("HEARTBEAT")

    @property
    def odometry(self) -> Any | None:
        return self._latest.get("ODOMETRY")

    @property
    def local_position_ned(self) -> Any | None:
        return self._latest.get("LOCAL_POSITION_NED")

    @property
    def attitude(self) -> Any | None:
        return self._latest.get("ATTITUDE")

    @property
    def armed(self) -> bool | None:
        """Armed flag from the last HEARTBEAT's ``base_mode``, None before any."""
        hb = self.heartbeat
        return None if hb is None else bool(hb.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def custom_mode(self) -> int | None:
        hb = self.heartbeat
        return None if hb is None else int(hb.custom_mode)

    @property
    def px4_mode(self) -> tuple[int, int] | None:
        """``(main, sub)`` PX4 mode from the last HEARTBEAT, None before any."""
        mode = self.custom_mode
        return None if mode is None else px4_mode_from_custom(mode)


class Subscription:
    """A stream of messages of the given types (all types if none are given)."""

    def __init__(self, msg_types: Iterable[str], maxsize: int,
                 on_close: Callable[[Subscription], None]) -> None:
        self.msg_types = frozenset(msg_types)
        self._queue: asyncio.Queue[Any] = asyncio.Queue(maxsize=maxsize)
        self._on_close = on_close
        self.closed = False
        self.dropped = 0

    def offer(self, msg: Any) -> None:
        """Queue ``msg`` if its type is wanted (dropping the oldest when full)."""
        if self.closed or (self.msg_types and msg.get_type() not in self.msg_types):
            return
        while self._queue.full():
            self._queue.get_nowait()
            self.dropped += 1
        self._queue.put_nowait(msg)

    async def get(self, timeout_s: float | None = None) -> Any:
        """The next message; raises ``TimeoutError`` after ``timeout_s``, or
        ``StopAsyncIteration`` once closed."""
        if self.closed and self._queue.empty():
            raise StopAsyncIteration
        msg = await asyncio.wait_for(self._queue.get(), timeout_s)
        if msg is None:
            raise StopAsyncIteration
        return msg

    def close(self) -> None:
        """Stop receiving; a waiting ``get`` ends."""
        if self.closed:
            return
        self.closed = True
        self._on_close(self)
        while self._queue.full():
            self._queue.get_nowait()
        self._queue.put_nowait(None)

    def __aiter__(self) -> Subscription:
        return self

    async def __anext__(self) -> Any:
        return await self.get()

    async def __aenter__(self) -> Subscription:
        return self

    async def __aexit__(self, exc_type: type[BaseException] | None,
                        exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()


class Subscribers:
    """The set of open subscriptions of one source (a vehicle or a whole link)."""

    def __init__(self) -> None:
        self._subs: list[Subscription] = []

    def subscribe(self, *msg_types: str, maxsize: int = 256) -> Subscription:
        sub = Subscription(msg_types, maxsize, self._subs.remove)
        self._subs.append(sub)
        return sub

    def publish(self, msg: Any) -> None:
        for sub in list(self._subs):
            sub.offer(msg)

    def close_all(self) -> None:
        for sub in list(self._subs):
            sub.close()

    def __len__(self) -> int:
        return len(self._subs)
