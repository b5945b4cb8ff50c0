"""UDP endpoints that speak MAVLink 2 and survive garbage.

An :class:`Endpoint` is one non-blocking UDP socket bound to a local address, with its own
MAVLink instance (own sequence numbers, as PX4 keeps per link) and its own telemetry
schedule (:class:`StreamSchedule`). It sends to a fixed remote address and to the last peer
that sent it a valid message.

Parsing is per datagram (:func:`split_frames`): frames are found by their start byte and
length, decoded with pymavlink's decoder (CRC, CRC-extra and signature checks), and any
frame that fails — bad CRC, truncated, unknown incompat flags, bad signature — is counted
and skipped one byte at a time until the next start byte, so a malformed or truncated
datagram never corrupts the parsing of the next one.
"""

from __future__ import annotations

import errno
import math
import socket
from dataclasses import dataclass, field

from swarmlink import swarmtrack as mavlink
from swarmlink.signing import harden
from vehicle_sim.signing import Signing

Address = tuple[str, int]
_V2, _V1 = 0xFD, 0xFE
_SIGNED = 0x01


@dataclass
class LinkStats:
    """Counters of one endpoint."""

    rx_datagrams: int = 0
    rx_messages: int = 0
    rx_bad_frames: int = 0
    rx_garbage_bytes: int = 0
    rx_signature_rejects: int = 0
    tx_messages: int = 0
    tx_errors: int = 0


class _SocketWriter:
    """The ``file`` pymavlink writes packed frames to."""

    def __init__(self, endpoint: Endpoint) -> None:
        self.endpoint = endpoint

    def write(self, buf: bytes) -> None:
        self.endpoint.write(buf)


class Endpoint:
    """One MAVLink-over-UDP endpoint; ``name`` is for logs ("api1", "gcs1", "sim")."""

    def __init__(self, name: str, local: Address, remote: Address, src_system: int,
                 src_component: int, signing: Signing | None = None, link_id: int = 0,
                 signing_timestamp: int = 0) -> None:
        self.name = name
        self.local = local
        self.remote = remote
        self.peer: Address | None = None
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind(local)
        self.sock.setblocking(False)
        self.mav = mavlink.MAVLink(_SocketWriter(self), src_system, src_component)
        self._component_seq: dict[int, int] = {}
        self.mav.robust_parsing = True
        harden(self.mav)
        if signing is not None:
            signing.setup(self.mav, link_id, signing_timestamp)
        self.stats = LinkStats()
        self.streams = StreamSchedule()

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.sock.close()

    # ------------------------------------------------------------------ sending
    def write(self, buf: bytes) -> None:
        targets = [self.remote]
        if self.peer is not None and self.peer != self.remote:
            targets.append(self.peer)
        for addr in targets:
            try:
                self.sock.sendto(buf, addr)
            except OSError as err:
                if err.errno not in (errno.ECONNREFUSED, errno.EAGAIN, errno.ENOBUFS):
                    raise
                self.stats.tx_errors += 1

    def send(self, msg: mavlink.MAVLink_message, src_component: int | None = None) -> None:
        """Pack and send ``msg`` (from another component of the same system if given)."""
        if src_component is not None and src_component != self.mav.srcComponent:
            # MAVLink sequence numbers are per component: keep one counter for each, or a
            # receiver counting gaps per (system, component) sees loss that is not there
            own, own_seq = self.mav.srcComponent, self.mav.seq
            self.mav.srcComponent = src_component
            self.mav.seq = self._component_seq.get(src_component, 0)
            try:
                self.mav.send(msg)
            finally:
                self._component_seq[src_component] = self.mav.seq
                self.mav.srcComponent, self.mav.seq = own, own_seq
        else:
            self.mav.send(msg)
        self.stats.tx_messages += 1

    # ------------------------------------------------------------------ receiving
    def receive(self, max_datagrams: int = 1000) -> list[tuple[mavlink.MAVLink_message, Address]]:
        """Every valid message waiting on the socket, with its sender address."""
        out: list[tuple[mavlink.MAVLink_message, Address]] = []
        for _ in range(max_datagrams):
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as err:  # ICMP errors surfacing on the socket
                if err.errno in (errno.ECONNREFUSED, errno.EAGAIN):
                    continue
                raise
            self.stats.rx_datagrams += 1
            msgs = split_frames(self.mav, data, self.stats)
            if msgs:
                self.peer = (addr[0], addr[1])
            out.extend((m, self.peer or addr) for m in msgs)
        return out


