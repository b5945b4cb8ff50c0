"""Link health as figures: packet loss from sequence gaps, round-trip time from TIMESYNC.

Loss: every MAVLink sender numbers its packets 0..255 and wraps. Per source
(system id, component id) the gap between consecutive sequence numbers,
``(seq − last − 1) mod 256``, counts the packets lost in between; a repeated number is a
duplicate, not a loss. A gap of more than ``max_gap`` is taken as a sender restart (or heavy
reordering) and not counted, so one reboot does not report 200 lost packets.

RTT (TIMESYNC, times in ns): we send ``tc1 = 0, ts1 = t_now``; the peer answers
``tc1 = its clock, ts1 = our ts1``; ``rtt = t_now' − ts1``. Only answers to a request we sent
and still remember count.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field

SourceKey = tuple[int, int]


@dataclass
class SequenceStats:
    """Counts for one source: packets received, lost (gaps), duplicates, restarts."""

    received: int = 0
    lost: int = 0
    duplicates: int = 0
    restarts: int = 0
    last_seq: int | None = None

    @property
    def loss_fraction(self) -> float:
        """``lost / (received + lost)``; 0 before anything arrived."""
        expected = self.received + self.lost
        return self.lost / expected if expected else 0.0


@dataclass
class SequenceTracker:
    """Packet loss per (system, component) from MAVLink sequence numbers, wraparound at 256."""

    max_gap: int = 128
    sources: dict[SourceKey, SequenceStats] = field(default_factory=dict)

    def observe(self, system_id: int, component_id: int, seq: int) -> None:
        """Account one received packet with sequence number ``seq``."""
        stats = self.sources.setdefault((system_id, component_id), SequenceStats())
        if stats.last_seq is not None:
            gap = (seq - stats.last_seq - 1) % 256
            if gap == 255:
                stats.duplicates += 1
                return
            if gap >= 256 - 32:
                # a late (reordered) packet: it was counted lost when the gap opened
                if stats.lost > 0:
                    stats.lost -= 1
                stats.received += 1
                return
            if gap > self.max_gap:
                stats.restarts += 1
            else:
                stats.lost += gap
        stats.received += 1
        stats.last_seq = seq

    def totals(self, system_id: int | None = None) -> SequenceStats:
        """Counts summed over every source (or every component of ``system_id``)."""
        out = SequenceStats()
        for (sysid, _comp), s in self.sources.items():
            if system_id is None or sysid == system_id:
                out.received += s.received
                out.lost += s.lost
                out.duplicates += s.duplicates
                out.restarts += s.restarts
        return out


@dataclass
class TimesyncRtt:
    """Round-trip time from TIMESYNC request/response pairs; keeps the last few requests."""

    smoothing: float = 0.2
    max_pending: int = 16
    rtt_s: float | None = None
    rtt_smoothed_s: float | None = None
    samples: int = 0
    _pending: OrderedDict[int, None] = field(default_factory=OrderedDict)

    def request(self, now_ns: int) -> int:
        """Remember a request sent at ``now_ns``; returns the ``ts1`` to put in it."""
        self._pending[now_ns] = None
        while len(self._pending) > self.max_pending:
            self._pending.popitem(last=False)
        return now_ns

    def response(self, ts1_ns: int, now_ns: int) -> float | None:
        """Account an answer echoing ``ts1_ns``, received at ``now_ns``; returns the RTT in s."""
        if ts1_ns not in self._pending:
            return None
        del self._pending[ts1_ns]
        rtt = max(0.0, (now_ns - ts1_ns) * 1e-9)
        self.rtt_s = rtt
        self.samples += 1
        if self.rtt_smoothed_s is None:
            self.rtt_smoothed_s = rtt
        else:
            self.rtt_smoothed_s += self.smoothing * (rtt - self.rtt_smoothed_s)
        return rtt


@dataclass(frozen=True)
class LinkHealth:
    """One vehicle's link figures at ``t_s`` (by the clock the link was given)."""

    t_s: float
    heartbeat_age_s: float | None
    packets_received: int
    packets_lost: int
    loss_fraction: float
    duplicates: int
    rtt_s: float | None
    rtt_smoothed_s: float | None
    rejected_frames: int  # everything refused on this vehicle's link, from any sender
    conflicts: int
    # rejected_frames by reason (garbage, bad_crc, …, see gcs.links.codec.Rejections)
    rejected_by_reason: tuple[tuple[str, int], ...] = ()
