"""The one transport interface under a MAVLink link: send bytes to a peer, receive datagrams.

A transport knows nothing about MAVLink. ``recv`` returns what arrived and from whom;
``send`` writes bytes to a peer (``None`` = the transport's default peer: the udpout target,
the TCP server, or for udpin the last address heard from). ``is_stream`` tells the protocol
layer whether frames may span reads (TCP) or every read is a whole datagram (UDP).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

Address = tuple[str, int]


@dataclass(frozen=True)
class Datagram:
    """Bytes received on a transport, with the sender's ``peer`` address."""

    data: bytes
    peer: Address


class Transport(abc.ABC):
    """Send bytes to a peer and receive datagrams; implementations: UDP, TCP, in-memory."""

    is_stream: bool = False

    @abc.abstractmethod
    async def send(self, data: bytes, peer: Address | None = None) -> None:
        """Send ``data`` to ``peer`` (``None``: the default peer)."""

    @abc.abstractmethod
    async def recv(self) -> Datagram:
        """Wait for the next datagram; raise ``TransportClosed`` once closed."""

    @abc.abstractmethod
    async def close(self) -> None:
        """Release the socket; pending and later ``recv`` calls raise ``TransportClosed``."""

    @property
    @abc.abstractmethod
    def local_address(self) -> Address:
        """The bound local address (after binding an ephemeral port, the real port)."""