def split_frames(mav: mavlink.MAVLink, data: bytes,
                 stats: LinkStats) -> list[mavlink.MAVLink_message]:
    """Decode every valid MAVLink frame in one datagram; count and skip everything else."""
    msgs: list[mavlink.MAVLink_message] = []
    n = len(data)
    i = 0
    while i < n:
        b = data[i]
        if b == _V2:
            if i + 3 > n:
                stats.rx_bad_frames += 1
                break
            total = 12 + data[i + 1] + (13 if data[i + 2] & _SIGNED else 0)
        elif b == _V1:
            if i + 2 > n:
                stats.rx_bad_frames += 1
                break
            total = 8 + data[i + 1]
        else:
            stats.rx_garbage_bytes += 1
            i += 1
            continue
        if i + total > n:
            stats.rx_bad_frames += 1  # truncated: look for a later start byte inside it
            i += 1
            continue
        frame = bytearray(data[i:i + total])
        try:
            if b == _V2 and frame[2] & ~_SIGNED:
                raise mavlink.MAVError("unknown incompat flags")
            msg = mav.decode(frame)
        except mavlink.MAVError as err:
            if "signature" in str(err.message):
                stats.rx_signature_rejects += 1
            else:
                stats.rx_bad_frames += 1
            i += 1
            continue
        except Exception:  # pymavlink raises assorted errors on hostile payloads
            stats.rx_bad_frames += 1
            i += 1
            continue
        if msg.get_msgId() >= 0:  # skip MAVLink_unknown (another dialect's message)
            msgs.append(msg)
            stats.rx_messages += 1
        i += total
    return msgs


@dataclass
class StreamSchedule:
    """Per-link message intervals (simulation time) and when each stream is next due.

    ``intervals_s[msg_id]``: interval in seconds, ``math.inf`` when disabled.
    """

    intervals_s: dict[int, float] = field(default_factory=dict)
    defaults_s: dict[int, float] = field(default_factory=dict)
    next_due_s: dict[int, float] = field(default_factory=dict)

    def configure(self, defaults_hz: dict[int, float]) -> None:
        self.defaults_s = {m: (1.0 / hz if hz > 0 else math.inf) for m, hz in defaults_hz.items()}
        self.intervals_s = dict(self.defaults_s)
        self.next_due_s = {m: 0.0 for m in self.intervals_s}

    def set_interval(self, msg_id: int, interval_us: float, t_s: float) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL semantics: −1 disables, 0 restores the default."""
        if msg_id not in self.defaults_s:
            return False
        if interval_us < 0:
            self.intervals_s[msg_id] = math.inf
        elif interval_us == 0:
            self.intervals_s[msg_id] = self.defaults_s[msg_id]
        else:
            self.intervals_s[msg_id] = max(interval_us * 1e-6, 1e-3)
        self.next_due_s[msg_id] = t_s
        return True

    def due(self, t_s: float) -> list[int]:
        """Stream ids due at ``t_s``; advances their next due time."""
        out = []
        eps = 1e-9
        for m, interval in self.intervals_s.items():
            if interval == math.inf:
                continue
            nxt = self.next_due_s[m]
            if nxt <= t_s + eps:
                out.append(m)
                nxt += interval
                self.next_due_s[m] = nxt if nxt > t_s + eps else t_s + interval
        return out
