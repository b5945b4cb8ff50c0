"""The exceptions of the ground station's MAVLink links, as one drawn tree.

::

    LinkError                      every error raised by gcs.links
    ├── LinkUrlError               a connection URL that cannot be used (scheme, host, port)
    ├── TransportError             the byte transport failed
    │   ├── TransportClosed        send/receive on a closed transport, or the peer hung up
    │   └── NoPeerError            udpin has not heard from anyone yet, so it cannot reply
    ├── VehicleNotFound            no HEARTBEAT from the wanted system within the timeout
    ├── CommandError               a COMMAND_LONG did not succeed (carries vehicle, command, params)
    │   ├── CommandDenied          the vehicle answered with a MAV_RESULT other than ACCEPTED
    │   └── CommandTimeout         no matching COMMAND_ACK after every retry
    └── BoundaryError              a message whose frame the NED→ENU boundary does not handle

Every error carries what failed and with which arguments, so a log line is enough to act on.
"""

from __future__ import annotations


class LinkError(Exception):
    """Base of every error raised by :mod:`gcs.links`."""


class LinkUrlError(LinkError, ValueError):
    """A connection URL that cannot be used; ``url`` is the offending text."""

    def __init__(self, url: str, reason: str) -> None:
        super().__init__(f"bad MAVLink URL {url!r}: {reason}")
        self.url = url
        self.reason = reason


class TransportError(LinkError):
    """The byte transport underneath a link failed."""


class TransportClosed(TransportError):
    """The transport is closed (locally, or the TCP peer hung up)."""


class NoPeerError(TransportError):
    """A ``udpin`` transport was asked to reply before any datagram arrived."""


class VehicleNotFound(LinkError):
    """No HEARTBEAT from ``system_id`` within ``timeout_s``."""

    def __init__(self, system_id: int | None, timeout_s: float) -> None:
        who = "any vehicle" if system_id is None else f"system {system_id}"
        super().__init__(f"no HEARTBEAT from {who} within {timeout_s:g} s")
        self.system_id = system_id
        self.timeout_s = timeout_s


class CommandError(LinkError):
    """A COMMAND_LONG to ``system_id``/``component_id`` did not succeed."""

    def __init__(
        self, message: str, *, system_id: int, component_id: int, command: int,
        params: tuple[float, ...],
    ) -> None:
        super().__init__(
            f"{message} (command {command} to {system_id}/{component_id}, params {params})"
        )
        self.system_id = system_id
        self.component_id = component_id
        self.command = command
        self.params = params


class CommandDenied(CommandError):
    """The vehicle answered with ``result`` (a MAV_RESULT other than ACCEPTED/IN_PROGRESS)."""

    def __init__(
        self, *, result: int, result_name: str, system_id: int, component_id: int,
        command: int, params: tuple[float, ...],
    ) -> None:
        super().__init__(
            f"command refused with {result_name} ({result})", system_id=system_id,
            component_id=component_id, command=command, params=params,
        )
        self.result = result
        self.result_name = result_name


class CommandTimeout(CommandError):
    """No matching COMMAND_ACK after ``attempts`` sends of ``timeout_s`` each."""

    def __init__(
        self, *, attempts: int, timeout_s: float, system_id: int, component_id: int,
        command: int, params: tuple[float, ...],
    ) -> None:
        super().__init__(
            f"no COMMAND_ACK after {attempts} attempts of {timeout_s:g} s",
            system_id=system_id, component_id=component_id, command=command, params=params,
        )
        self.attempts = attempts
        self.timeout_s = timeout_s


class BoundaryError(LinkError):
    """A message the NED→ENU boundary cannot convert (``what`` names the field/frame)."""
