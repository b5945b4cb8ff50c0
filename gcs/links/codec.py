"""The protocol layer: MAVLink 2 bytes ⇄ pymavlink messages, with rejections counted.

Incoming bytes are parsed by pymavlink (``MAVLink.parse_buffer`` with ``robust_parsing``), one
parser per peer address so that interleaved peers never corrupt each other's frames. Over
datagram transports (UDP, in-memory) a datagram holds whole frames, so bytes left over at the
end of a datagram are a truncated frame: counted and discarded, never glued to the next one.
Over a stream (TCP) they wait for the next read.

Outgoing messages are packed with the GCS's own ids (system 255, component 190 by default) and
this link's sequence number, and signed when a :class:`SigningConfig` is given.

Signing (MAVLink 2): the signing timestamp counts 10 µs since 2015-01-01 as the spec says; it
is taken once from the wall clock when the codec is built and advanced from a monotonic clock
afterwards (and by pymavlink by one per signed packet), so it never goes backwards. With
``require_signed`` every unsigned or badly signed incoming frame is rejected and counted.
Incoming signed frames may arrive reordered by up to ``replay_window_s`` (0.5 s; each
timestamp once, :mod:`swarmlink.signing`): the station fuses them on its delayed horizon.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from types import ModuleType
from typing import Any

from gcs.links.dialect import default_dialect
from gcs.links.transport import Address
from swarmlink.px4 import SIGNING_EPOCH_UNIX_S
from swarmlink.signing import allow_reordering, harden, secret

GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = 190  # MAV_COMP_ID_MISSIONPLANNER, the usual GCS component
_MAVLINK_IFLAG_SIGNED = 0x01


def signing_clock_10us() -> Callable[[], int]:
    """A signing timestamp source: 10 µs ticks since 2015-01-01, monotonic after its start."""
    base_ticks = int((time.time() - SIGNING_EPOCH_UNIX_S) * 1e5)
    start_s = time.monotonic()
    return lambda: base_ticks + int((time.monotonic() - start_s) * 1e5)


@dataclass(frozen=True)
class SigningConfig:
    """MAVLink 2 signing: 32-byte ``secret_key``, this link's ``link_id``, acceptance policy."""

    secret_key: bytes
    link_id: int = 0
    require_signed: bool = True
    # a signed frame overtaken by a later one is still taken within this window (RFC 4303's
    # anti-replay window): 50 ± 50 ms of jitter otherwise loses a fifth to a half of them
    replay_window_s: float = 0.5
    timestamp_10us: Callable[[], int] = field(default_factory=signing_clock_10us)

    def __post_init__(self) -> None:
        object.__setattr__(self, "secret_key", secret(self.secret_key))
        if len(self.secret_key) != 32:
            raise ValueError(f"MAVLink signing key must be 32 bytes, got {len(self.secret_key)}")
        if not 0 <= self.link_id <= 255:
            raise ValueError(f"link_id must be 0..255, got {self.link_id}")
        if not 0.0 <= self.replay_window_s <= 60.0:
            raise ValueError(f"replay_window_s must be 0..60 s, got {self.replay_window_s}")


