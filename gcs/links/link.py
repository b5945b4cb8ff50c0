"""One MAVLink link of the ground station: a transport, a codec, and the vehicles on it.

:class:`GcsLink` receives datagrams, decodes them (:mod:`gcs.links.codec`), discovers vehicles
by HEARTBEAT and routes each message to its :class:`~gcs.links.vehicle.VehicleLink`. It sends
the GCS's own HEARTBEAT (and, if asked, TIMESYNC requests) periodically, and hands every packet
in both directions to the packet sinks (e.g. a tlog writer).

Discovery and conflicts: the first HEARTBEAT from a non-GCS system binds that system id to the
sender's address. Then it is a *conflict* — counted in :attr:`conflicts`, the message dropped —
when a message claims a known system id from another address (``address``), when a vehicle
outside ``expected_systems`` announces itself (``unexpected_system``), or when someone uses the
GCS's own system id (``own_system_id``). Messages from systems not yet discovered are counted in
``undiscovered_messages`` and dropped. Systems in ``unrouted_systems`` (the simulator's, on its
truth channel) are neither discovered nor counted: their messages go to the unrouted
subscribers only.

Re-binding: a known vehicle heard from a new address moves there (a :class:`Rebind` in
:attr:`rebinds`) once its old address has fallen silent — for ``rebind_signed_silence_s``
(1.5 s) when the message is signed with the mission key (the codec verified it), for
``rebind_silence_s`` (3 s) on an unsigned link: a proxy or NAT that restarted on a new port.
While the old address still speaks, the new one is a conflict (a duplicate system id).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from types import ModuleType, TracebackType
from typing import Any

from gcs.links.codec import GCS_COMPONENT_ID, GCS_SYSTEM_ID, MavCodec, Rejections, SigningConfig
from gcs.links.errors import NoPeerError, TransportClosed, TransportError, VehicleNotFound
from gcs.links.factory import open_transport
from gcs.links.telemetry import Subscribers, Subscription
from gcs.links.transport import Address, Transport
from gcs.links.urls import LinkUrl
from gcs.links.vehicle import VehicleLink

log = logging.getLogger(__name__)

PacketSink = Callable[[bytes, bool], None]
"""Called with (raw packet bytes, outgoing?) for every accepted incoming and every sent packet."""

MAV_TYPE_GCS = 6
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4


@dataclass(frozen=True)
class Rebind:
    """A vehicle's link moved to a new source address (``reason``: "signed" | "silent")."""

    system_id: int
    old_address: Address
    new_address: Address
    t_s: float
    reason: str


@dataclass
class Conflict:
    """A kind of conflict seen from one address about one system id, with counts and times."""

    kind: str
    system_id: int
    address: Address
    known_address: Address | None
    first_t_s: float
    last_t_s: float
    count: int = 1


