"""TCP client transport (``tcp://host:port``): a byte stream, so ``is_stream`` is True."""

from __future__ import annotations

import asyncio
import contextlib

from gcs.links.errors import TransportClosed
from gcs.links.transport import Address, Datagram, Transport


class TcpTransport(Transport):
    """A TCP connection to one server; every read becomes a :class:`Datagram` from it."""

    is_stream = True

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                 peer: Address) -> None:
        self._reader = reader
        self._writer = writer
        self._peer = peer
        self._closed = False

    @classmethod
    async def connect(cls, host: str, port: int, timeout_s: float = 5.0) -> TcpTransport:
        """Open the connection, waiting at most ``timeout_s``."""
        try:
            reader, writer = await asyncio.wait_for(
                asyncio.open_connection(host, port), timeout_s
            )
        except (OSError, TimeoutError) as exc:
            raise TransportClosed(f"cannot connect to tcp://{host}:{port}: {exc}") from exc
        return cls(reader, writer, (host, port))

    async def send(self, data: bytes, peer: Address | None = None) -> None:
        if self._closed:
            raise TransportClosed("TCP transport is closed")
        try:
            self._writer.write(data)
            await self._writer.drain()
        except (ConnectionError, OSError) as exc:
            self._closed = True
            raise TransportClosed(f"TCP peer {self._peer} hung up: {exc}") from exc

    async def recv(self) -> Datagram:
        if self._closed:
            raise TransportClosed("TCP transport is closed")
        try:
            data = await self._reader.read(65536)
        except (ConnectionError, OSError) as exc:
            data = b""
            self._closed = True
            raise TransportClosed(f"TCP peer {self._peer} hung up: {exc}") from exc
        if not data:
            self._closed = True
            raise TransportClosed(f"TCP peer {self._peer} closed the connection")
        return Datagram(data, self._peer)

    async def close(self) -> None:
        if not self._writer.is_closing():
            self._writer.close()
            with contextlib.suppress(ConnectionError, OSError):
                await self._writer.wait_closed()
        self._closed = True

    @property
    def local_address(self) -> Address:
        host, port = self._writer.get_extra_info("sockname")[:2]
        return (str(host), int(port))
