"""In-memory transports for unit tests, in the manner of httpx's ``MockTransport(handler)``.

- :class:`MockTransport` records what is sent (``sent``) and hands every send to an optional
  ``handler(Datagram) -> Iterable[Datagram]`` whose answers are queued for ``recv``; tests can
  also ``inject`` datagrams from any address (a second vehicle, garbage, a spoofer).
- :func:`fake_pair` gives two connected endpoints (a GCS side and a vehicle side).

``Datagram.peer`` on a ``send`` to the handler is the destination; on ``recv`` it is the sender.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Iterable

from gcs.links.errors import NoPeerError, TransportClosed
from gcs.links.transport import Address, Datagram, Transport

Handler = Callable[[Datagram], Iterable[Datagram] | None]


class MockTransport(Transport):
    """A transport with no socket: sends go to ``handler``, replies and injections to ``recv``."""

    def __init__(self, handler: Handler | None = None,
                 local_address: Address = ("127.0.0.1", 14550),
                 default_peer: Address | None = None) -> None:
        self._handler = handler
        self._local = local_address
        self._default_peer = default_peer
        self._last_peer: Address | None = None
        self._queue: asyncio.Queue[Datagram | None] = asyncio.Queue()
        self._closed = False
        self.sent: list[Datagram] = []

    def inject(self, data: bytes, peer: Address) -> None:
        """Make ``data`` arrive as if sent by ``peer``."""
        if not self._closed:
            self._queue.put_nowait(Datagram(bytes(data), peer))

    async def send(self, data: bytes, peer: Address | None = None) -> None:
        if self._closed:
            raise TransportClosed("mock transport is closed")
        target = peer or self._default_peer or self._last_peer
        if target is None:
            raise NoPeerError("mock transport has no peer to send to yet")
        datagram = Datagram(bytes(data), target)
        self.sent.append(datagram)
        if self._handler is not None:
            for reply in self._handler(datagram) or ():
                self.inject(reply.data, reply.peer)

    async def recv(self) -> Datagram:
        if self._closed:
            raise TransportClosed("mock transport is closed")
        datagram = await self._queue.get()
        if datagram is None:
            raise TransportClosed("mock transport is closed")
        self._last_peer = datagram.peer
        return datagram

    async def close(self) -> None:
        self._closed = True
        self._queue.put_nowait(None)

    @property
    def local_address(self) -> Address:
        return self._local


def fake_pair(a_address: Address = ("10.0.0.1", 14550),
              b_address: Address = ("10.0.0.2", 14580)) -> tuple[MockTransport, MockTransport]:
    """Two connected in-memory endpoints: what ``a`` sends, ``b`` receives from ``a_address``."""
    a = MockTransport(local_address=a_address, default_peer=b_address)
    b = MockTransport(local_address=b_address, default_peer=a_address)

    def a_to_b(d: Datagram) -> None:
        b.inject(d.data, a_address)

    def b_to_a(d: Datagram) -> None:
        a.inject(d.data, b_address)

    a._handler = a_to_b
    b._handler = b_to_a
    return a, b
