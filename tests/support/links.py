"""A scriptable fake vehicle for the gcs.links tests (no tests of its own).

It speaks through a :class:`MockTransport` handler: every packet the GCS sends is decoded and
answered according to the knobs (drop the first N commands, deny, stay silent, IN_PROGRESS).
"""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import common as dialect

from gcs.links.codec import MavCodec, SigningConfig
from gcs.links.fake import MockTransport
from gcs.links.transport import Address, Datagram

VEHICLE_ADDRESS: Address = ("10.0.0.2", 14580)
KEY = bytes(range(32))


class FakeVehicle:
    """A vehicle at ``address`` with ``system_id``; answers COMMAND_LONG and TIMESYNC."""

    def __init__(self, system_id: int = 1, component_id: int = 1,
                 address: Address = VEHICLE_ADDRESS, *, drop_first: int = 0,
                 result: int = dialect.MAV_RESULT_ACCEPTED, silent: bool = False,
                 in_progress_first: bool = False, signing: SigningConfig | None = None) -> None:
        self.codec = MavCodec(dialect, system_id=system_id, component_id=component_id,
                              signing=signing)
        self.address = address
        self.drop_first = drop_first
        self.result = result
        self.silent = silent
        self.in_progress_first = in_progress_first
        self.received: list[Any] = []
        self.commands: list[Any] = []

    def packet(self, msg: Any) -> bytes:
        return self.codec.pack(msg)

    def heartbeat(self, custom_mode: int = 0, base_mode: int = 0) -> bytes:
        return self.packet(self.codec.factory.heartbeat_encode(
            dialect.MAV_TYPE_FIXED_WING, dialect.MAV_AUTOPILOT_PX4, base_mode, custom_mode,
            dialect.MAV_STATE_ACTIVE))

    def handler(self, datagram: Datagram) -> list[Datagram]:
        if datagram.peer != self.address:
            return []
        out: list[Datagram] = []
        for msg in self.codec.unpack(datagram.data, ("gcs", 0)):
            self.received.append(msg)
            name = msg.get_type()
            if name == "COMMAND_LONG":
                self.commands.append(msg)
                if self.silent or len(self.commands) <= self.drop_first:
                    continue
                f = self.codec.factory
                if self.in_progress_first:
                    out.append(self._dg(f.command_ack_encode(
                        msg.command, dialect.MAV_RESULT_IN_PROGRESS, 50, 0,
                        msg.get_srcSystem(), msg.get_srcComponent())))
                out.append(self._dg(f.command_ack_encode(
                    msg.command, self.result, 100, 0, msg.get_srcSystem(),
                    msg.get_srcComponent())))
            elif name == "TIMESYNC" and msg.tc1 == 0:
                out.append(self._dg(self.codec.factory.timesync_encode(123456789, msg.ts1)))
        return out

    def _dg(self, msg: Any) -> Datagram:
        return Datagram(self.packet(msg), self.address)


def attach(vehicle: FakeVehicle) -> MockTransport:
    """A GCS-side mock transport whose sends reach ``vehicle``."""
    return MockTransport(handler=vehicle.handler, default_peer=vehicle.address)


class FakeClock:
    """A clock the test moves by hand."""

    def __init__(self, t_s: float = 100.0) -> None:
        self.t_s = t_s

    def __call__(self) -> float:
        return self.t_s
