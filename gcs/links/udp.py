"""UDP transports on asyncio's DatagramProtocol: ``udpin`` (bind, reply) and ``udpout``.

Received datagrams go to a bounded queue; when the consumer falls behind, the oldest are
dropped and counted in ``dropped_datagrams`` (a ground station wants fresh telemetry).
"""

from __future__ import annotations

import asyncio
import contextlib

from gcs.links.errors import NoPeerError, TransportClosed
from gcs.links.transport import Address, Datagram, Transport

_CLOSED = Datagram(b"", ("", 0))


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, owner: UdpTransport) -> None:
        self._owner = owner

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self._owner._deliver(Datagram(bytes(data), (str(addr[0]), int(addr[1]))))

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable and similar: the peer is not there (yet); count, keep going.
        self._owner.send_errors += 1

    def connection_lost(self, exc: Exception | None) -> None:
        self._owner._deliver(_CLOSED)


class UdpTransport(Transport):
    """A UDP socket; ``remote`` set means udpout (always send there), else udpin."""

    def __init__(self, remote: Address | None, queue_size: int = 4096) -> None:
        self._remote = remote
        self._last_peer: Address | None = None
        self._queue: asyncio.Queue[Datagram] = asyncio.Queue(maxsize=queue_size)
        self._udp: asyncio.DatagramTransport | None = None
        self._closed = False
        self.dropped_datagrams = 0
        self.send_errors = 0

    @classmethod
    async def bind(cls, host: str, port: int, queue_size: int = 4096) -> UdpTransport:
        """``udpin``: bind ``host:port`` (port 0: ephemeral) and reply to whoever sends."""
        self = cls(remote=None, queue_size=queue_size)
        loop = asyncio.get_running_loop()
        self._udp, _ = await loop.create_datagram_endpoint(
            lambda: _Protocol(self), local_addr=(host, port)
        )
        return self

    @classmethod
    async def connect(cls, host: str, port: int, queue_size: int = 4096) -> UdpTransport:
        """``udpout``: send to ``host:port`` from an ephemeral local port."""
        self = cls(remote=(host, port), queue_size=queue_size)
        loop = asyncio.get_running_loop()
        self._udp, _ = await loop.create_datagram_endpoint(
            lambda: _Protocol(self), remote_addr=(host, port)
        )
        return self

    def _deliver(self, datagram: Datagram) -> None:
        if datagram is not _CLOSED:
            self._last_peer = datagram.peer
        while self._queue.full():
            self._queue.get_nowait()
            self.dropped_datagrams += 1
        self._queue.put_nowait(datagram)

    async def send(self, data: bytes, peer: Address | None = None) -> None:
        if self._closed or self._udp is None:
            raise TransportClosed("UDP transport is closed")
        if self._remote is not None:
            self._udp.sendto(data)
            return
        target = peer or self._last_peer
        if target is None:
            raise NoPeerError("udpin has received nothing yet, so it has no peer to reply to")
        self._udp.sendto(data, target)

    async def recv(self) -> Datagram:
        if self._closed and self._queue.empty():
            raise TransportClosed("UDP transport is closed")
        datagram = await self._queue.get()
        if datagram is _CLOSED:
            self._closed = True
            self._queue.put_nowait(_CLOSED)  # wake any other waiter too
            raise TransportClosed("UDP transport is closed")
        return datagram

    async def close(self) -> None:
        if self._udp is not None and not self._closed:
            self._udp.close()
        self._closed = True
        with contextlib.suppress(asyncio.QueueFull):
            self._queue.put_nowait(_CLOSED)

    @property
    def local_address(self) -> Address:
        if self._udp is None:
            raise TransportClosed("UDP transport was never opened")
        host, port = self._udp.get_extra_info("sockname")[:2]
        return (str(host), int(port))