class GcsLink:
    """The ground station's end of one MAVLink link (one URL, any number of vehicles)."""

    def __init__(
        self, transport: Transport, *, clock: Callable[[], float],
        dialect: ModuleType | None = None, system_id: int = GCS_SYSTEM_ID,
        component_id: int = GCS_COMPONENT_ID, signing: SigningConfig | None = None,
        expected_systems: Iterable[int] | None = None, heartbeat_period_s: float | None = 1.0,
        timesync_period_s: float | None = None, command_timeout_s: float = 0.5,
        command_retries: int = 3, rebind_silence_s: float = 3.0,
        rebind_signed_silence_s: float = 1.5,
        wall_clock: Callable[[], float] = time.monotonic,
        unrouted_systems: Iterable[int] = (),
    ) -> None:
        self.transport = transport
        # silence is measured in wall seconds: the link's clock (the mission's) stops when
        # every vehicle is silent, which is when re-binding matters
        self.rebind_silence_s = rebind_silence_s
        self.rebind_signed_silence_s = rebind_signed_silence_s
        self.wall_clock = wall_clock
        self.rebinds: list[Rebind] = []  # every re-binding, in order (the station reports them)
        self.codec = MavCodec(dialect, system_id=system_id, component_id=component_id,
                              signing=signing, stream=transport.is_stream)
        self.clock = clock
        self.expected_systems = None if expected_systems is None else frozenset(expected_systems)
        self.unrouted_systems = frozenset(unrouted_systems)
        self.heartbeat_period_s = heartbeat_period_s
        self.timesync_period_s = timesync_period_s
        self.command_timeout_s = command_timeout_s
        self.command_retries = command_retries
        self.vehicles: dict[int, VehicleLink] = {}
        self.conflicts: dict[tuple[str, int, Address], Conflict] = {}
        self.undiscovered_messages = 0
        self.handler_errors = 0
        self.heartbeats_sent = 0
        self._sinks: list[PacketSink] = []
        self._subscribers = Subscribers()
        self._unrouted = Subscribers()
        self._discovery_waiters: list[asyncio.Future[None]] = []
        self._tasks: list[asyncio.Task[None]] = []
        self._closed = False

    @classmethod
    async def open(cls, url: str | LinkUrl, *, clock: Callable[[], float],
                   **kwargs: Any) -> GcsLink:
        """Open the transport for ``url`` and start the link (receive and heartbeat tasks)."""
        link = cls(await open_transport(url), clock=clock, **kwargs)
        link.start()
        return link

    # -- lifecycle --------------------------------------------------------------------------
    def start(self) -> None:
        """Start receiving, and the periodic HEARTBEAT/TIMESYNC tasks."""
        if self._tasks:
            return
        self._tasks.append(asyncio.create_task(self._receive_loop(), name="gcs-link-rx"))
        if self.heartbeat_period_s:
            self._tasks.append(asyncio.create_task(
                self._every(self.heartbeat_period_s, self.send_heartbeat), name="gcs-link-hb"))
        if self.timesync_period_s:
            self._tasks.append(asyncio.create_task(
                self._every(self.timesync_period_s, self.send_timesync), name="gcs-link-ts"))

    async def close(self) -> None:
        """Stop the tasks, close the transport and end every subscription."""
        if self._closed:
            return
        self._closed = True
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        await self.transport.close()
        for vehicle in self.vehicles.values():
            vehicle.close()
        self._subscribers.close_all()
        self._unrouted.close_all()

    async def __aenter__(self) -> GcsLink:
        self.start()
        return self

    async def __aexit__(self, exc_type: type[BaseException] | None,
                        exc: BaseException | None, tb: TracebackType | None) -> None:
        await self.close()

    # -- sending ----------------------------------------------------------------------------
    def add_packet_sink(self, sink: PacketSink) -> None:
        """Call ``sink(bytes, outgoing)`` for every packet in both directions (tlog)."""
        self._sinks.append(sink)

    def _record(self, data: bytes, outgoing: bool) -> None:
        for sink in self._sinks:
            sink(data, outgoing)

    async def send_message(self, msg: Any, address: Address | None = None) -> None:
        """Pack ``msg`` with our ids and sequence, send it to ``address`` (None: default)."""
        data = self.codec.pack(msg)
        await self.transport.send(data, address)
        self._record(data, True)

    async def send_heartbeat(self) -> None:
        """The GCS's HEARTBEAT to every vehicle (or the default peer before any is known)."""
        msg = self.codec.factory.heartbeat_encode(
            MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE)
        await self._to_all(msg)
        self.heartbeats_sent += 1

    async def send_timesync(self) -> None:
        """A TIMESYNC request to every vehicle."""
        for vehicle in list(self.vehicles.values()):
            await vehicle.send_timesync()

    async def _to_all(self, msg: Any) -> None:
        addresses = {v.address for v in self.vehicles.values()}
        try:
            if not addresses:
                await self.send_message(msg, None)
            for address in addresses:
                await self.send_message(msg, address)
        except NoPeerError:
            pass  # udpin before anyone spoke: nobody to tell yet

    async def _every(self, period_s: float, action: Callable[[], Any]) -> None:
        while True:
            try:
                await action()
            except TransportError as exc:
                log.warning("periodic send failed: %s", exc)
            await asyncio.sleep(period_s)

    # -- receiving --------------------------------------------------------------------------
    async def _receive_loop(self) -> None:
        while True:
            try:
                datagram = await self.transport.recv()
            except TransportClosed:
                return
            try:
                await self.handle_datagram(datagram.data, datagram.peer)
            except TransportError as exc:
                log.warning("reply failed: %s", exc)
            except Exception:  # a bug in a handler must not kill the link
                self.handler_errors += 1
                log.exception("error handling datagram from %s", datagram.peer)

    async def handle_datagram(self, data: bytes, peer: Address) -> None:
        """Decode ``data`` from ``peer`` and route every accepted message."""
        t_s = self.clock()
        for msg in self.codec.unpack(data, peer):
            self._record(bytes(msg.get_msgbuf()), False)
            vehicle = await self._route(msg, peer, t_s)
            if vehicle is None:
                self._unrouted.publish(msg)
                continue
            replies = vehicle.handle(msg, t_s)
            self._subscribers.publish(msg)
            self._wake_discovery_waiters()
            for reply in replies:
                await self.send_message(reply, vehicle.address)

    async def _route(self, msg: Any, peer: Address, t_s: float) -> VehicleLink | None:
        sysid = int(msg.get_srcSystem())
        vehicle = self.vehicles.get(sysid)
        if vehicle is not None:
            if peer != vehicle.address and not self._rebind(vehicle, msg, peer, t_s):
                vehicle.conflicts += 1
                self._conflict("address", sysid, peer, vehicle.address, t_s)
                return None
            vehicle.last_heard_wall_s = self.wall_clock()
            return vehicle
        if sysid in self.unrouted_systems:
            return None
        if sysid == self.codec.system_id:
            self._conflict("own_system_id", sysid, peer, None, t_s)
            return None
        if msg.get_type() != "HEARTBEAT" or int(msg.type) == MAV_TYPE_GCS:
            self.undiscovered_messages += 1
            return None
        if self.expected_systems is not None and sysid not in self.expected_systems:
            self._conflict("unexpected_system", sysid, peer, None, t_s)
            return None
        vehicle = VehicleLink(
            system_id=sysid, component_id=int(msg.get_srcComponent()), address=peer,
            codec=self.codec, send=self.send_message, clock=self.clock,
            command_timeout_s=self.command_timeout_s, command_retries=self.command_retries)
        vehicle.last_heard_wall_s = self.wall_clock()
        self.vehicles[sysid] = vehicle
        log.info("discovered system %d component %d at %s", sysid, vehicle.component_id, peer)
        return vehicle

    def _rebind(self, vehicle: VehicleLink, msg: Any, peer: Address, t_s: float) -> bool:
        """Move ``vehicle`` to ``peer`` once its old address has fallen silent: for
        ``rebind_signed_silence_s`` when the message is signed with the mission key (the codec
        verified it), for ``rebind_silence_s`` on an unsigned link (a proxy or NAT restarted
        on a new port). Both addresses alive is a duplicate system id, not a move."""
        signed = self.codec.signing is not None and bool(msg.get_signed())
        silent_s = self.wall_clock() - vehicle.last_heard_wall_s
        needed = self.rebind_signed_silence_s if signed else self.rebind_silence_s
        if silent_s < needed:
            return False
        old = vehicle.address
        vehicle.address = peer
        reason = "signed" if signed else "silent"
        self.rebinds.append(Rebind(vehicle.system_id, old, peer, t_s, reason))
        log.warning("system %d re-bound from %s to %s (%s)", vehicle.system_id, old, peer,
                    reason)
        return True

    def _wake_discovery_waiters(self) -> None:
        waiters, self._discovery_waiters = self._discovery_waiters, []
        for fut in waiters:
            if not fut.done():
                fut.set_result(None)

    async def _wait_until(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Wait until ``predicate()`` holds after some message was handled (or timeout)."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while not predicate():
            remaining = deadline - loop.time()
            if remaining <= 0:
                return False
            fut: asyncio.Future[None] = loop.create_future()
            self._discovery_waiters.append(fut)
            try:
                await asyncio.wait_for(fut, remaining)
            except TimeoutError:
                return predicate()
        return True

    def _conflict(self, kind: str, sysid: int, peer: Address, known: Address | None,
                  t_s: float) -> None:
        key = (kind, sysid, peer)
        entry = self.conflicts.get(key)
        if entry is None:
            self.conflicts[key] = Conflict(kind, sysid, peer, known, t_s, t_s)
            log.warning("link conflict %s: system %d from %s (known at %s)", kind, sysid,
                        peer, known)
        else:
            entry.count += 1
            entry.last_t_s = t_s

    # -- queries ----------------------------------------------------------------------------
    async def wait_vehicle(self, system_id: int | None = None,
                           timeout_s: float = 5.0) -> VehicleLink:
        """The vehicle ``system_id`` (any, if None) once its HEARTBEAT arrived."""
        def found() -> VehicleLink | None:
            if system_id is None:
                return next(iter(self.vehicles.values()), None)
            return self.vehicles.get(system_id)

        if not await self._wait_until(lambda: found() is not None, timeout_s):
            raise VehicleNotFound(system_id, timeout_s)
        vehicle = found()
        assert vehicle is not None
        return vehicle

    async def wait_vehicles(self, system_ids: Iterable[int],
                            timeout_s: float = 5.0) -> list[VehicleLink]:
        """Every vehicle of ``system_ids``, waiting at most ``timeout_s`` in all."""
        wanted = list(system_ids)
        if not await self._wait_until(lambda: all(s in self.vehicles for s in wanted), timeout_s):
            missing = next(s for s in wanted if s not in self.vehicles)
            raise VehicleNotFound(missing, timeout_s)
        return [self.vehicles[s] for s in wanted]

    def subscribe(self, *msg_types: str, maxsize: int = 256) -> Subscription:
        """Messages of ``msg_types`` from every vehicle on this link (all types if none)."""
        return self._subscribers.subscribe(*msg_types, maxsize=maxsize)

    def subscribe_unrouted(self, *msg_types: str, maxsize: int = 256) -> Subscription:
        """Accepted messages that no vehicle took (undiscovered systems such as a simulator
        channel without HEARTBEAT, and conflicting ones): for tools and the simulator channel,
        never for the estimator."""
        return self._unrouted.subscribe(*msg_types, maxsize=maxsize)

    def rejections(self) -> Rejections:
        """Rejected frames from every address on this link."""
        return self.codec.rejections()

    def conflict_count(self, kind: str | None = None) -> int:
        """How many conflicting messages (of ``kind``, or any) were dropped."""
        return sum(c.count for c in self.conflicts.values() if kind is None or c.kind == kind)
