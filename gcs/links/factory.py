"""Open a :class:`~gcs.links.transport.Transport` from a connection URL (pymavlink's idea)."""

from __future__ import annotations

from gcs.links.tcp import TcpTransport
from gcs.links.transport import Transport
from gcs.links.udp import UdpTransport
from gcs.links.urls import LinkUrl, parse_link_url


async def open_transport(url: str | LinkUrl, connect_timeout_s: float = 5.0) -> Transport:
    """``udpin://h:p`` binds, ``udpout://h:p`` targets, ``tcp://h:p`` connects."""
    parsed = url if isinstance(url, LinkUrl) else parse_link_url(url)
    if parsed.scheme == "udpin":
        return await UdpTransport.bind(parsed.host, parsed.port)
    if parsed.scheme == "udpout":
        return await UdpTransport.connect(parsed.host, parsed.port)
    return await TcpTransport.connect(parsed.host, parsed.port, timeout_s=connect_timeout_s)