@dataclass
class Rejections:
    """Counts of incoming frames (or runs of bytes) that were not accepted as messages."""

    garbage: int = 0          # runs of bytes that do not start a frame
    bad_crc: int = 0          # frame with a wrong checksum
    truncated: int = 0        # frame cut short at the end of a datagram
    malformed: int = 0        # bad length, incompat flags or payload
    unsigned: int = 0         # unsigned frame while signing is required
    bad_signature: int = 0    # signed frame whose signature does not check
    replay: int = 0           # well signed, but its timestamp was taken before or is too old
    unknown_message: int = 0  # well-formed frame of a message id outside the dialect

    @property
    def total(self) -> int:
        """Every rejection of any kind."""
        return sum(getattr(self, f.name) for f in fields(self))

    def add(self, other: Rejections) -> None:
        """Accumulate ``other`` into this one."""
        for f in fields(self):
            setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))

    def by_reason(self) -> dict[str, int]:
        """``{reason: count}`` for every reason (zeros included: the label set is fixed)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


# Parsers (and their per-peer counts) are kept for this many source addresses, the least
# recently heard evicted first: one datagram from each of 60,000 addresses must not grow the
# station. A vehicle's own address is heard every few ms, so it is never the one evicted.
MAX_PEERS = 256


class MavCodec:
    """Packs outgoing and parses incoming MAVLink 2 for one link (one sequence counter)."""

    def __init__(
        self,
        dialect: ModuleType | None = None,
        *,
        system_id: int = GCS_SYSTEM_ID,
        component_id: int = GCS_COMPONENT_ID,
        signing: SigningConfig | None = None,
        stream: bool = False,
    ) -> None:
        self.dialect = dialect if dialect is not None else default_dialect()
        self.system_id = system_id
        self.component_id = component_id
        self.signing = signing
        self.stream = stream
        self.packets_sent = 0
        self.packets_accepted = 0
        # signing timestamps per (link id, system, component) across every peer's parser: a
        # signed frame replayed from another address is as old as from the first one
        self._stream_timestamps: dict[tuple[int, int, int], int] = {}
        self._recent_timestamps: dict[tuple[int, int, int], Any] = {}
        self._encoder = self._new_mav()
        if signing is not None:
            self._encoder.signing.sign_outgoing = True
        self._parsers: OrderedDict[Address, Any] = OrderedDict()
        self._rejections: OrderedDict[Address, Rejections] = OrderedDict()
        self._totals = Rejections()  # every peer's, evicted ones included

    @property
    def factory(self) -> Any:
        """The pymavlink ``MAVLink`` object whose ``*_encode`` methods build messages."""
        return self._encoder

    def _new_mav(self) -> Any:
        mav = self.dialect.MAVLink(None, srcSystem=self.system_id, srcComponent=self.component_id)
        mav.robust_parsing = True
        harden(mav)
        if self.signing is not None:
            mav.signing.secret_key = self.signing.secret_key
            mav.signing.link_id = self.signing.link_id
            mav.signing.stream_timestamps = self._stream_timestamps
            mav.signing.timestamp = self.signing.timestamp_10us()
            allow_reordering(mav, self.signing.replay_window_s, self._recent_timestamps)
            if not self.signing.require_signed:
                mav.signing.allow_unsigned_callback = lambda _mav, _msgid: True
        return mav

    def pack(self, msg: Any) -> bytes:
        """Encode ``msg`` with our ids and the next sequence number (signed if configured)."""
        mav = self._encoder
        if self.signing is not None:
            mav.signing.timestamp = max(mav.signing.timestamp, self.signing.timestamp_10us())
        data: bytes = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        self.packets_sent += 1
        return data

    def unpack(self, data: bytes, peer: Address) -> list[Any]:
        """Parse bytes from ``peer`` into accepted messages; count everything rejected."""
        parser = self._parsers.get(peer)
        if parser is None:
            parser = self._parsers[peer] = self._new_mav()
            self._rejections[peer] = Rejections()
            if len(self._parsers) > MAX_PEERS:
                self._parsers.popitem(last=False)
                self._rejections.popitem(last=False)
        else:
            self._parsers.move_to_end(peer)
            self._rejections.move_to_end(peer)
        counts = Rejections()
        out: list[Any] = []
        replays = getattr(parser.signing, "replays", 0)
        for msg in parser.parse_buffer(data) or ():
            if isinstance(msg, self.dialect.MAVLink_bad_data):
                self._count_bad(counts, msg)
            elif isinstance(msg, self.dialect.MAVLink_unknown):
                counts.unknown_message += 1
            else:
                out.append(msg)
        replays = getattr(parser.signing, "replays", 0) - replays
        if replays:
            moved = min(replays, counts.bad_signature)
            counts.bad_signature -= moved
            counts.replay += moved
        if not self.stream and parser.buf_len() > 0:
            counts.truncated += 1
            parser.buf = bytearray()
            parser.buf_index = 0
            parser.expected_length = self.dialect.HEADER_LEN_V1 + 2
        if counts.total:
            self._rejections[peer].add(counts)
            self._totals.add(counts)
        self.packets_accepted += len(out)
        return out

    @staticmethod
    def _count_bad(counts: Rejections, msg: Any) -> None:
        reason = str(msg.reason)
        if reason.startswith("Bad prefix"):
            counts.garbage += 1
        elif "CRC" in reason:
            counts.bad_crc += 1
        elif "signature" in reason.lower():
            frame = bytes(msg.data)
            signed = len(frame) > 2 and frame[0] == 0xFD and frame[2] & _MAVLINK_IFLAG_SIGNED
            if signed:
                counts.bad_signature += 1
            else:
                counts.unsigned += 1
        else:
            counts.malformed += 1

    def rejections(self, peer: Address | None = None) -> Rejections:
        """Rejections from one ``peer`` address (while it is among the :data:`MAX_PEERS`
        last heard), or from every peer this link ever heard (a copy)."""
        out = Rejections()
        out.add(self._totals if peer is None else self._rejections.get(peer, Rejections()))
        return out

    @property
    def peers_tracked(self) -> int:
        """Source addresses whose parser is kept now (at most :data:`MAX_PEERS`)."""
        return len(self._parsers)
