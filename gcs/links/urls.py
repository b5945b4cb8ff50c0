"""Connection URLs in MAVLink's usual form, parsed by one function.

Accepted (``//`` optional, as pymavlink writes ``udpin:host:port`` and MAVSDK ``udpin://``):

- ``udpin://0.0.0.0:14540`` — bind there; reply to each peer that has sent to us.
  Port 0 binds an ephemeral port (tests).
- ``udpout://127.0.0.1:14580`` — send to that address from an ephemeral local port.
- ``tcp://host:port`` — TCP client.

IPv6 hosts go in brackets: ``udpin://[::1]:14540``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

from gcs.links.errors import LinkUrlError

Scheme = Literal["udpin", "udpout", "tcp"]

_SCHEMES: dict[str, Scheme] = {"udpin": "udpin", "udpout": "udpout", "tcp": "tcp"}
_HOST_PORT = re.compile(r"^(?:\[(?P<v6>[0-9A-Fa-f:.]+)\]|(?P<host>[^:\[\]/\s]+)):(?P<port>[^:]*)$")


@dataclass(frozen=True)
class LinkUrl:
    """A parsed connection URL: ``scheme``, ``host`` and ``port``."""

    scheme: Scheme
    host: str
    port: int

    def __str__(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.scheme}://{host}:{self.port}"


def parse_link_url(url: str) -> LinkUrl:
    """Parse ``udpin://h:p``, ``udpout://h:p`` or ``tcp://h:p``; raise :class:`LinkUrlError`."""
    if not isinstance(url, str) or not url.strip():
        raise LinkUrlError(str(url), "empty URL; expected e.g. 'udpin://0.0.0.0:14540'")
    text = url.strip()
    scheme_text, sep, rest = text.partition(":")
    if not sep:
        raise LinkUrlError(url, "no scheme; expected udpin://, udpout:// or tcp://")
    scheme = _SCHEMES.get(scheme_text.lower())
    if scheme is None:
        raise LinkUrlError(
            url, f"unknown scheme {scheme_text!r}; expected one of {sorted(_SCHEMES)}"
        )
    if rest.startswith("//"):
        rest = rest[2:]
    match = _HOST_PORT.match(rest)
    if match is None:
        raise LinkUrlError(url, "expected host:port after the scheme")
    host = match.group("v6") or match.group("host")
    port_text = match.group("port")
    if not port_text.isdigit():
        raise LinkUrlError(url, f"port {port_text!r} is not a number")
    port = int(port_text)
    low = 0 if scheme == "udpin" else 1
    if not low <= port <= 65535:
        raise LinkUrlError(url, f"port {port} outside {low}..65535")
    return LinkUrl(scheme=scheme, host=host, port=port)
